"""rus_gym — Gymnasium environments for robotic ultrasound scanning.

Importing the package registers the environment ids of :data:`ENVIRONMENTS` with Gymnasium.
"""

from __future__ import annotations

from typing import Any, Final

import gymnasium

__version__ = "0.1.0"

# One flat registration table (id, entry point, max_episode_steps, kwargs), as Gymnasium's own.
# Later issues add rows; tests/test_registry.py walks whatever is here.
ENVIRONMENTS: Final[tuple[dict[str, Any], ...]] = (
    {"id": "RusCardiac-v0", "entry_point": "rus_gym.envs.cardiac:CardiacEnv", "max_episode_steps": 3000},
    {"id": "RusSweep3D-v0", "entry_point": "rus_gym.envs.sweep3d:SweepEnv", "max_episode_steps": 3000},
    {"id": "RusForensic-v0", "entry_point": "rus_gym.envs.forensic:ForensicEnv", "max_episode_steps": 6000},
    {"id": "RusMuscle-v0", "entry_point": "rus_gym.envs.muscle:MuscleEnv", "max_episode_steps": 6000},
)


def _register_all() -> None:
    for spec in ENVIRONMENTS:
        if spec["id"] not in gymnasium.registry:
            gymnasium.register(
                id=spec["id"],
                entry_point=spec["entry_point"],
                max_episode_steps=spec.get("max_episode_steps"),
                kwargs=dict(spec.get("kwargs", {})),
            )


_register_all()

__all__ = ["ENVIRONMENTS", "__version__"]
