"""Observation normalisation at predict time, in one place.

SB3's ``model.predict`` does not apply the ``VecNormalize`` statistics of the env it was trained in; an agent
trained with them must see normalised observations when it is evaluated or deployed. Two sources of the
statistics exist — a ``vecnormalize.pkl`` beside a model file (:func:`policies.zoo.load_file`) and a
``VecNormalize`` wrapper the model is attached to (a model being trained) — and both go through
:func:`normalized_predict`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["NormalizedObsPolicy", "normalized_predict", "with_obs_normalisation"]

Predict = Callable[..., Any]


def normalized_predict(predict: Predict, vecnormalize: Any) -> Predict:
    """``predict`` with its observation normalised by ``vecnormalize.normalize_obs`` first."""

    def wrapped(observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False) -> Any:
        return predict(vecnormalize.normalize_obs(observation), state, episode_start, deterministic)

    wrapped.__doc__ = predict.__doc__
    return wrapped


class NormalizedObsPolicy:
    """An SB3 model whose observations go through its training-time ``VecNormalize`` statistics first."""

    def __init__(self, model: Any, vecnormalize: Any):
        self.model = model
        self.vecnormalize = vecnormalize
        self._predict = normalized_predict(model.predict, vecnormalize)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[Any, Any]:
        """SB3's ``predict`` on the normalised observation."""
        return self._predict(observation, state, episode_start, deterministic)


def with_obs_normalisation(model: Any) -> Any:
    """``model`` itself, or wrapped in :class:`NormalizedObsPolicy` when its attached env is normalised."""
    get_env = getattr(model, "get_env", None)
    venv = get_env() if callable(get_env) else None
    try:
        from stable_baselines3.common.vec_env import VecNormalize
    except ImportError:  # no SB3, so no VecNormalize either
        return model
    while venv is not None:
        if isinstance(venv, VecNormalize):
            return NormalizedObsPolicy(model, venv)
        venv = getattr(venv, "venv", None)
    return model
