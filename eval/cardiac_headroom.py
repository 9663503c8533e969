"""How much more of the heart can any tilt policy see in RusCardiac-v0? ``python -m eval.cardiac_headroom``.

Issue #14 (item 6) asks for an agent that sees at least 20 % more of the heart than the paper's system
(``isc_admittance``) on test subjects, at no worse force error. The agent acts on the probe's two tilts (each
limited to ±``max_tilt_deg``, 15°) and its depth, on top of the law; a depth offset is a force error, so what it
has to work with is the tilt. This command measures how much any tilt policy could gain, by running on the same
subjects and reset seed:

* **the law** (``isc_admittance``, the baseline every ratio is taken against);
* **a grid of constant tilts** (in-plane, out-of-plane), each reached at the env's full tilt rate and then held,
  with the ISC's increment cancelled (so the tilt is the one asked) and the law's admittance on depth;
* optionally **named policies** (``--policies zoo:ppo,scripted:heart_steer_no_isc``), to place them in the
  same table.

and reporting, as ratios of the mean over subjects of the visible heart area (``info["heart_area"]``, from the
ground-truth labels) to the law's:

* per constant tilt, the heart area, force RMSE and share of steps at a tilt limit;
* the **best constant tilt** over all subjects;
* each subject's **hindsight best** constant tilt (the law included) — what a constant-tilt policy would see if
  it knew the answer for every subject;
* the **per-segment oracle**: the episode cut into ``--segments`` equal shares of its progress and, in each,
  the run (tilt or the law) with the most heart there, weighted by the law's step count — an optimistic bound
  for a policy that changes its tilt along the path (free, instant transitions, every choice made knowing the
  answer). With many segments (``--segments 100``) it bounds the best step-by-step choice among the grid.

A subject that cannot be set up (:class:`~rus_gym.errors.SubjectSetupError`) is left out and listed under
``skipped``, as :mod:`eval.compare` does. ``--env-kwargs action_mode:absolute`` measures the constant tilts
without the residual action's bound (in residual mode the action, ±1 step, can cancel an ISC increment at its
full step but not move against it); the policies must then be ones that act in that mode.

Writes ``results.json`` and ``headroom.md`` to ``--out`` (each whole or not at all) and prints the table.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from eval.headroom import check_tilts, cli_subjects, parse_tilts, write_report

ENV_ID = "RusCardiac-v0"
LAW = "isc_admittance"

DEFAULT_TILTS: tuple[tuple[float, float], ...] = tuple(
    (a, b) for a in (-15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0) for b in (-15.0, -10.0, -5.0, 0.0, 5.0, 10.0, 15.0))
"""(in-plane, out-of-plane) tilts in degrees: the 7 × 7 grid over ±15° (the env's limit) in 5° steps."""


@dataclass
class Run:
    """One episode: the subject, what acted (``"tilt"`` with its held ``tilt`` in deg, else a policy's name) and
    its per-episode means."""

    subject: int
    policy: str
    tilt: tuple[float, float] | None
    heart_area: float
    mu0: float
    force_rmse: float
    at_tilt_limit: float
    tilt_deg_mean: tuple[float, float]  # the episode's mean (in-plane, out-of-plane) tilt, deg
    steps: int
    terminated: bool
    seg_sum: list[float] = field(default_factory=list)  # Σ heart area of the steps per progress segment
    seg_n: list[int] = field(default_factory=list)  # steps per progress segment


def _segments_of(progress: np.ndarray, segments: int) -> np.ndarray:
    return np.clip(np.floor(np.asarray(progress, np.float64) * segments).astype(np.int64), 0, segments - 1)


class _ExactHold:
    """Absolute mode: both tilts driven to ``tilt_deg`` at the full tilt rate and held exactly, the admittance's
    Δz (the ``law_depth`` feature) applied by hand; SB3's ``predict`` interface."""

    def __init__(self, env: Any, tilt_deg: tuple[float, float]):
        from rus_gym.envs.cardiac import FEATURE_INDEX

        u = env.unwrapped
        self._i = FEATURE_INDEX["tilt_inplane"], FEATURE_INDEX["tilt_outplane"], FEATURE_INDEX["law_depth"]
        self._target = np.deg2rad(np.asarray(tilt_deg, np.float64))
        self._lim, self._step = float(u.max_tilt), float(u.max_tilt_step)

    def predict(self, obs: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        i_in, i_out, i_dz = self._i
        a = np.zeros(3, np.float32)
        a[0] = np.clip((self._target[0] - obs[i_in] * self._lim) / self._step, -1.0, 1.0)
        a[1] = np.clip((self._target[1] - obs[i_out] * self._lim) / self._step, -1.0, 1.0)
        a[2] = obs[i_dz]
        return a, state


def run_episode(env: Any, subject: int, seed: int, segments: int, tilt: tuple[float, float] | None = None,
                policy: Any = None, name: str = "tilt") -> Run:
    """One episode of ``env`` (features observations) on ``subject`` through :func:`eval.rollout.run_episode`:
    ``policy`` acting (deterministic) or, with ``tilt`` (deg), both tilts driven to it at the full tilt rate and
    held, the depth the admittance law's — in residual mode by :class:`policies.scripted.HeartHold` (the ISC's
    increment cancelled as far as the action can), in absolute mode exactly."""
    from eval.rollout import run_episode as rollout
    from policies.scripted import HeartHold
    from rus_gym.envs.base import ActionMode

    if tilt is not None:
        residual = env.unwrapped.action_mode is ActionMode.RESIDUAL
        policy = HeartHold(env, tilt_deg=tilt) if residual else _ExactHold(env, tilt)
    ep = rollout(env, policy, policy_name=name, seed=seed, subject=subject, reset_options={"subject": subject})
    m, tr = ep.metrics, ep.traces
    area = tr["heart_area"]
    seg = _segments_of(tr["progress"], segments)
    return Run(subject=int(subject), policy=name, tilt=None if tilt is None else (float(tilt[0]), float(tilt[1])),
               heart_area=m["mean_heart_area"], mu0=m["mean_mu0"], force_rmse=m["force_rmse"],
               at_tilt_limit=m["mean_at_tilt_limit"],
               tilt_deg_mean=(float(np.rad2deg(m["mean_tilt_inplane"])), float(np.rad2deg(m["mean_tilt_outplane"]))),
               steps=int(m["length"]), terminated=bool(m["terminated"]),
               seg_sum=np.bincount(seg, weights=area, minlength=segments).tolist(),
               seg_n=np.bincount(seg, minlength=segments).astype(int).tolist())


def segment_oracle(runs: Sequence[Run], law: Run) -> float:
    """Heart area of the per-segment oracle for one subject: in each segment the largest mean heart area among
    ``runs`` (where they have steps there), weighted by ``law``'s step count."""
    s = np.array([r.seg_sum for r in runs], np.float64)
    n = np.array([r.seg_n for r in runs], np.float64)
    best = np.where(n > 0, s / np.maximum(n, 1.0), -np.inf).max(axis=0)
    w = np.asarray(law.seg_n, np.float64)
    use = (w > 0) & np.isfinite(best)
    return float((best[use] * w[use]).sum() / w[use].sum())


def _ratio(x: float, ref: float) -> float:
    return x / ref - 1.0 if ref > 0 else float("nan")


def summarise(runs: Sequence[Run]) -> dict[str, Any]:
    """The headroom figures from all runs: per-subject values averaged over subjects, then taken as a ratio to
    the law's mean (as ``eval.compare`` states its percentages)."""
    by_subject: dict[int, list[Run]] = {}
    for r in runs:
        by_subject.setdefault(r.subject, []).append(r)
    missing = [s for s, rs in by_subject.items() if not any(r.policy == LAW for r in rs)]
    if missing:
        raise ValueError(f"runs of subjects {missing} have no {LAW} run to compare with")
    laws = {s: next(r for r in rs if r.policy == LAW) for s, rs in by_subject.items()}
    law_area = float(np.mean([r.heart_area for r in laws.values()]))

    def row(rs: Sequence[Run], **key: Any) -> dict[str, Any]:
        area = float(np.mean([r.heart_area for r in rs]))
        return {**key, "subjects": len(rs), "heart_area": area, "vs_law": _ratio(area, law_area),
                "mu0": float(np.mean([r.mu0 for r in rs])),
                "force_rmse_n": float(np.mean([r.force_rmse for r in rs])),
                "at_tilt_limit": float(np.mean([r.at_tilt_limit for r in rs])),
                "terminated": int(sum(r.terminated for r in rs))}

    policies = [p for p in dict.fromkeys(r.policy for r in runs) if p != "tilt"]
    prow = [row([r for r in runs if r.policy == p], policy=p) for p in policies]
    tilts = sorted({r.tilt for r in runs if r.tilt is not None})
    trow = [row([r for r in runs if r.tilt == t], tilt_deg=list(t)) for t in tilts]
    best_const = max(trow, key=lambda r: r["heart_area"]) if trow else None
    hind, oracle = [], []
    for s, rs in by_subject.items():
        cand = [r for r in rs if r.tilt is not None] + [laws[s]]
        hind.append(max(r.heart_area for r in cand))
        oracle.append(segment_oracle(cand, laws[s]))
    return {"law": {"heart_area": law_area, "mu0": float(np.mean([r.mu0 for r in laws.values()])),
                    "force_rmse_n": float(np.mean([r.force_rmse for r in laws.values()]))},
            "subjects": len(by_subject), "policies": prow, "tilts": trow,
            "best_constant": best_const,
            "hindsight_best": {"heart_area": float(np.mean(hind)), "vs_law": _ratio(float(np.mean(hind)), law_area)},
            "segment_oracle": {"heart_area": float(np.mean(oracle)),
                               "vs_law": _ratio(float(np.mean(oracle)), law_area)}}


def markdown(summary: dict[str, Any], header: str, segments: int) -> str:
    """The summary as markdown: the bounds and policies first, then the tilt grid."""
    def line(label: str, r: dict[str, Any]) -> str:
        extra = (f" | {r['force_rmse_n']:.3f} N | {100 * r['at_tilt_limit']:.0f} %" if "force_rmse_n" in r
                 else " | | ")
        return f"| {label} | {r['heart_area']:.4f} | {100 * r['vs_law']:+.1f} %{extra} |"

    law = summary["law"]
    cols = "| visible heart area | vs the law | force RMSE | at a tilt limit |"
    lines = [header, "", f"| {cols}", "|---|---|---|---|---|",
             f"| `{LAW}` (the law) | {law['heart_area']:.4f} | — | {law['force_rmse_n']:.3f} N | |"]
    for r in summary["policies"]:
        if r["policy"] != LAW:
            lines.append(line(f"`{r['policy']}`", r))
    b = summary["best_constant"]
    if b is not None:
        lines.append(line(f"best constant tilt over all subjects ({b['tilt_deg'][0]:+.0f}°, "
                          f"{b['tilt_deg'][1]:+.0f}°)", b))
    lines.append(line("each subject's best constant tilt (or the law), in hindsight", summary["hindsight_best"]))
    lines.append(line(f"per-segment oracle ({segments} segments), in hindsight", summary["segment_oracle"]))
    lines += ["", f"| tilt in-plane, out-of-plane (°) {cols}", "|---|---|---|---|---|"]
    for r in summary["tilts"]:
        t = r["tilt_deg"]
        lines.append(line(f"{t[0]:+.0f}, {t[1]:+.0f}", r))
    return "\n".join(lines) + "\n"


def _subject_runs(args: tuple[int, list[tuple[float, float]], list[str], int, int, dict[str, Any], bool]
                  ) -> list[Run]:
    """All runs of one subject, in one env (a worker process's unit of work)."""
    import gymnasium as gym

    import rus_gym  # noqa: F401  (registers the envs)
    from policies.registry import resolve_policy
    from rus_gym.errors import SubjectSetupError

    sid, tilts, policies, seed, segments, env_kwargs, progress = args
    env: Any = gym.make(ENV_ID, **{**env_kwargs, "subjects": [sid], "obs_mode": "features"})
    try:
        runs = [run_episode(env, sid, seed, segments, policy=resolve_policy(p, env, ENV_ID, seed=seed), name=p)
                for p in [LAW, *policies]]
        runs += [run_episode(env, sid, seed, segments, tilt=t) for t in tilts]
    except SubjectSetupError as exc:  # as eval.compare does: recorded and left out, the others go on
        print(f"subject {sid} skipped: {exc}", file=sys.stderr, flush=True)
        return []
    finally:
        env.close()
    if progress:
        law = runs[0]
        best = max(runs, key=lambda r: r.heart_area)
        print(f"subject {sid}: law {law.heart_area:.3f}, best {best.policy} {best.tilt} {best.heart_area:.3f}",
              file=sys.stderr, flush=True)
    return runs


def headroom(subjects: Any, n_subjects: int | None = None, tilts: Sequence[tuple[float, float]] = DEFAULT_TILTS,
             policies: Sequence[str] = (), segments: int = 10, seed: int = 0, workers: int = 1,
             progress: bool = False, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the law, ``policies`` and the tilt grid on the env's ``subjects`` (a split, ids or phantom names; the
    first ``n_subjects``) in ``workers`` processes; ``{"runs": [...], "summary": {...}}``."""
    import gymnasium as gym

    import rus_gym  # noqa: F401  (registers the envs)

    if segments < 1:
        raise ValueError(f"segments={segments!r}: must be at least 1")
    if workers < 1:
        raise ValueError(f"workers={workers!r}: must be at least 1")
    policies = [p for p in policies if p != LAW]
    kw = dict(env_kwargs or {})
    for k in ("subjects", "obs_mode"):
        if k in kw:
            raise ValueError(f"env_kwargs[{k!r}]={kw[k]!r}: set by this command; allowed: the env's other kwargs")
    probe: Any = gym.make(ENV_ID, **{**kw, "subjects": subjects, "obs_mode": "features"})
    try:
        check_tilts(tilts, probe.unwrapped.max_tilt)
        from policies.registry import resolve_policy

        for p in policies:  # an unknown name fails here, with the allowed ones, not in a worker
            resolve_policy(p, probe, ENV_ID, seed=seed)
        ids = [int(i) for i in list(probe.unwrapped.subject_ids)[: n_subjects or None]]
    finally:
        probe.close()
    jobs = [(sid, list(tilts), list(policies), seed, segments, kw, progress) for sid in ids]
    if workers == 1:
        per_subject = [_subject_runs(j) for j in jobs]
    else:
        # spawned, not forked: the parent has opened an env (threads, memory-mapped volumes)
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            per_subject = list(pool.map(_subject_runs, jobs))
    runs = [r for rs in per_subject for r in rs]
    skipped = [sid for sid, rs in zip(ids, per_subject) if not rs]
    if not runs:
        raise ValueError(f"subjects={ids}: none could be set up")
    return {"env": ENV_ID, "env_kwargs": kw, "subjects": [s for s in ids if s not in skipped], "skipped": skipped,
            "seed": seed, "segments": segments,
            "policies": [LAW, *policies], "runs": [asdict(r) for r in runs], "summary": summarise(runs)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.cardiac_headroom", description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", default="val", help="a split, ids (1000-1019) or a phantom (default val)")
    ap.add_argument("--n-subjects", type=int, default=None, help="only the first N subjects")
    ap.add_argument("--tilts", default=None,
                    help="IN:OUT degrees, comma-separated (default: the 7 × 7 grid over ±15° in 5° steps)")
    ap.add_argument("--policies", default="", help="policies to add to the table, comma-separated (e.g. zoo:ppo)")
    ap.add_argument("--segments", type=int, default=10, help="progress segments of the per-segment oracle (10)")
    ap.add_argument("--seed", type=int, default=0, help="reset seed of every episode (default 0)")
    ap.add_argument("--workers", type=int, default=1, help="worker processes, one subject each at a time (1)")
    ap.add_argument("--env-kwargs", nargs="*", default=None, metavar="KEY:VALUE", help="more RusCardiac-v0 kwargs")
    ap.add_argument("--out", required=True, help="directory for results.json and headroom.md")
    ap.add_argument("--progress", action="store_true", help="one line per subject on stderr")
    args = ap.parse_args(argv)
    try:
        from rus_gym.cli_args import parse_env_kwargs

        tilts = parse_tilts(args.tilts) if args.tilts else list(DEFAULT_TILTS)
        policies = [p.strip() for p in args.policies.split(",") if p.strip()]
        doc = headroom(cli_subjects(args.subjects), args.n_subjects, tilts, policies, args.segments, args.seed,
                       args.workers, args.progress, parse_env_kwargs(args.env_kwargs))
    except (ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    md = markdown(doc["summary"], f"{ENV_ID} tilt headroom: subjects {args.subjects} ({len(doc['subjects'])}), "
                  f"seed {doc['seed']}; ratios of mean visible heart area to the law's", doc["segments"])
    write_report(args.out, doc, md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
