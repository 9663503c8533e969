"""Small Gymnasium envs and policies for the eval tests (imported by them and by ``--gym-packages``).

``EvalToyRus-v0`` behaves like a rus_gym env towards eval: a ``subjects`` keyword, ``reset(options=
{"subject": id})``, ``info["subject"]``, the scalar signals (reward terms, ``steering_angle``, ``force``,
``force_error``, ``progress``, ``image_quality``, ``mu0``, ``target_visibility``), ``probe_position`` and
``render_mode="rgb_array"``. The subject sets an offset the probe has to steer away; a policy that steers
(``toy_track``) sees better images than one that does not (``toy_zero``).

``EvalToyPlain-v0`` has none of that: no subjects, no render, a dict observation with an ``"image"``.
"""

from __future__ import annotations

import math
import os
import signal
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from eval.compare import register_policy
from rus_gym.envs.base import Baseline, Metric, Signal
from rus_gym.errors import SubjectSetupError

LENGTH = 12
F_REF = 5.0


class ToyRusEnv(gym.Env):
    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 30}
    # what a plug-in env declares for evaluation (as rus_gym's envs do)
    signals: ClassVar[tuple[Signal, ...]] = (
        Signal("steering_angle", "rad", None),
        Signal("image_quality", "", "higher"),
        Signal("target_visibility", "", "higher"),
        Signal("mu0", "", "higher"),
        Signal("force", "N", None),
        Signal("force_error", "N", None),
        Signal("progress", "", None),
    )
    key_metrics: ClassVar[tuple[Metric, ...]] = (
        Metric("mean_target_visibility", "target visibility", "", "higher", "share of the target seen"),
        Metric("force_rmse", "force RMSE", "N", "lower"),
    )
    baselines: ClassVar[tuple[Baseline, ...]] = (Baseline("admittance", "a law (for routing tests)"),)

    def __init__(
        self,
        subjects: list[int] | str = "test",
        render_mode: str | None = None,
        gain: float = 0.3,
        image_obs: bool = False,
        fail_subjects: tuple[int, ...] = (),
    ):
        self.subjects = [7, 8, 9] if isinstance(subjects, str) else [int(s) for s in subjects]
        self.fail_subjects = {int(s) for s in fail_subjects}  # these cannot be set up (as a failing plan)
        self.render_mode = render_mode
        self.gain = float(gain)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.image_obs = bool(image_obs)
        vector = spaces.Box(-10.0, 10.0, (2,), np.float32)
        image = spaces.Box(0, 255, (1, 20, 20), np.uint8)
        self.observation_space = spaces.Dict({"image": image, "features": vector}) if image_obs else vector

    def _offset(self) -> float:
        return 0.2 * (self.subject - 8) + 0.3 * math.sin(2 * math.pi * self.t / LENGTH)

    def _obs(self):
        vector = np.array([self.angle, self.t / LENGTH], dtype=np.float32)
        if not self.image_obs:
            return vector
        image = np.full((1, 20, 20), int(255 * math.exp(-4.0 * self.angle**2)), dtype=np.uint8)
        return {"image": image, "features": vector}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        if "subject" in options:
            if int(options["subject"]) not in self.subjects:
                raise ValueError(f"subject={options['subject']!r} not in {self.subjects}")
            self.subject = int(options["subject"])
        else:
            self.subject = int(self.np_random.choice(self.subjects))
        if self.subject in self.fail_subjects:
            raise SubjectSetupError(self.subject, ValueError("keypoint A not seen (toy)"))
        self.t = 0
        self.tilt = 0.0
        self.angle = self._offset()
        return self._obs(), {"subject": self.subject}

    def step(self, action):
        self.tilt += self.gain * float(np.clip(np.asarray(action).ravel()[0], -1, 1))
        self.t += 1
        self.angle = self._offset() - self.tilt
        quality = math.exp(-4.0 * self.angle**2)
        force = F_REF + float(self.np_random.normal(0.0, 0.3)) + 0.5 * abs(self.angle)
        terms = {"reward_quality": quality, "reward_force": -0.1 * abs(force - F_REF)}
        info = {
            **terms,
            "steering_angle": self.angle,
            "image_quality": quality,
            "target_visibility": float(abs(self.angle) < 0.3),
            "mu0": 0.5 * quality,
            "force": force,
            "force_error": force - F_REF,
            "progress": self.t / LENGTH,
            "probe_position": np.array([0.01 * self.t, 0.02 * self.tilt, 0.1]),
            "subject": self.subject,
            "label": "not a number",
            "nan_signal": math.nan,
        }
        return self._obs(), sum(terms.values()), self.t >= LENGTH, False, info

    def body_surface_points(self):
        """A flat patch under the path (the hook eval's 3D plot draws)."""
        g = np.linspace(0.0, 0.15, 6)
        x, y = np.meshgrid(g, g - 0.05)
        return np.c_[x.ravel(), y.ravel(), np.full(x.size, 0.1 - 0.001 * self.subject)]

    def render(self):
        q = math.exp(-4.0 * self.angle**2)
        img = np.zeros((24, 32, 3), dtype=np.uint8)
        img[:, :, 1] = int(255 * q)
        img[4:8, : 2 + self.t * 2, 0] = 255
        return img


class ToyIgnoreOptionEnv(ToyRusEnv):
    """Ignores ``options["subject"]`` and always scans its first subject (eval must notice)."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        return super().reset(seed=seed, options={"subject": self.subjects[0]})


class ToyKwargsBaselineEnv(ToyRusEnv):
    """A toy env whose baseline ``rigid_probe`` needs an env argument of its own (``gain=0``: the probe does
    not tilt, as a baseline with a fixed placement), beside ``admittance`` which runs in the user's env."""

    baselines: ClassVar[tuple[Baseline, ...]] = (
        Baseline("admittance", "a law in the user's env"),
        Baseline("rigid_probe", "the probe held rigid (its env has gain=0)", env_kwargs={"gain": 0.0}),
        Baseline("fragile", "a law whose env cannot set up subject 8", env_kwargs={"fail_subjects": (8,)}),
    )

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = super().reset(seed=seed, options=options)
        return obs, {**info, "gain": self.gain}

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, reward, terminated, truncated, {**info, "gain": self.gain}


class ToyPlainEnv(gym.Env):
    def __init__(self, length: int = 6):
        self.length = int(length)
        self.action_space = spaces.Discrete(2)
        self.observation_space = spaces.Dict(
            {"image": spaces.Box(0, 255, (16, 16), np.uint8), "state": spaces.Box(-1, 1, (1,), np.float32)}
        )

    def _obs(self):
        img = np.full((16, 16), 20 * self.t, dtype=np.uint8)
        return {"image": img, "state": np.array([self.x], dtype=np.float32)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.t = 0
        self.x = float(self.np_random.uniform(-1, 1))
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        r = 1.0 if int(action) == 1 else 0.0
        return self._obs(), r, self.t >= self.length, False, {"reward_action": r}


class TrackPolicy:
    """Steers the probe against the observed steering angle (SB3 predict interface)."""

    def __init__(self, env: gym.Env, gain: float = 2.0):
        self.gain = gain

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        x = observation["features"] if isinstance(observation, dict) else observation
        return np.array([np.clip(self.gain * float(x[0]), -1, 1)], dtype=np.float32), state


class ZeroPolicy:
    def __init__(self, env: gym.Env):
        self.action = np.zeros(env.action_space.shape, dtype=np.float32) if env.action_space.shape else 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.action, state


class FailingPolicy:
    """Raises on its ``fail_at``-th call (to test that a failed run leaves no report behind)."""

    def __init__(self, env: gym.Env, fail_at: int = 15, exc: type[BaseException] = RuntimeError):
        self.calls = 0
        self.fail_at = fail_at
        self.exc = exc

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.calls >= self.fail_at:
            raise self.exc("policy failed mid-run")
        return np.zeros((1,), dtype=np.float32), state


class SigintPolicy:
    """Sends the process a real SIGINT (Ctrl-C) on its 15th call."""

    def __init__(self, env: gym.Env):
        self.calls = 0

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.calls == 15:
            os.kill(os.getpid(), signal.SIGINT)
        return np.zeros((1,), dtype=np.float32), state


class OnePolicy:
    def __init__(self, env: gym.Env):
        pass

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return 1, state


for _id, _entry, _steps in (
    ("EvalToyRus-v0", ToyRusEnv, 100),
    ("EvalToyPlain-v0", ToyPlainEnv, 50),
    ("EvalToyIgnoreOption-v0", ToyIgnoreOptionEnv, 100),
    ("EvalToyKwargs-v0", ToyKwargsBaselineEnv, 100),
):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, max_episode_steps=_steps)

register_policy("toy_track", TrackPolicy)
register_policy("toy_zero", ZeroPolicy)
register_policy("toy_fail", FailingPolicy)
register_policy("toy_interrupt", lambda env: FailingPolicy(env, exc=KeyboardInterrupt))
register_policy("toy_one", OnePolicy)
register_policy("toy_sigint", SigintPolicy)
