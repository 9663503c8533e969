"""Baseline-versus-policy evaluation: run policies on the same (subject, seed) episodes and report them.

Usage::

    python -m eval.compare --env RusCardiac-v0 --policies isc_admittance,admittance,none,zoo:ppo \\
        --subjects test --episodes 3 --seed 0 --out reports/cardiac [--baseline isc_admittance] \\
        [--env-kwargs key:value ...] [--n-subjects K] [--gym-packages MODULE ...]

From Python: :func:`run_compare` (same arguments; returns the path of ``report.html``) or
:func:`evaluate` (no files; takes policy objects too, e.g. an agent being trained).

Every policy runs ``--episodes`` episodes on every subject (reset seeds ``seed, seed + 1, …``), so that
episodes pair across policies by ``(subject, seed)``. ``DIR`` receives

- ``results.json``: env id and version, env kwargs, subjects, seeds, commit; per policy every episode's
  metrics; ``summary[policy][metric] = {"mean", "ci95": [lo, hi], "n"}`` (percentile bootstrap, fixed
  seed); ``comparisons``: ``{"policy", "baseline", "metric", "diff_mean", "ci95", "paired", "n"}`` for
  every other policy and metric (policy − baseline, paired by (subject, seed) when possible);
  ``per_subject[policy][subject][metric]`` (mean over seeds); ``units[metric]`` (SI, ``""`` if none);
- ``report.md`` (+ ``figures/*.png``) and a self-contained ``report.html``: the summary table, the
  differences to the baseline with their intervals, per-subject tables, steering angle and image quality
  along the path per policy (as Tang 2024 Fig. 13), force traces and histograms, a montage of frames
  (renders, and the B-mode ``"image"`` observation when there is one), the probe paths in 3D.

The directory is written atomically (:func:`eval.report.atomic_directory`): a run that fails or is
interrupted leaves no partial report.

A subject that cannot be set up (:class:`rus_gym.errors.SubjectSetupError` at reset, e.g. its plan fails) is
skipped for every policy: the report covers the others and lists it (``failed_subjects`` in results.json,
with its error), and the command exits with status 3 after writing the report.

Policy specs (:func:`resolve_policy`): a baseline name (``isc_admittance``, ``admittance``, ``none``,
``random`` → ``policies.baselines.make_baseline(name, env, seed)``), ``zoo:ALGO`` (→
``policies.load(f"{env_id}/{algo}")``, i.e. ``policies.zoo.load``), a path to an SB3 ``.zip``
(→ ``policies.zoo.load_file``), or a name registered with :func:`register_policy` (e.g. by a module
given to ``--gym-packages``).

If the env exposes ``env.unwrapped.body_surface_points() -> (N, 3)`` (world m), the 3D plot draws the
paths over it.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import json
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from eval import report as rp
from eval.rollout import (
    DEFAULT_FRAMES,
    DEFAULT_MAX_STEPS,
    EnvFactory,
    Episode,
    EpisodePlan,
    Policy,
    episode_seeds,
    rollout,
)
from eval.stats import DEFAULT_RESAMPLES, bootstrap_difference, bootstrap_mean, mean_or_none
from rus_gym.cli_args import parse_env_kwargs
from rus_gym.errors import RusGymError, SubjectSetupError, UnknownNameError, check_choice
from rus_gym.files import git_state

SCHEMA_VERSION = 1
BASELINE_NAMES: tuple[str, ...] = ("isc_admittance", "admittance", "none", "random")
SPLIT_NAMES: tuple[str, ...] = ("train", "val", "test")
BOOTSTRAP_SEED = 0
EXIT_FAILED_SUBJECTS = 3
"""Exit status of ``python -m eval.compare`` when the report was written but some subjects could not be set up."""

# Metrics that get their own per-subject table, when the env reports them.
PER_SUBJECT_METRICS: tuple[str, ...] = (
    "return",
    "mean_image_quality",
    "mean_target_visibility",
    "force_rmse",
)
_HEAD_METRICS: tuple[str, ...] = ("return", "length", "terminated", "truncated", "force_rmse")
# SI units of the signals the rus_gym envs report (DESIGN: SI inside); shown beside the metric names.
SIGNAL_UNITS: dict[str, str] = {
    "force": "N",
    "force_error": "N",
    "force_rmse": "N",
    "steering_angle": "rad",
    "target_angle": "rad",
    "tilt_inplane": "rad",
    "tilt_outplane": "rad",
    "depth_offset": "m",
    "length": "steps",
}

PolicyFactory = Callable[[gym.Env], Policy]
_REGISTERED: dict[str, PolicyFactory] = {}


# --------------------------------------------------------------------------------------------- policies


def register_policy(name: str, factory: PolicyFactory) -> None:
    """Make ``name`` a policy spec: ``factory(env)`` builds the policy (tests, plug-in modules)."""
    if not name or "," in name or name.startswith("zoo:") or name in BASELINE_NAMES:
        raise ValueError(
            f"name={name!r} cannot be registered; allowed: a non-empty name without ',' that is neither a "
            f"baseline ({', '.join(BASELINE_NAMES)}) nor 'zoo:…'"
        )
    _REGISTERED[name] = factory


def unregister_policy(name: str) -> None:
    """Remove a name added by :func:`register_policy` (no error if absent)."""
    _REGISTERED.pop(name, None)


def _is_path_spec(spec: str) -> bool:
    return spec.endswith(".zip") or "/" in spec or "\\" in spec


class NormalizedObsPolicy:
    """An SB3 model whose observations go through its training-time ``VecNormalize`` statistics first.

    ``model.predict`` does not apply the normalisation of the env it was trained in; without this an
    agent trained with ``VecNormalize`` would be evaluated on raw observations.
    """

    def __init__(self, model: Any, vecnormalize: Any):
        self.model = model
        self.vecnormalize = vecnormalize

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[Any, Any]:
        """SB3's ``predict`` on the normalised observation."""
        obs = self.vecnormalize.normalize_obs(observation)
        return self.model.predict(obs, state=state, episode_start=episode_start, deterministic=deterministic)


def with_obs_normalisation(model: Any) -> Policy:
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


def resolve_policy(
    spec: str,
    env: gym.Env,
    env_id: str,
    factories: Mapping[str, PolicyFactory] | None = None,
    *,
    seed: int = 0,
) -> Policy:
    """The policy named by ``spec`` for ``env`` (see the module docstring for the allowed forms).

    ``factories`` adds names for this call only. ``seed`` seeds the baselines' own generator (``random``).
    Raises :class:`UnknownNameError` listing the allowed forms for an unknown spec, ``FileNotFoundError``
    for a missing ``.zip``. SB3 models trained with ``VecNormalize`` come wrapped in
    :class:`NormalizedObsPolicy`.
    """
    table = {**_REGISTERED, **(factories or {})}
    if spec in table:
        return table[spec](env)
    if spec in BASELINE_NAMES:
        try:
            from policies.baselines import make_baseline
        except ImportError as exc:
            raise ImportError(f"policies={spec!r} needs policies.baselines.make_baseline: {exc}") from exc
        return make_baseline(spec, env, seed=seed)
    if spec.startswith("zoo:") and len(spec) > 4:
        try:
            # policies.load is policies.zoo.load; the submodule import also works where a same-named
            # tests/ directory shadows the package's __init__ (pytest's rootdir sys.path entries).
            from policies.zoo import load
        except ImportError as exc:
            raise ImportError(f"policies={spec!r} needs policies.zoo.load: {exc}") from exc
        return with_obs_normalisation(load(f"{env_id}/{spec[4:]}", env=env))
    if _is_path_spec(spec):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"policies={spec!r}: no such model file; allowed: an existing SB3 .zip")
        try:
            from policies.zoo import load_file
        except ImportError as exc:
            raise ImportError(f"policies={spec!r} needs policies.zoo.load_file: {exc}") from exc
        return with_obs_normalisation(load_file(path, env_id, env=env))
    raise UnknownNameError("policies", spec, [*BASELINE_NAMES, *sorted(table), "zoo:<algo>", "<path>.zip"])


def policy_label(spec: str) -> str:
    """The name a policy has in the report: the spec, or the file stem for a model path."""
    return Path(spec).stem if _is_path_spec(spec) else spec


def parse_policies(arg: str) -> list[str]:
    """``"a,b,c"`` → ``["a", "b", "c"]``; rejects empty lists and duplicate report names."""
    specs = [s.strip() for s in arg.split(",") if s.strip()]
    if not specs:
        raise ValueError(f"policies={arg!r} is empty; allowed: a comma-separated list of policy specs")
    labels = [policy_label(s) for s in specs]
    dup = sorted({lab for lab in labels if labels.count(lab) > 1})
    if dup:
        raise ValueError(f"policies={arg!r} names {', '.join(dup)} twice; allowed: each policy once")
    return specs


# --------------------------------------------------------------------------------------------- arguments


def _split_ids(split: str) -> list[int | str] | None:
    """Subject ids of a named split from rus_gym, or None when rus_gym does not provide splits (yet).

    Looked up as ``SPLITS`` in ``rus_gym``, ``rus_gym.anatomy`` or ``rus_gym.anatomy.params``.
    """
    for module_name in ("rus_gym", "rus_gym.anatomy", "rus_gym.anatomy.params"):
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        splits = getattr(module, "SPLITS", None)
        if isinstance(splits, Mapping):
            check_choice("subjects", split, [*map(str, splits), "<id>,<id>,…"])
            return list(splits[split])
    return None


def resolve_subjects(arg: str, limit: int | None = None) -> list[int | str] | str:
    """``"1,2,3"`` → ``[1, 2, 3]``; a split name → its subject ids (or the name itself when unknown yet).

    ``limit`` keeps the first ``limit`` ids of a split. A split name that rus_gym cannot resolve is handed
    to the env as ``subjects="test"``; its episodes are then not fixed to a subject.
    """
    if limit is not None and (int(limit) != limit or limit < 1):
        raise ValueError(f"n_subjects={limit!r} is invalid; allowed: an integer >= 1 or None (all)")
    text = arg.strip()
    if text and all(p.strip().lstrip("-").isdigit() for p in text.split(",")):
        return [int(p) for p in text.split(",")]
    ids = _split_ids(text)
    if ids is None:
        check_choice("subjects", text, [*SPLIT_NAMES, "<id>,<id>,…"])
        return text
    if not ids:
        raise ValueError(
            f"subjects={arg!r} is an empty split; allowed: a split with subjects or explicit ids"
        )
    return ids[: int(limit)] if limit is not None else ids


# --------------------------------------------------------------------------------------------- results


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


def metric_names(episodes: Mapping[str, Sequence[Episode]]) -> list[str]:
    """All metrics any episode has: the head metrics first, then the ``mean_*`` ones alphabetically."""
    seen = {m for eps in episodes.values() for ep in eps for m in ep.metrics}
    return [m for m in _HEAD_METRICS if m in seen] + sorted(seen - set(_HEAD_METRICS))


def subject_label(subject: int | str | None) -> str:
    """The subject as a JSON key / table cell (``unfixed`` when the env chose it)."""
    return "unfixed" if subject is None else str(subject)


def summarise(
    episodes: Mapping[str, Sequence[Episode]],
    baseline: str,
    *,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, Any]:
    """``metrics``, ``summary``, ``comparisons`` and ``per_subject`` of results.json from the episodes."""
    check_choice("baseline", baseline, list(episodes))
    metrics = metric_names(episodes)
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
) -> dict[str, Any]:
    """The whole results.json document (strict JSON types). ``subjects`` are those evaluated;
    ``failed_subjects`` (id → error) those that could not be set up."""
    import rus_gym

    spec = gym.spec(env_id)
    stats = summarise(episodes, baseline, n_resamples=n_resamples)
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
        "policies": [{"name": n, "spec": s} for n, s in specs.items()],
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
        "units": {m: metric_unit(m) for m in stats["metrics"]},
    }
    return _json_safe(doc)


# --------------------------------------------------------------------------------------------- report


def metric_unit(metric: str) -> str:
    """The unit of a metric (``mean_force`` → ``N``), ``""`` when unknown or dimensionless."""
    return SIGNAL_UNITS.get(metric, SIGNAL_UNITS.get(metric.removeprefix("mean_"), ""))


def summary_table(results: Mapping[str, Any]) -> rp.Table:
    """Metric rows × policy columns, each cell ``mean [lo, hi]``."""
    names = [p["name"] for p in results["policies"]]
    rows = []
    for m in results["metrics"]:
        cells = [results["summary"][n][m] for n in names]
        rows.append([m, metric_unit(m), *(rp.fmt_estimate(c["mean"], *c["ci95"]) for c in cells)])
    return rp.Table(["metric", "unit", *names], rows, caption="Mean over episodes [95% bootstrap CI]")


def difference_table(results: Mapping[str, Any]) -> rp.Table | None:
    """Metric rows × non-baseline policy columns, each cell ``Δ [lo, hi]`` (policy − baseline)."""
    baseline = results["baseline"]
    others = [p["name"] for p in results["policies"] if p["name"] != baseline]
    if not others:
        return None
    by = {(c["policy"], c["metric"]): c for c in results["comparisons"]}
    rows = []
    for m in results["metrics"]:
        cells = [by[(n, m)] for n in others]
        rows.append(
            [m, metric_unit(m), *(rp.fmt_estimate(c["diff_mean"], *c["ci95"], signed=True) for c in cells)]
        )
    paired = all(c["paired"] for c in results["comparisons"])
    how = "paired by (subject, seed)" if paired else "unpaired where episodes could not be matched"
    return rp.Table(
        ["metric", "unit", *(f"{n} − {baseline}" for n in others)],
        rows,
        caption=f"Difference to the baseline {baseline} [95% bootstrap CI], {how}",
    )


def per_subject_tables(results: Mapping[str, Any]) -> list[rp.Table]:
    """One table per metric of :data:`PER_SUBJECT_METRICS`: subject rows × policy columns (seed means)."""
    names = [p["name"] for p in results["policies"]]
    subjects = list(dict.fromkeys(s for n in names for s in results["per_subject"][n]))
    tables = []
    for m in PER_SUBJECT_METRICS:
        if m not in results["metrics"]:
            continue
        rows = [
            [s, *(rp.fmt_num(results["per_subject"][n].get(s, {}).get(m)) for n in names)] for s in subjects
        ]
        unit = f" [{metric_unit(m)}]" if metric_unit(m) else ""
        tables.append(rp.Table(["subject", *names], rows, caption=f"{m}{unit} per subject (mean over seeds)"))
    return tables


def _subjects_text(arg: str, subjects: Sequence[int | str | None], show: int = 12) -> str:
    ids = [subject_label(s) for s in subjects]
    listed = ", ".join(ids[:show]) + (f", … ({len(ids)} in all)" if len(ids) > show else "")
    return listed if arg.replace(" ", "") == ",".join(ids) else f"{arg}: {listed}"


def _run_table(results: Mapping[str, Any]) -> rp.Table:
    env = results["env"]
    commit = results["commit"] or "unknown"
    if results.get("dirty"):
        commit += " (with uncommitted changes)"
    rows = [
        ["env", f"{env['id']} (version {env['version']})"],
        ["env kwargs", json.dumps(env["kwargs"], sort_keys=True) if env["kwargs"] else "none"],
        ["subjects", _subjects_text(results["subjects_arg"], results["subjects"])],
        ["seeds", ", ".join(map(str, results["seeds"]))],
        *(
            [["subjects that could not be set up", ", ".join(str(f["subject"]) for f in results["failed_subjects"])]]
            if results.get("failed_subjects")
            else []
        ),
        ["policies", ", ".join(f"{p['name']} ({p['spec']})" for p in results["policies"])],
        ["baseline", results["baseline"]],
        ["commit", commit],
        ["created", results["created_utc"]],
        [
            "bootstrap",
            f"{results['bootstrap']['n_resamples']} resamples, seed {results['bootstrap']['seed']}",
        ],
    ]
    return rp.Table(["", "value"], rows, caption="Run", numeric=False)


def _series(episodes: Mapping[str, Sequence[Episode]], key: str, xkey: str) -> rp.Series:
    out = {}
    for name, eps in episodes.items():
        pairs = [(ep.traces[xkey], ep.traces[key]) for ep in eps if key in ep.traces and xkey in ep.traces]
        if pairs:
            out[name] = ([p[0] for p in pairs], [p[1] for p in pairs])
    return out


def _same_series(a: rp.Series, b: rp.Series) -> bool:
    if set(a) != set(b):
        return False
    for name in a:
        ya, yb = a[name][1], b[name][1]
        if len(ya) != len(yb) or not all(np.array_equal(u, v, equal_nan=True) for u, v in zip(ya, yb)):
            return False
    return True


def build_figures(
    episodes: Mapping[str, Sequence[Episode]], surface: np.ndarray | None = None
) -> tuple[list[rp.Block], list[str]]:
    """The figure blocks of the report and notes on the figures that could not be drawn (missing signals)."""
    blocks: list[rp.Block] = []
    notes: list[str] = []
    all_eps = [ep for eps in episodes.values() for ep in eps]
    xkey = "progress" if all_eps and all("progress" in ep.traces for ep in all_eps) else "step"
    xlabel = "progress along the path" if xkey == "progress" else "step"
    panels = []
    steer = _series(episodes, "steering_angle", xkey)
    if steer:
        panels.append(("steering angle [deg]", steer, 180.0 / math.pi))
    mu0 = _series(episodes, "mu0", xkey)
    if mu0:
        panels.append(("mean grey value μ0", mu0, 1.0))
    quality = _series(episodes, "image_quality", xkey)
    if quality and not _same_series(quality, mu0):  # some envs define image quality as μ0
        panels.append(("image quality", quality, 1.0))
    if panels:
        blocks.append(rp.Heading("Steering angle and image quality along the path"))
        blocks.append(
            rp.Figure(
                "along_path",
                rp.plot_along_path(panels, xlabel),
                caption="Mean over episodes ± 1 sd, binned along the path (as Tang et al. 2024, Fig. 13: "
                "A desired steering angle, B mean grey value in the window)",
            )
        )
    else:
        notes.append("no steering_angle or image_quality in info: along-path figure omitted")
    fkey = "force" if any("force" in ep.traces for ep in all_eps) else "force_error"
    force = _series(episodes, fkey, xkey)
    if force:
        values = {n: np.concatenate(ys) for n, (_, ys) in force.items()}
        blocks.append(rp.Heading("Contact force"))
        blocks.append(
            rp.Figure(
                "force",
                rp.plot_force(force, values, xlabel, f"{fkey} [N]"),
                caption=f"{fkey} along the path (mean ± 1 sd) and its distribution over all steps",
            )
        )
    else:
        notes.append("no force or force_error in info: force figure omitted")
    frames = {n: eps[0].frames for n, eps in episodes.items() if eps and eps[0].frames}
    titles = {n: [f"step {t}" for t in episodes[n][0].frame_steps] for n in frames}
    if frames:
        first = next(iter(episodes.values()))[0]
        blocks.append(rp.Heading("Frames"))
        blocks.append(
            rp.Figure(
                "montage",
                rp.plot_montage(frames, titles),
                caption=f"Frames evenly spaced over the episode of subject {subject_label(first.subject)}, "
                f"seed {first.seed}, per policy",
            )
        )
    else:
        notes.append("env gave neither rgb_array renders nor an image observation: montage omitted")
    images = {n: eps[0].images for n, eps in episodes.items() if eps and eps[0].images}
    if images:
        first = next(iter(episodes.values()))[0]
        blocks.append(rp.Heading("B-mode frames"))
        blocks.append(
            rp.Figure(
                "bmode_montage",
                rp.plot_montage(
                    images, {n: [f"step {t}" for t in episodes[n][0].frame_steps] for n in images}
                ),
                caption=f"The image observation at the same steps (subject {subject_label(first.subject)}, "
                f"seed {first.seed})",
            )
        )
    paths = {
        n: eps[0].traces["probe_position"]
        for n, eps in episodes.items()
        if eps and "probe_position" in eps[0].traces
    }
    if paths:
        blocks.append(rp.Heading("Probe paths"))
        blocks.append(
            rp.Figure(
                "paths_3d",
                rp.plot_paths_3d(paths, surface),
                caption="Probe position in the world frame during the first episode of each policy"
                + (" over the body surface" if surface is not None else ""),
            )
        )
    else:
        notes.append("no probe_position in info: 3D path figure omitted")
    return blocks, notes


def build_report(
    results: Mapping[str, Any], episodes: Mapping[str, Sequence[Episode]], surface: np.ndarray | None = None
) -> rp.Report:
    """The report document: run table, summary, differences, per-subject tables and figures."""
    env = results["env"]
    rep = rp.Report(f"{env['id']}: {', '.join(p['name'] for p in results['policies'])}")
    rep.add(_run_table(results))
    failed = results.get("failed_subjects") or []
    if failed:
        rep.add(
            rp.Heading("Subjects that could not be set up"),
            rp.Table(
                ["subject", "error"],
                [[str(f["subject"]), f["error"]] for f in failed],
                caption="Skipped for every policy; the summary covers the other subjects",
                numeric=False,
            ),
        )
    rep.add(rp.Heading("Summary"), summary_table(results))
    diff = difference_table(results)
    if diff is not None:
        rep.add(rp.Heading("Difference to the baseline"), diff)
    tables = per_subject_tables(results)
    if tables:
        rep.add(rp.Heading("Per subject"), *tables)
    figures, notes = build_figures(episodes, surface)
    rep.add(*figures)
    if notes:
        rep.add(rp.Heading("Notes"), *(rp.Text(n) for n in notes))
    return rep


# --------------------------------------------------------------------------------------------- run


def _body_surface(factory: EnvFactory, plan: EpisodePlan) -> np.ndarray | None:
    subject, seed = next((s, e) for s, e in plan if s is None or s not in factory.failed)
    env, options = factory.env_for(subject)
    fn = getattr(env.unwrapped, "body_surface_points", None)
    if not callable(fn):
        return None
    env.reset(seed=seed, options=options)
    pts = np.asarray(fn(), dtype=float)
    return pts.reshape(-1, 3) if pts.size and pts.size % 3 == 0 else None


@dataclass
class Evaluation:
    """What :func:`evaluate` measured: the results.json document, the episodes (with traces and frames)
    and the body-surface points of the first subject, when the env exposes them."""

    results: dict[str, Any]
    episodes: dict[str, list[Episode]]
    surface: np.ndarray | None = None


def _policy_table(policies: Sequence[str] | Mapping[str, str | Policy]) -> dict[str, str | Policy]:
    if isinstance(policies, Mapping):
        if not policies:
            raise ValueError("policies={} is empty; allowed: at least one policy")
        return dict(policies)
    specs = parse_policies(",".join(policies))
    return {policy_label(s): s for s in specs}


def evaluate(
    env_id: str,
    policies: Sequence[str] | Mapping[str, str | Policy],
    *,
    subjects: str = "test",
    n_subjects: int | None = None,
    episodes: int = 1,
    seed: int = 0,
    baseline: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    n_frames: int = DEFAULT_FRAMES,
    max_steps: int = DEFAULT_MAX_STEPS,
    n_resamples: int = DEFAULT_RESAMPLES,
    progress: bool = True,
    policy_factories: Mapping[str, PolicyFactory] | None = None,
) -> Evaluation:
    """Run every policy on every (subject, seed) episode and summarise; writes nothing.

    ``policies`` are specs (see :func:`resolve_policy`), or a mapping report name → spec or policy object
    (e.g. a model being trained). ``baseline`` is one of the report names (default: the first).
    """
    check_choice("env", env_id, list(gym.registry))
    table = _policy_table(policies)
    baseline = check_choice("baseline", baseline if baseline is not None else next(iter(table)), list(table))
    seeds = episode_seeds(seed, episodes)
    subject_set = resolve_subjects(subjects, n_subjects)
    with EnvFactory(env_id, subject_set, env_kwargs) as factory:
        env0, _ = factory.env_for(None)
        plan = EpisodePlan(factory.fixed_subjects(), seeds)
        resolved = {
            name: resolve_policy(p, env0, env_id, policy_factories, seed=seed) if isinstance(p, str) else p
            for name, p in table.items()
        }
        all_episodes: dict[str, list[Episode]] = {}
        total = len(resolved) * len(plan)
        with tqdm(total=total, desc=f"eval {env_id}", unit="ep", disable=not progress) as bar:
            for name, policy in resolved.items():
                bar.set_postfix_str(name)
                all_episodes[name] = rollout(
                    factory,
                    policy,
                    plan,
                    policy_name=name,
                    n_frames=n_frames,
                    max_steps=max_steps,
                    on_episode=lambda _ep: bar.update(1),
                )
        failed = dict(factory.failed)
        if not any(all_episodes.values()):
            raise SubjectSetupError("(all)", RuntimeError(f"no subject of the evaluation could be set up: {failed}"))
        surface = _body_surface(factory, plan)
    results = build_results(
        env_id=env_id,
        env_kwargs=dict(env_kwargs or {}),
        subjects_arg=subjects,
        subjects=[s for s in plan.subjects if s is None or s not in failed],
        failed_subjects=failed,
        seeds=seeds,
        seed=seed,
        specs={n: p if isinstance(p, str) else f"<{type(p).__name__} object>" for n, p in table.items()},
        baseline=baseline,
        episodes=all_episodes,
        n_resamples=n_resamples,
    )
    return Evaluation(results, all_episodes, surface)


def write_compare_report(directory: str | Path, evaluation: Evaluation) -> None:
    """Write ``results.json``, ``report.md``, ``report.html`` and ``figures/`` of ``evaluation`` into
    ``directory`` (usually the temporary directory of :func:`eval.report.atomic_directory`)."""
    text = json.dumps(evaluation.results, indent=2, allow_nan=False) + "\n"
    rp.write_files(directory, {"results.json": text})
    rp.write_report(directory, build_report(evaluation.results, evaluation.episodes, evaluation.surface))


def run_compare(
    env_id: str,
    policies: Sequence[str] | Mapping[str, str | Policy],
    *,
    out: str | Path,
    subjects: str = "test",
    n_subjects: int | None = None,
    episodes: int = 1,
    seed: int = 0,
    baseline: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
    n_frames: int = DEFAULT_FRAMES,
    max_steps: int = DEFAULT_MAX_STEPS,
    n_resamples: int = DEFAULT_RESAMPLES,
    progress: bool = True,
    policy_factories: Mapping[str, PolicyFactory] | None = None,
) -> Path:
    """:func:`evaluate`, then write the report directory ``out`` atomically; returns ``out/report.html``.

    Everything is built in a temporary directory next to ``out`` and renamed at the end: if anything
    fails (an exception, Ctrl-C) ``out`` is left as it was and no partial report exists.
    """
    with rp.atomic_directory(out) as tmp:
        evaluation = evaluate(
            env_id,
            policies,
            subjects=subjects,
            n_subjects=n_subjects,
            episodes=episodes,
            seed=seed,
            baseline=baseline,
            env_kwargs=env_kwargs,
            n_frames=n_frames,
            max_steps=max_steps,
            n_resamples=n_resamples,
            progress=progress,
            policy_factories=policy_factories,
        )
        write_compare_report(tmp, evaluation)
    return Path(out) / "report.html"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``python -m eval.compare``."""
    p = argparse.ArgumentParser(
        prog="python -m eval.compare",
        description="Evaluate policies against a baseline on the same (subject, seed) episodes.",
    )
    p.add_argument("--env", required=True, help="registered env id, e.g. RusCardiac-v0")
    p.add_argument(
        "--policies",
        required=True,
        help="comma-separated specs: isc_admittance, admittance, none, random, zoo:ALGO, path/to/model.zip",
    )
    p.add_argument(
        "--subjects", default="test", help="split name (train, val, test) or ids 1,2,3 (default: test)"
    )
    p.add_argument("--n-subjects", type=int, default=None, help="use only the first N subjects of a split")
    p.add_argument("--episodes", type=int, default=1, help="episodes per subject (seeds seed, seed+1, …)")
    p.add_argument("--seed", type=int, default=0, help="first reset seed")
    p.add_argument("--out", required=True, help="report directory (replaced atomically)")
    p.add_argument(
        "--baseline", default=None, help="policy the others are compared with (default: the first)"
    )
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY:VALUE", help="env keyword arguments")
    p.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS, help="cap on steps per episode")
    p.add_argument("--frames", type=int, default=DEFAULT_FRAMES, help="frames per policy in the montage")
    p.add_argument("--bootstrap-resamples", type=int, default=DEFAULT_RESAMPLES, help="bootstrap resamples")
    p.add_argument(
        "--gym-packages",
        nargs="*",
        default=[],
        metavar="MODULE",
        help="modules to import first (they may register envs and policies)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m eval.compare``; returns the process exit status."""
    args = build_parser().parse_args(argv)
    import rus_gym  # noqa: F401  (registers the rus_gym env ids)

    for module in args.gym_packages:
        importlib.import_module(module)
    try:
        html_path = run_compare(
            args.env,
            parse_policies(args.policies),
            out=args.out,
            subjects=args.subjects,
            n_subjects=args.n_subjects,
            episodes=args.episodes,
            seed=args.seed,
            baseline=args.baseline,
            env_kwargs=parse_env_kwargs(args.env_kwargs),
            n_frames=args.frames,
            max_steps=args.max_steps,
            n_resamples=args.bootstrap_resamples,
            progress=not args.no_progress,
        )
    except KeyboardInterrupt:
        print("interrupted: no report written", file=sys.stderr)
        return 130
    except (RusGymError, ValueError, TypeError, FileExistsError, FileNotFoundError) as exc:
        # errors found after parsing end as argument errors do: one line, no traceback, nothing written
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    print(
        f"Report: {html_path.resolve()}\n  markdown: {(out / 'report.md').resolve()}\n"
        f"  data: {(out / 'results.json').resolve()}"
    )
    failed = json.loads((out / "results.json").read_text())["failed_subjects"]
    if failed:
        for f in failed:
            print(f"error: subject {f['subject']} could not be set up: {f['error']}", file=sys.stderr)
        print(f"{len(failed)} subject(s) could not be set up; the report covers the others", file=sys.stderr)
        return EXIT_FAILED_SUBJECTS
    return 0


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: plug-in modules register their policies
    # in ``eval.compare``'s table.
    from eval.compare import main as _main

    sys.exit(_main())
