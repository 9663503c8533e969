"""The results of an evaluation: per-episode metrics summarised per policy with bootstrap intervals, the
differences to the baseline, per-subject means, and the results.json document.

Units and which way each metric is better come from what the env declares (:class:`Declarations`: the
``signals`` and ``key_metrics`` of a :class:`rus_gym.envs.base.RusEnv`), not from a table of one env's names:
``mean_<signal>`` has the signal's unit, ``<signal>_rmse`` the unit of ``<signal>`` (or ``<signal>_error``),
``length`` is in steps. results.json is in SI units; reports convert at their edge.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from eval.rollout import Episode
from eval.stats import DEFAULT_RESAMPLES, bootstrap_difference, bootstrap_mean, mean_or_none
from rus_gym.envs.base import Metric
from rus_gym.errors import check_choice
from rus_gym.files import git_state

__all__ = ["BOOTSTRAP_SEED", "SCHEMA_VERSION", "Declarations", "build_results", "metric_names", "metric_unit",
           "subject_label", "summarise"]

SCHEMA_VERSION = 3
"""2: ``failed_subjects``, ``key_metrics`` and ``better`` added; 3: ``policies[i].env_kwargs`` (the env kwargs
each policy ran with: a baseline's own over the user's)."""
BOOTSTRAP_SEED = 0
_HEAD_METRICS: tuple[str, ...] = ("return", "length", "terminated", "truncated", "force_rmse")
_FIXED_UNITS = {"length": "steps", "return": "", "terminated": "", "truncated": ""}


@dataclass(frozen=True)
class Declarations:
    """What an env declares for evaluation: its signals (name → (unit, better)) and key metrics."""

    signals: Mapping[str, tuple[str, str | None]]
    key_metrics: tuple[Metric, ...] = ()

    @classmethod
    def of(cls, env_id: str) -> Declarations:
        """Read the declarations of the env class registered as ``env_id`` (empty for an env without them)."""
        from gymnasium.envs.registration import load_env_creator

        entry = gym.spec(env_id).entry_point
        try:
            creator = load_env_creator(entry) if isinstance(entry, str) else entry
        except Exception:  # a broken entry point is reported by gym.make itself
            creator = None
        signals = {s.name: (s.unit, s.better) for s in getattr(creator, "signals", ())}
        return cls(signals, tuple(getattr(creator, "key_metrics", ())))

    def better(self, metric: str) -> str | None:
        """``"higher"``, ``"lower"`` or ``None`` for a metric (from the key metrics or its signal)."""
        for k in self.key_metrics:
            if k.name == metric:
                return k.better
        if metric == "return":
            return "higher"
        if metric.startswith("mean_"):
            sig = self.signals.get(metric.removeprefix("mean_"))
            if sig is not None:
                return sig[1]
            if metric.startswith("mean_reward_"):
                return "higher"
        return None


def metric_unit(metric: str, declarations: Declarations | None = None) -> str:
    """The SI unit of a metric (``mean_force`` → ``N``), ``""`` when dimensionless or not declared."""
    d = declarations or Declarations({})
    for k in d.key_metrics:
        if k.name == metric:
            return k.unit
    if metric in _FIXED_UNITS:
        return _FIXED_UNITS[metric]
    base = metric.removeprefix("mean_")
    if metric.endswith("_rmse"):
        base = metric.removesuffix("_rmse")
        return d.signals.get(base, d.signals.get(f"{base}_error", ("", None)))[0]
    return d.signals.get(base, ("", None))[0]


def _json_safe(x: Any) -> Any:
    """Plain JSON types; non-finite floats become None (results.json is strict JSON)."""
    if isinstance(x, Mapping):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, int | np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(float(x)) else None
    return x


def metric_names(episodes: Mapping[str, Sequence[Episode]], order: Sequence[str] = ()) -> list[str]:
    """All metrics any episode has: ``order`` (the env's key metrics) first, then the head metrics, then the
    ``mean_*`` ones alphabetically."""
    seen = {m for eps in episodes.values() for ep in eps for m in ep.metrics}
    first = [m for m in dict.fromkeys([*order, *_HEAD_METRICS]) if m in seen]
    return first + sorted(seen - set(first))


def subject_label(subject: int | str | None) -> str:
    """The subject as a JSON key / table cell (``unfixed`` when the env chose it)."""
    return "unfixed" if subject is None else str(subject)


def summarise(
    episodes: Mapping[str, Sequence[Episode]],
    baseline: str,
    *,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    order: Sequence[str] = (),
) -> dict[str, Any]:
    """``metrics``, ``summary``, ``comparisons`` and ``per_subject`` of results.json from the episodes."""
    check_choice("baseline", baseline, list(episodes))
    metrics = metric_names(episodes, order)
    summary: dict[str, dict[str, Any]] = {}
    per_subject: dict[str, dict[str, dict[str, float | None]]] = {}
    for name, eps in episodes.items():
        summary[name] = {
            m: bootstrap_mean(
                [ep.metrics.get(m, math.nan) for ep in eps], n_resamples=n_resamples, seed=seed
            ).as_dict()
            for m in metrics
        }
        subjects = list(dict.fromkeys(subject_label(ep.subject) for ep in eps))
        per_subject[name] = {
            s: {
                m: mean_or_none(ep.metrics.get(m, math.nan) for ep in eps if subject_label(ep.subject) == s)
                for m in metrics
            }
            for s in subjects
        }
    comparisons = []
    base = {ep.key: ep for ep in episodes[baseline]}
    for name, eps in episodes.items():
        if name == baseline:
            continue
        for m in metrics:
            d = bootstrap_difference(
                {ep.key: ep.metrics.get(m, math.nan) for ep in eps},
                {k: ep.metrics.get(m, math.nan) for k, ep in base.items()},
                n_resamples=n_resamples,
                seed=seed,
            )
            comparisons.append(
                {
                    "policy": name,
                    "baseline": baseline,
                    "metric": m,
                    "diff_mean": d.diff_mean,
                    "ci95": [d.lo, d.hi],
                    "paired": d.paired,
                    "n": d.n,
                }
            )
    return {"metrics": metrics, "summary": summary, "comparisons": comparisons, "per_subject": per_subject}


def build_results(
    *,
    env_id: str,
    env_kwargs: Mapping[str, Any],
    subjects_arg: str,
    subjects: Sequence[int | str | None],
    seeds: Sequence[int],
    seed: int,
    specs: Mapping[str, str],
    baseline: str,
    episodes: Mapping[str, Sequence[Episode]],
    n_resamples: int = DEFAULT_RESAMPLES,
    failed_subjects: Mapping[int | str, str] | None = None,
    policy_env_kwargs: Mapping[str, Mapping[str, Any]] | None = None,
) -> dict[str, Any]:
    """The whole results.json document (strict JSON types). ``subjects`` are those evaluated;
    ``failed_subjects`` (id → error) those that could not be set up; ``policy_env_kwargs`` (name → kwargs) the
    env kwargs each policy ran with (default: ``env_kwargs`` for all)."""
    import rus_gym

    spec = gym.spec(env_id)
    declarations = Declarations.of(env_id)
    stats = summarise(episodes, baseline, n_resamples=n_resamples, order=[k.name for k in declarations.key_metrics])
    doc: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "env": {
            "id": env_id,
            "version": spec.version,
            "kwargs": dict(env_kwargs),
            "max_episode_steps": spec.max_episode_steps,
            "rus_gym_version": rus_gym.__version__,
        },
        "subjects_arg": subjects_arg,
        "subjects": list(subjects),
        "failed_subjects": [{"subject": k, "error": v} for k, v in (failed_subjects or {}).items()],
        "seed": seed,
        "seeds": list(seeds),
        **git_state(),
        "baseline": baseline,
        "policies": [
            {"name": n, "spec": s, "env_kwargs": dict((policy_env_kwargs or {}).get(n, env_kwargs))}
            for n, s in specs.items()
        ],
        "bootstrap": {"n_resamples": n_resamples, "seed": BOOTSTRAP_SEED, "confidence": 0.95},
        "episodes": {
            # every metric in every episode; None where this episode did not report it
            name: [
                {
                    "subject": ep.subject,
                    "seed": ep.seed,
                    "metrics": {m: ep.metrics.get(m) for m in stats["metrics"]},
                }
                for ep in eps
            ]
            for name, eps in episodes.items()
        },
        **stats,
        "units": {m: metric_unit(m, declarations) for m in stats["metrics"]},
        "key_metrics": [
            {"name": k.name, "label": k.label, "unit": k.unit, "better": k.better, "doc": k.doc}
            for k in declarations.key_metrics
            if k.name in stats["metrics"]
        ],
        "better": {m: declarations.better(m) for m in stats["metrics"]},
    }
    return _json_safe(doc)


