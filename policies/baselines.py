"""The papers' control laws as policies with Stable-Baselines3's ``predict`` interface.

Each baseline reads only the observation, as a trained agent does, so that a baseline and an agent can be
swapped anywhere (``eval.compare``, vector envs, SB3's ``evaluate_policy``). The env computes the paper's
law for the current step and exposes it in the ``features`` observation (``law_steer``: the ISC steering
increment of Eq. 15 after the coordination rule of 2.4.3; ``law_depth``: the admittance compensation of
Eq. 12 — both in action units). A baseline turns that into an action for the env's ``action_mode``:

| baseline | ISC | admittance | residual action | absolute action |
|---|---|---|---|---|
| ``isc_admittance`` (the paper's system) | on | on | 0 | (law_steer, 0, law_depth) |
| ``admittance`` (ISC off) | off | on | (−law_steer, 0, 0) | (0, 0, law_depth) |
| ``none`` (the visual plan alone) | off | off | (−law_steer, 0, −law_depth) | 0 |
| ``random`` | — | — | uniform in [−1, 1]³ | uniform in [−1, 1]³ |

``none`` keeps the probe on the planned pose at the planned depth; the env's force-abort rule still applies.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import UnknownNameError

BASELINES = ("isc_admittance", "admittance", "none", "random")


class BaselinePolicy:
    """A law behind ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``.

    Works on single and batched (vector-env) observations. Laws that need the ``features`` entries raise
    :class:`ValueError` for an env whose ``obs_mode`` is ``"image"``.
    """

    def __init__(self, name: str, env: gym.Env[Any, Any], seed: int | None = None):
        if name not in BASELINES:
            raise UnknownNameError("baseline", name, BASELINES)
        base = env.unwrapped
        self.name = name
        self.action_space = env.action_space
        self.observation_space = env.observation_space
        self.action_mode = str(getattr(getattr(base, "action_mode", "residual"), "value", "residual"))
        feature_names = getattr(base, "feature_names", None)
        if feature_names is None:
            from rus_gym.envs.cardiac import FEATURE_NAMES

            feature_names = FEATURE_NAMES
        self._i_steer = list(feature_names).index("law_steer")
        self._i_depth = list(feature_names).index("law_depth")
        self._rng = np.random.default_rng(seed)
        needs_features = name != "random" and not (name == "isc_admittance" and self.action_mode == "residual")
        if needs_features and not self._has_features(env.observation_space):
            raise ValueError(
                f"baseline {name!r} reads the law's commands from the 'features' observation; the env has "
                f"obs_mode={getattr(base, 'obs_mode', '?')!s}; allowed: obs_mode 'features' or 'dict'")

    @staticmethod
    def _has_features(space: gym.Space[Any]) -> bool:
        if isinstance(space, gym.spaces.Dict):
            return "features" in space.spaces
        return isinstance(space, gym.spaces.Box) and space.dtype == np.float32 and len(space.shape or ()) == 1

    def _features(self, obs: Any) -> NDArray[np.float64]:
        f = obs["features"] if isinstance(obs, dict) else obs
        return np.asarray(f, dtype=np.float64)

    def _batch_size(self, obs: Any) -> tuple[int, bool]:
        x = obs["image"] if isinstance(obs, dict) and "image" in obs else (
            obs["features"] if isinstance(obs, dict) else obs)
        x = np.asarray(x)
        obs_space = self.observation_space
        single = obs_space["image"] if isinstance(obs_space, gym.spaces.Dict) and "image" in obs_space.spaces \
            else (obs_space["features"] if isinstance(obs_space, gym.spaces.Dict) else obs_space)
        assert single.shape is not None
        if x.ndim == len(single.shape) + 1:
            return x.shape[0], True
        return 1, False

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[NDArray[np.float32], Any]:
        n, batched = self._batch_size(observation)
        act = np.zeros((n, 3), dtype=np.float64)
        if self.name == "random":
            act = self._rng.uniform(-1.0, 1.0, size=(n, 3))
        elif not (self.name == "isc_admittance" and self.action_mode == "residual"):
            f = self._features(observation).reshape(n, -1)
            steer, depth = f[:, self._i_steer], f[:, self._i_depth]
            if self.action_mode == "residual":
                act[:, 0] = -steer
                if self.name == "none":
                    act[:, 2] = -depth
            else:
                if self.name == "isc_admittance":
                    act[:, 0] = steer
                if self.name in ("isc_admittance", "admittance"):
                    act[:, 2] = depth
        out = act.astype(np.float32)
        return (out if batched else out[0]), state


def make_baseline(name: str, env: gym.Env[Any, Any], seed: int | None = None) -> BaselinePolicy:
    """The baseline ``name`` (one of :data:`BASELINES`) for ``env``."""
    return BaselinePolicy(name, env, seed)
