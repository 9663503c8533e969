"""Baseline-versus-policy evaluation: run policies on the same (subject, seed) episodes and report them.

Usage::

    python -m eval.compare --env RusCardiac-v0 --policies isc_admittance,admittance,none,zoo:ppo \\
        --subjects test --episodes 3 --seed 0 --out reports/cardiac [--baseline isc_admittance] \\
        [--env-kwargs key:value ...] [--n-subjects K] [--gym-packages MODULE ...] \\
        [--backend {local,ray}] [--address ADDR] [--workers N]

``--backend ray`` runs the episodes as Ray tasks on ``--workers`` worker processes (one env each, one
torch/BLAS thread; :mod:`eval.ray_backend`), on a running cluster with ``--address`` (``auto`` or
``HOST:PORT``), and writes the same results.json as the local backend (byte for byte apart from
``created_utc``; and ``commit``/``dirty`` record the tree as it is when each run ends). Ray is the optional
extra ``pip install -e .[distributed]``; without it the option fails with that message.

From Python: :func:`run_compare` (same arguments; returns the path of ``report.html``) or
:func:`evaluate` (no files; takes policy objects too, e.g. an agent being trained).

A policy that names a baseline with env kwargs of its own (``Baseline.env_kwargs``, e.g. a fixed base
placement) runs in envs built with those merged over ``--env-kwargs``; the baseline's value wins a key both
set (a :class:`policies.baselines.BaselineEnvKwargsWarning` says so). ``policies[i].env_kwargs`` in
results.json records the env kwargs each policy actually ran with (``env.kwargs``: the user's).

Every policy runs ``--episodes`` episodes on every subject (reset seeds ``seed, seed + 1, …``), so that
episodes pair across policies by ``(subject, seed)``. ``DIR`` receives

- ``results.json``: env id and version, env kwargs, subjects, seeds, commit; per policy every episode's
  metrics; ``summary[policy][metric] = {"mean", "ci95": [lo, hi], "n"}`` (percentile bootstrap, fixed
  seed); ``comparisons``: ``{"policy", "baseline", "metric", "diff_mean", "ci95", "paired", "n"}`` for
  every other policy and metric (policy − baseline, paired by (subject, seed) when possible);
  ``per_subject[policy][subject][metric]`` (mean over seeds); ``units[metric]`` (SI, ``""`` if none);
- ``report.md`` (+ ``figures/*.png``) and a self-contained ``report.html`` (:mod:`eval.compare_report`): a
  headline of the env's declared key measures (each policy against the baseline, with its interval, a verdict
  and a chart), the run, the summary table, the
  differences to the baseline with their intervals, per-subject tables, steering angle and image quality
  along the path per policy (as Tang 2024 Fig. 13), force traces and histograms, a montage of frames
  (renders, and the B-mode ``"image"`` observation when there is one), the probe paths in 3D.

The directory is written atomically (:func:`eval.report.atomic_directory`): a run that fails or is
interrupted leaves no partial report.

A subject that cannot be set up (:class:`rus_gym.errors.SubjectSetupError` at reset, e.g. its plan fails) is
skipped for every policy: the report covers the others and lists it (``failed_subjects`` in results.json,
with its error), and the command exits with status 3 after writing the report.

Policy specs (:mod:`policies.registry`): a baseline the env declares (RusCardiac-v0: ``isc_admittance``,
``admittance``, ``none``, ``random`` → ``policies.baselines.make_baseline(name, env, seed)``), ``zoo:ALGO``
(→ ``policies.load(f"{env_id}/{algo}")``), ``scripted:NAME`` (a hand-written law beyond the papers',
:mod:`policies.scripted`; RusForensic-v0: ``fan_sweep``), a path to an SB3 ``.zip`` (→ ``policies.zoo.load_file``;
a run's ``best_model.zip`` uses the ``best_vecnormalize.pkl`` beside it), or a name
registered with :func:`register_policy` (e.g. by a module given to ``--gym-packages``). Results and statistics
live in :mod:`eval.results`, units and metric directions there come from the env's declared signals.

If the env exposes ``env.unwrapped.body_surface_points() -> (N, 3)`` (world m), the 3D plot draws the
paths over it.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm import tqdm

from eval import report as rp
from eval.compare_report import (  # noqa: F401  (re-exported: the report's parts)
    build_figures,
    build_report,
    difference_table,
    headline,
    per_subject_tables,
    summary_table,
)
from eval.ray_backend import BACKENDS, EpisodeJob, check_workers, require_ray, run_episodes
from eval.results import (  # noqa: F401  (re-exported: the results' parts)
    SCHEMA_VERSION,
    build_results,
    metric_names,
    metric_unit,
    subject_label,
    summarise,
)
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
from eval.stats import DEFAULT_RESAMPLES
from policies.normalize import NormalizedObsPolicy, with_obs_normalisation  # noqa: F401  (re-exported)
from policies.registry import (  # noqa: F401  (re-exported: eval.compare is where plug-ins register policies)
    PolicyFactory,
    parse_policies,
    policy_env_kwargs,
    policy_label,
    register_policy,
    resolve_policy,
    unregister_policy,
)
from rus_gym.cli_args import parse_env_kwargs
from rus_gym.errors import RusGymError, SubjectSetupError, check_choice

SPLIT_NAMES: tuple[str, ...] = ("train", "val", "test")
EXIT_FAILED_SUBJECTS = 3
"""Exit status of ``python -m eval.compare`` when the report was written but some subjects could not be set up."""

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
            from rus_gym.anatomy.phantoms import PHANTOM_IDS

            check_choice("subjects", split, [*map(str, splits), *PHANTOM_IDS, "<id>,<id>,…", "<id>-<id>"])
            return list(splits[split])
    return None


def _explicit_ids(text: str) -> list[int | str] | None:
    """``"1100-1102,cirs_thyroid_074,-3"`` → ids (ranges expanded, bench phantoms' names → their ids), or None
    when ``text`` is not such a list (a split name)."""
    from rus_gym.anatomy.phantoms import PHANTOM_IDS
    from rus_gym.cli_args import parse_ids

    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts or not all(p in PHANTOM_IDS or re.fullmatch(r"-?\d+(--?\d+)?", p) for p in parts):
        return None
    out: list[int | str] = []
    for p in parts:
        out.extend([PHANTOM_IDS[p]] if p in PHANTOM_IDS else parse_ids(p))
    return out


def resolve_subjects(arg: str, limit: int | None = None) -> list[int | str] | str:
    """``"1,2,3"`` → ``[1, 2, 3]``; a split name → its subject ids (or the name itself when unknown yet).

    ``limit`` keeps the first ``limit`` ids of a split. A split name that rus_gym cannot resolve is handed
    to the env as ``subjects="test"``; its episodes are then not fixed to a subject.
    """
    if limit is not None and (int(limit) != limit or limit < 1):
        raise ValueError(f"n_subjects={limit!r} is invalid; allowed: an integer >= 1 or None (all)")
    text = arg.strip()
    explicit = _explicit_ids(text)
    if explicit is not None:
        return explicit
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


def _ray_rollouts(
    env_id: str,
    subject_set: list[int | str] | str,
    run_kwargs: Mapping[str, dict[str, Any]],
    factories: Mapping[str, EnvFactory],
    policies: Mapping[str, Any],
    plan: EpisodePlan,
    *,
    seed: int,
    n_frames: int,
    max_steps: int,
    address: str | None,
    workers: int | None,
    modules: Sequence[str],
    on_episode: Any,
) -> tuple[dict[str, list[Episode]], dict[int | str, str]]:
    """:func:`rollout` of every policy on the Ray backend: the same episodes, frames for the first episode of
    each policy, the subjects that could not be set up (id → error, in the order the local backend finds them)."""
    def job(i: int, name: str, subject: int | str | None, s: int, frames: int) -> EpisodeJob:
        return EpisodeJob(index=i, env_id=env_id, env_kwargs=factories[name].env_kwargs, subjects=subject_set,
                          policy_name=name, policy=policies[name], subject=subject, seed=s, n_frames=frames,
                          max_steps=max_steps, policy_seed=seed)

    flat = [(name, k, subj, s) for name in policies for k, (subj, s) in enumerate(plan)]
    jobs = [job(i, name, subj, s, n_frames if k == 0 else 0) for i, (name, k, subj, s) in enumerate(flat)]
    outcomes = run_episodes(jobs, workers=workers, address=address, modules=modules,
                            on_outcome=lambda _o: on_episode())
    failed: dict[int | str, str] = {}
    episodes: dict[str, list[Episode]] = {name: [] for name in policies}
    framed: set[str] = set()  # policies whose first episode (the one with frames) ran
    for j, out in zip(jobs, outcomes, strict=True):
        if out.failed_subject is not None:
            failed.setdefault(out.failed_subject, str(out.error))
        else:
            episodes[j.policy_name].append(out.episode)
            if j.n_frames > 0:
                framed.add(j.policy_name)
    # frames come from a policy's first episode that ran: re-run it with frames when the first planned one failed
    redo = [job(len(jobs) + n, name, eps[0].subject, eps[0].seed, n_frames)
            for n, (name, eps) in enumerate(episodes.items()) if n_frames > 0 and eps and name not in framed]
    if redo:
        for j, out in zip(redo, run_episodes(redo, workers=workers, address=address, modules=modules), strict=True):
            if out.episode is not None:
                episodes[j.policy_name][0] = out.episode
    return episodes, failed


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


def baseline_label(table: Mapping[str, str | Policy], baseline: str | None) -> str:
    """The report name of ``baseline``: the first policy when ``None``, a report name as it is, or the spec a
    policy was given by (``zoo:ppo/train96`` → its report name ``train96``)."""
    if baseline is None:
        return next(iter(table))
    if baseline not in table:
        by_spec = {spec: name for name, spec in table.items() if isinstance(spec, str)}
        baseline = by_spec.get(baseline, baseline)
    return check_choice("baseline", baseline, list(table))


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
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    modules: Sequence[str] = (),
) -> Evaluation:
    """Run every policy on every (subject, seed) episode and summarise; writes nothing.

    ``policies`` are specs (see :func:`resolve_policy`), or a mapping report name → spec or policy object
    (e.g. a model being trained). ``baseline`` is one of the report names (default: the first).

    ``backend="ray"`` runs the episodes on ``workers`` Ray workers (:mod:`eval.ray_backend`; ``address``: a
    running cluster, default a local instance) and gives the same results as ``"local"``; ``modules`` are
    imported in every worker first (the ``--gym-packages``). Specs of ``policy_factories`` and policy objects
    are resolved here and pickled to the workers; every other spec is resolved in the worker.
    """
    check_choice("backend", backend, BACKENDS)
    if backend == "ray":
        require_ray()
        check_workers(workers)
    check_choice("env", env_id, list(gym.registry))
    table = _policy_table(policies)
    baseline = baseline_label(table, baseline)
    seeds = episode_seeds(seed, episodes)
    subject_set = resolve_subjects(subjects, n_subjects)
    user_kwargs = dict(env_kwargs or {})
    run_kwargs = {
        name: policy_env_kwargs(p, env_id, user_kwargs, policy_factories, name=name) for name, p in table.items()
    }
    failed: dict[int | str, str] = {}  # shared by every factory: a subject that fails is skipped for all
    with contextlib.ExitStack() as stack:
        factories: list[EnvFactory] = []

        def factory_for(kwargs: dict[str, Any]) -> EnvFactory:
            for f in factories:
                if f.user_kwargs == kwargs:
                    return f
            f = stack.enter_context(EnvFactory(env_id, subject_set, kwargs))
            f.failed = failed
            factories.append(f)
            return f

        policy_factory = {name: factory_for(kw) for name, kw in run_kwargs.items()}
        first = policy_factory[next(iter(table))]
        first.env_for(None)  # detects what the env takes (subjects, the subject option)
        plan = EpisodePlan(first.fixed_subjects(), seeds)
        resolved = {
            name: resolve_policy(p, policy_factory[name].env_for(None)[0], env_id, policy_factories, seed=seed)
            if isinstance(p, str) else p
            for name, p in table.items()
        }
        all_episodes: dict[str, list[Episode]] = {}
        total = len(resolved) * len(plan)
        with tqdm(total=total, desc=f"eval {env_id}", unit="ep", disable=not progress) as bar:
            if backend == "ray":
                shipped = {
                    name: p if isinstance(p, str) and p not in (policy_factories or {}) else resolved[name]
                    for name, p in table.items()
                }
                all_episodes, ray_failed = _ray_rollouts(
                    env_id, subject_set, run_kwargs, policy_factory, shipped, plan, seed=seed,
                    n_frames=n_frames, max_steps=max_steps, address=address, workers=workers, modules=modules,
                    on_episode=lambda: bar.update(1),
                )
                failed.update(ray_failed)
            for name, policy in resolved.items() if backend == "local" else ():
                bar.set_postfix_str(name)
                all_episodes[name] = rollout(
                    policy_factory[name],
                    policy,
                    plan,
                    policy_name=name,
                    n_frames=n_frames,
                    max_steps=max_steps,
                    on_episode=lambda _ep: bar.update(1),
                )
        # a subject found failing by a later policy (in envs of other kwargs) is dropped for every policy
        all_episodes = {n: [ep for ep in eps if ep.subject is None or ep.subject not in failed]
                        for n, eps in all_episodes.items()}
        if not any(all_episodes.values()):
            raise SubjectSetupError("(all)", RuntimeError(f"no subject of the evaluation could be set up: {failed}"))
        surface = _body_surface(first, plan)
    results = build_results(
        env_id=env_id,
        env_kwargs=user_kwargs,
        subjects_arg=subjects,
        subjects=[s for s in plan.subjects if s is None or s not in failed],
        failed_subjects=dict(failed),
        seeds=seeds,
        seed=seed,
        specs={n: p if isinstance(p, str) else f"<{type(p).__name__} object>" for n, p in table.items()},
        policy_env_kwargs=run_kwargs,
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
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    modules: Sequence[str] = (),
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
            backend=backend,
            address=address,
            workers=workers,
            modules=modules,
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
        help="comma-separated specs: the env's baselines (e.g. isc_admittance, moruss, random), zoo:ALGO, "
        "scripted:NAME (e.g. scripted:fan_sweep), path/to/model.zip",
    )
    p.add_argument(
        "--subjects", default="test",
        help="split name (train, val, test, ood), or ids, ranges and bench phantoms' names: "
             "1100-1104,cirs_thyroid_074 (default: test)",
    )
    p.add_argument("--n-subjects", type=int, default=None, help="use only the first N subjects of a split")
    p.add_argument("--episodes", type=int, default=1, help="episodes per subject (seeds seed, seed+1, …)")
    p.add_argument("--seed", type=int, default=0, help="first reset seed")
    p.add_argument("--out", required=True, help="report directory (replaced atomically)")
    p.add_argument(
        "--baseline", default=None,
        help="policy the others are compared with, by its report name or its spec (default: the first)"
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
    p.add_argument("--backend", choices=BACKENDS, default="local",
                   help="local: episodes in this process; ray: episodes as Ray tasks (pip install -e .[distributed])")
    p.add_argument("--address", default=None,
                   help="ray: a running cluster (auto, or HOST:PORT as 'ray start --head' prints; default: local)")
    p.add_argument("--workers", type=int, default=None, help="ray: worker processes (default: the cluster's CPUs)")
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
            backend=args.backend,
            address=args.address,
            workers=args.workers,
            modules=args.gym_packages,
        )
    except KeyboardInterrupt:
        print("interrupted: no report written", file=sys.stderr)
        return 130
    except (RusGymError, ValueError, TypeError, FileExistsError, FileNotFoundError, ImportError) as exc:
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
