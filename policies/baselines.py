"""The papers' control laws as policies with Stable-Baselines3's ``predict`` interface.

Each baseline reads only the observation, as a trained agent does, so that a baseline and an agent can be
swapped anywhere (``eval.compare``, vector envs, SB3's ``evaluate_policy``). An env declares

* ``law_components``: where each component of the paper's law sits — the feature that carries its command
  for the current step (in action units) and the action index it acts on (RusCardiac-v0: ``law_steer`` →
  action 0, the ISC steering increment after the coordination rule; ``law_depth`` → action 2, the admittance
  compensation);
* ``baselines``: which components each baseline keeps (:class:`rus_gym.envs.base.Baseline`).

A baseline turns that into an action for the env's ``action_mode``: in ``residual`` mode (the env adds the
whole law itself) it cancels the components it does not keep, ``action[i] = −law_i``; in ``absolute`` mode it
applies the ones it keeps, ``action[i] = law_i``; every other entry is 0. For RusCardiac-v0:

| baseline | ISC | admittance | residual action | absolute action |
|---|---|---|---|---|
| ``isc_admittance`` (the paper's system) | on | on | 0 | (law_steer, 0, law_depth) |
| ``admittance`` (ISC off) | off | on | (−law_steer, 0, 0) | (0, 0, law_depth) |
| ``none`` (the visual plan alone) | off | off | (−law_steer, 0, −law_depth) | 0 |
| ``random`` | — | — | uniform in [−1, 1]³ | uniform in [−1, 1]³ |

A baseline may also need env constructor arguments (``Baseline.env_kwargs``, e.g. a fixed base placement):
:func:`baseline_env_kwargs` reads them, :func:`merged_env_kwargs` puts them over the user's env kwargs (the
baseline wins a shared key, with a :class:`BaselineEnvKwargsWarning`) and :func:`make_baseline_env` makes the
env a baseline runs in. Evaluation (``eval.compare``, ``eval.paper``) builds a baseline's envs that way.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import UnknownNameError

__all__ = [
    "BASELINES",
    "BaselineEnvKwargsWarning",
    "BaselinePolicy",
    "baseline_env_kwargs",
    "baseline_names",
    "env_class",
    "make_baseline",
    "make_baseline_env",
    "merged_env_kwargs",
]

BASELINES = ("isc_admittance", "admittance", "none", "random")
"""RusCardiac-v0's baselines (each env declares its own: :func:`baseline_names`)."""


def baseline_names(env: gym.Env[Any, Any] | type) -> list[str]:
    """The baselines ``env`` (an env, or an env class) declares."""
    base = env if isinstance(env, type) else env.unwrapped
    return [b.name for b in getattr(base, "baselines", ())]


class BaselineEnvKwargsWarning(UserWarning):
    """A baseline's own env kwargs replaced a value the user gave for the same key."""


def env_class(env_id: str) -> Any:
    """The class (or creator) registered as ``env_id``, without making the env; ``None`` if it cannot be loaded."""
    from gymnasium.envs.registration import load_env_creator

    entry = gym.spec(env_id).entry_point
    try:
        return load_env_creator(entry) if isinstance(entry, str) else entry
    except Exception:  # a broken entry point is reported by gym.make itself
        return None


def baseline_env_kwargs(env: gym.Env[Any, Any] | type | str, name: str) -> dict[str, Any]:
    """The env kwargs the baseline ``name`` of ``env`` (an env, an env class or a registered id) declares
    (``{}`` for a baseline without any, or for a name that is not one of the env's baselines)."""
    if isinstance(env, str):
        env = env_class(env)
        if env is None:
            return {}
    base = env if isinstance(env, type) else getattr(env, "unwrapped", env)
    for b in getattr(base, "baselines", ()):
        if b.name == name:
            return dict(getattr(b, "env_kwargs", {}) or {})
    return {}


def merged_env_kwargs(
    user: Mapping[str, Any] | None, baseline: Mapping[str, Any], *, policy: str
) -> dict[str, Any]:
    """``baseline``'s env kwargs over the ``user``'s: the baseline's value wins a key both give (its law is
    defined with it), with a :class:`BaselineEnvKwargsWarning` naming the key and both values when they differ."""
    merged = dict(user or {})
    for key, value in baseline.items():
        if key in merged and merged[key] != value:
            warnings.warn(
                f"policy {policy!r} is a baseline that runs with {key}={value!r}; the env kwarg "
                f"{key}={merged[key]!r} is replaced for this policy (the others keep it)",
                BaselineEnvKwargsWarning,
                stacklevel=3,
            )
        merged[key] = value
    return merged


def make_baseline_env(env_id: str, name: str, **env_kwargs: Any) -> gym.Env[Any, Any]:
    """``gym.make(env_id, **kwargs)`` with the baseline ``name``'s own env kwargs merged over ``env_kwargs``
    (:func:`merged_env_kwargs`): the env the baseline's law is meant to run in."""
    return gym.make(env_id, **merged_env_kwargs(env_kwargs, baseline_env_kwargs(env_id, name), policy=name))


class BaselinePolicy:
    """A law behind ``predict(obs, state=None, episode_start=None, deterministic=True) -> (action, state)``.

    Works on single and batched (vector-env) observations. Laws that need the ``features`` entries raise
    :class:`ValueError` for an env whose ``obs_mode`` is ``"image"``.
    """

    def __init__(self, name: str, env: gym.Env[Any, Any], seed: int | None = None):
        base = env.unwrapped
        declared = {b.name: b for b in getattr(base, "baselines", ())}
        if name not in declared:
            raise UnknownNameError(f"baseline of {type(base).__name__}", name, declared)
        spec = declared[name]
        self.name = name
        self.action_space = env.action_space
        self.observation_space = env.observation_space
        shape = self.action_space.shape
        if shape is None or len(shape) != 1:
            raise ValueError(f"baseline {name!r} needs a 1-D Box action space, got {self.action_space}")
        self.action_dim = int(shape[0])
        self.action_mode = str(getattr(getattr(base, "action_mode", "residual"), "value", "residual"))
        self.random = spec.random
        components = dict(getattr(base, "law_components", {}))
        feature_names = list(getattr(base, "feature_names", ()))
        residual = self.action_mode == "residual"
        # (feature index, action index, sign) of every law component this baseline writes into its action
        self._writes: list[tuple[int, int, float]] = []
        for feature, index in components.items():
            kept = feature in spec.keeps
            if residual == kept:
                continue  # residual: the env applies a kept component itself; absolute: a dropped one is 0
            if feature not in feature_names:
                raise ValueError(f"env declares law component {feature!r} but has no such feature")
            self._writes.append((feature_names.index(feature), index, -1.0 if residual else 1.0))
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        if self._writes and not self.random and not self._has_features(env.observation_space):
            raise ValueError(
                f"baseline {name!r} reads the law's commands from the 'features' observation; the env has "
                f"obs_mode={getattr(base, 'obs_mode', '?')!s}; allowed: obs_mode 'features' or 'dict'")

    def seed_episode(self, seed: int) -> None:
        """Reseed the policy's own generator (``random``) for the episode of reset seed ``seed``, so that an
        episode's actions depend on its seed only, not on the episodes run before it (evaluation calls this
        before each episode; the local and the Ray backends then give the same episodes)."""
        self._rng = np.random.default_rng([0 if self._seed is None else int(self._seed), int(seed)])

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
        if self.random:
            act = self._rng.uniform(-1.0, 1.0, size=(n, self.action_dim))
        else:
            act = np.zeros((n, self.action_dim), dtype=np.float64)
            if self._writes:
                f = self._features(observation).reshape(n, -1)
                for fi, ai, sign in self._writes:
                    act[:, ai] = sign * f[:, fi]
        out = act.astype(np.float32)
        return (out if batched else out[0]), state


def make_baseline(name: str, env: gym.Env[Any, Any], seed: int | None = None) -> BaselinePolicy:
    """The baseline ``name`` (one the env declares, :func:`baseline_names`) for ``env``."""
    return BaselinePolicy(name, env, seed)
