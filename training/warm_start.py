"""Warm start: a new run's policy from a trained model, also when the env's observation has gained features.

``python -m training.train … --init-from MODEL.zip [--init-new-features NAME …]`` starts a new run (its own
directory, its own step count) from ``MODEL.zip``'s weights and its VecNormalize statistics. When the env's
``features`` observation now holds features the model was not trained with, name them (feature names of the
env's :class:`~rus_gym.envs.features.FeatureTable`, e.g. ``tilt_rate_0``, or 0-based indices): their input
weights start at zero and their normaliser at mean 0, variance 1, so the new policy acts exactly as the old one
until training gives the new inputs a use (the "surgery" of OpenAI Five, Berner et al. 2019, §3.3 — the
observation grew without training from scratch). The other features keep their order.

The statistics are looked for beside the model: ``vecnormalize.pkl`` (a zoo entry),
``<prefix>_vecnormalize.pkl`` for ``<prefix>_model.zip`` (``best``/``final`` of a run) or
``rl_model_vecnormalize_<N>_steps.pkl`` for ``rl_model_<N>_steps.zip`` (a checkpoint).
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from policies.zoo import stats_file_for
from rus_gym.errors import CorruptFileError, UnknownNameError

__all__ = ["new_feature_indices", "stats_file_for", "warm_start"]


def new_feature_indices(names: Sequence[str | int], feature_names: Sequence[str] | None, n_obs: int) -> list[int]:
    """Indices into the observation of the features ``names`` (feature names or 0-based indices), sorted."""
    out = set()
    for n in names:
        if isinstance(n, int) or (isinstance(n, str) and n.lstrip("-").isdigit()):
            i = int(n)
            if not 0 <= i < n_obs:
                raise ValueError(f"init_new_features: index {i} is out of range; allowed: 0..{n_obs - 1}")
        elif feature_names is None:
            raise ValueError(
                f"init_new_features: {n!r} is a name, but the env's observation has no feature table; "
                "allowed: 0-based indices"
            )
        elif n not in feature_names:
            raise UnknownNameError("init_new_features entry", n, list(feature_names))
        else:
            i = list(feature_names).index(str(n))
        out.add(i)
    return sorted(out)


def _load_source(cls: Any, model_file: Path) -> Any:
    if not model_file.is_file():
        raise FileNotFoundError(f"init_from={str(model_file)!r} does not exist; allowed: a saved model .zip")
    try:
        return cls.load(str(model_file), device="cpu")
    except Exception as e:  # a truncated or foreign file: say which one
        raise CorruptFileError(f"init_from={str(model_file)!r} could not be loaded as a model: {e}") from e


def warm_start(model: Any, model_file: str | Path, new_features: Sequence[int] = ()) -> dict[str, Any]:
    """Copy ``model_file``'s policy weights (and, if ``model`` normalises, its VecNormalize statistics) into the
    fresh ``model``; ``new_features``: observation indices the source was not trained with (zero input weights,
    neutral statistics). Returns what was done, for the run's records (``source_meta``: the source's zoo
    ``meta.json``, whose training time the new run adds to)."""
    import torch

    model_file = Path(model_file)
    src = _load_source(type(model), model_file)
    n_new = int(np.prod(model.observation_space.shape)) if model.observation_space.shape else 0
    n_old = int(np.prod(src.observation_space.shape)) if src.observation_space.shape else 0
    new = sorted(int(i) for i in new_features)
    if n_old + len(new) != n_new:
        raise ValueError(
            f"init_from={str(model_file)!r} has {n_old} observation values and init_new_features names {len(new)}, "
            f"but the env has {n_new}; allowed: init_new_features naming exactly the {n_new - n_old} new ones"
        )
    if src.action_space != model.action_space:
        raise ValueError(
            f"init_from={str(model_file)!r} acts in {src.action_space}; the env's action space is "
            f"{model.action_space}; allowed: a model of the same action space"
        )
    keep = [i for i in range(n_new) if i not in set(new)]
    dst_sd = model.policy.state_dict()
    src_sd = src.policy.state_dict()
    if set(src_sd) != set(dst_sd):
        raise ValueError(
            f"init_from={str(model_file)!r}: its policy's parameters differ from this run's "
            f"({sorted(set(src_sd) ^ set(dst_sd))[:4]}); allowed: a model of the same policy architecture"
        )
    widened = []
    for k, v in src_sd.items():
        target = dst_sd[k]
        if v.shape == target.shape:
            dst_sd[k] = v.clone()
        elif v.dim() == 2 and v.shape[0] == target.shape[0] and (v.shape[1], target.shape[1]) == (n_old, n_new):
            w = torch.zeros_like(target)
            w[:, keep] = v
            dst_sd[k] = w
            widened.append(k)
        else:
            raise ValueError(
                f"init_from={str(model_file)!r}: parameter {k} is {tuple(v.shape)}, this run's is "
                f"{tuple(target.shape)}; allowed: the same network with only its input widened"
            )
    model.policy.load_state_dict(dst_sd)
    stats = None
    vec = model.get_vec_normalize_env()
    if vec is not None:
        stats = stats_file_for(model_file)
        if stats is None:
            raise FileNotFoundError(
                f"init_from={str(model_file)!r}: this run normalises its observations, but no VecNormalize "
                "statistics lie beside the model; allowed: vecnormalize.pkl, <prefix>_vecnormalize.pkl or "
                "rl_model_vecnormalize_<N>_steps.pkl next to it"
            )
        with open(stats, "rb") as f:
            old = pickle.load(f)
        mean = np.zeros(n_new)
        var = np.ones(n_new)
        mean[keep] = np.asarray(old.obs_rms.mean).reshape(-1)
        var[keep] = np.asarray(old.obs_rms.var).reshape(-1)
        shape = vec.obs_rms.mean.shape
        vec.obs_rms.mean, vec.obs_rms.var = mean.reshape(shape), var.reshape(shape)
        vec.obs_rms.count = float(old.obs_rms.count)
        vec.ret_rms = old.ret_rms
    meta_file = model_file.parent / "meta.json"
    return {
        "from": str(model_file.resolve()),
        "stats": None if stats is None else str(stats.resolve()),
        "new_features": new,
        "widened": widened,
        "source_meta": json.loads(meta_file.read_text()) if meta_file.is_file() else None,
    }
