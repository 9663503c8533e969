"""How much can the probe's tilt change RusMuscle-v0's reconstruction? ``python -m eval.muscle_headroom``.

Issue #17 asks for an agent that reconstructs the muscles with a surface RMSE 15 % below the paper's law
(``hybrid_pi``) at no worse force error. An agent acts on tilt and depth on top of the law; under the PI force law
a depth offset is integrated away within a second, so what is left to it is the tilt. This command measures how
much any tilt policy could gain, by running the law (no tilt) and the law with each of a grid of constant tilts
(reached at the env's tilt rate, then held) on the same subjects and seed, and reporting:

* per constant tilt: the mean over subjects of the reconstruction RMSE relative to the law, force RMSE, coverage;
* the **per-subject hindsight best**: each subject's lowest RMSE over the grid — what a constant-tilt policy
  could gain if it knew the answer for every subject;
* the **per-segment oracle**: the trajectory cut into ``--segments`` equal arc lengths and, in each, the tilt with
  the lowest mean squared point error (:meth:`~rus_gym.envs.muscle.MuscleEnv.reconstruction_errors`), weighted by
  the law's point count there — an optimistic bound for a policy that changes its tilt along the path (free
  transitions, every choice made with the answer);
* the **no-compression floor**: the law with the simulator's near-field compliance set to 0 — the part of the
  error that comes from the tissue the 3 N push indents (:mod:`rus_gym.ultrasound.simulator`, item 7), which no
  policy that holds the force can remove.

Writes ``results.json`` and ``headroom.md`` to ``--out`` (each whole or not at all) and prints the table.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from eval.headroom import check_tilts, cli_subjects, parse_tilts, write_report

DEFAULT_TILTS: tuple[tuple[float, float], ...] = (
    *((a, b) for a in (-8.0, 0.0, 8.0) for b in (-8.0, 0.0, 8.0)), (-4.0, 0.0), (4.0, 0.0), (0.0, -4.0), (0.0, 4.0))
"""(in-plane, out-of-plane) tilts in degrees: the 3 × 3 grid at ±8° and the four ±4° single-axis tilts."""


@dataclass
class Run:
    """One episode: the subject, the held tilt (deg; ``None`` for the no-compression floor) and its results."""

    subject: int
    tilt: tuple[float, float] | None
    rmse: float
    force_rmse: float
    coverage: float
    execution_time: float
    terminated: bool
    seg_sq: list[float] = field(default_factory=list)  # Σ d² of the points per arc segment (m²)
    seg_n: list[int] = field(default_factory=list)  # points per arc segment


def run_episode(env: Any, subject: int, tilt: tuple[float, float], seed: int, segments: int) -> Run:
    """One episode of the law with ``tilt`` (deg, in-plane and out-of-plane) reached at the env's tilt rate and
    held; the per-point errors binned by arc segment of the main trajectory (re-scan frames in the last)."""
    u = env.unwrapped
    u.reset(seed=seed, options={"subject": subject})
    target = np.deg2rad(np.asarray(tilt, np.float64))
    held = np.zeros(2)
    done, term, info = False, False, {}
    while not done:
        step = np.clip(target - held, -u.max_tilt_step, u.max_tilt_step)
        held += step
        a = np.zeros(3, np.float32)
        a[:2] = step / u.max_tilt_step
        _, _, term, trunc, info = u.step(a)
        done = term or trunc
    err = u.reconstruction_errors()
    ok = np.isfinite(err["distance"])
    d, arc = err["distance"][ok], err["arc"][ok]
    length = float(u.task.cum[-1])  # the main trajectory's arc length
    seg = np.where(np.isfinite(arc), np.floor(np.nan_to_num(arc) / max(length, 1e-9) * segments), segments - 1)
    seg = np.clip(seg.astype(np.int64), 0, segments - 1)
    return Run(subject=int(subject), tilt=(float(tilt[0]), float(tilt[1])),
               rmse=float(info["final_reconstruction_rmse"]), force_rmse=float(info["final_force_rmse"]),
               coverage=float(info["final_coverage"]), execution_time=float(info["final_execution_time"]),
               terminated=bool(term),
               seg_sq=np.bincount(seg, weights=d**2, minlength=segments).tolist(),
               seg_n=np.bincount(seg, minlength=segments).astype(int).tolist())


def segment_oracle(runs: Sequence[Run], law: Run) -> float:
    """RMSE of the per-segment oracle for one subject: in each segment the lowest mean squared point error among
    ``runs``, weighted by ``law``'s point count there."""
    sq = np.array([r.seg_sq for r in runs], np.float64)
    n = np.array([r.seg_n for r in runs], np.float64)
    msq = np.where(n > 0, sq / np.maximum(n, 1.0), np.inf).min(axis=0)
    w = np.asarray(law.seg_n, np.float64)
    use = w > 0
    return float(np.sqrt((msq[use] * w[use]).sum() / w[use].sum()))


def summarise(runs: Sequence[Run]) -> dict[str, Any]:
    """The headroom figures (relative to the law, per subject then averaged) from all runs."""
    by_subject: dict[int, list[Run]] = {}
    for r in runs:
        by_subject.setdefault(r.subject, []).append(r)
    laws = {s: next(r for r in rs if r.tilt == (0.0, 0.0)) for s, rs in by_subject.items()}
    tilts = sorted({r.tilt for r in runs if r.tilt is not None})
    rows = []
    for t in tilts:
        rs = [r for r in runs if r.tilt == t]
        rows.append({"tilt_deg": list(t), "subjects": len(rs),
                     "rmse_mm": 1e3 * float(np.mean([r.rmse for r in rs])),
                     "rmse_vs_law": float(np.mean([r.rmse / laws[r.subject].rmse - 1.0 for r in rs])),
                     "force_rmse_n": float(np.mean([r.force_rmse for r in rs])),
                     "coverage": float(np.mean([r.coverage for r in rs])),
                     "terminated": int(sum(r.terminated for r in rs))})
    best, oracle, floor = [], [], []
    for s, rs in by_subject.items():
        tilted = [r for r in rs if r.tilt is not None]
        best.append(min(r.rmse for r in tilted) / laws[s].rmse - 1.0)
        oracle.append(segment_oracle(tilted, laws[s]) / laws[s].rmse - 1.0)
        floor += [r.rmse / laws[s].rmse - 1.0 for r in rs if r.tilt is None]
    return {"rows": rows, "law_rmse_mm": 1e3 * float(np.mean([r.rmse for r in laws.values()])),
            "law_force_rmse_n": float(np.mean([r.force_rmse for r in laws.values()])),
            "hindsight_best_vs_law": {"mean": float(np.mean(best)), "min": float(np.min(best))},
            "segment_oracle_vs_law": {"mean": float(np.mean(oracle)), "min": float(np.min(oracle))},
            "no_compression_vs_law": ({"mean": float(np.mean(floor)), "min": float(np.min(floor))}
                                      if floor else None)}


def markdown(summary: dict[str, Any], header: str) -> str:
    """The summary as a markdown table and three lines of bounds."""
    lines = [header, "",
             "| tilt in-plane, out-of-plane (°) | reconstruction RMSE | vs the law | force RMSE | coverage |",
             "|---|---|---|---|---|"]
    for r in summary["rows"]:
        t = r["tilt_deg"]
        lines.append(f"| {t[0]:+.0f}, {t[1]:+.0f} | {r['rmse_mm']:.3f} mm | {100 * r['rmse_vs_law']:+.1f} % | "
                     f"{r['force_rmse_n']:.3f} N | {r['coverage']:.3f} |")
    hb, so, nc = (summary["hindsight_best_vs_law"], summary["segment_oracle_vs_law"],
                  summary["no_compression_vs_law"])
    lines += ["", f"- per-subject hindsight best constant tilt: {100 * hb['mean']:+.1f} % (best subject "
              f"{100 * hb['min']:+.1f} %)",
              f"- per-segment oracle: {100 * so['mean']:+.1f} % (best subject {100 * so['min']:+.1f} %)"]
    if nc is not None:
        lines.append(f"- the law without near-field compression (no policy at 3 N reaches it): "
                     f"{100 * nc['mean']:+.1f} % (best subject {100 * nc['min']:+.1f} %)")
    return "\n".join(lines) + "\n"


def headroom(subjects: Any, n_subjects: int | None = None, tilts: Sequence[tuple[float, float]] = DEFAULT_TILTS,
             segments: int = 10, seed: int = 0, segmentation: str = "label_noise",
             no_compression: bool = True, progress: bool = False,
             env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the grid on the env's ``subjects`` (a split, ids or phantom names; the first ``n_subjects``) and
    return ``{"runs": [...], "summary": {...}}``; ``env_kwargs`` go to ``gymnasium.make``."""
    import gymnasium as gym

    import rus_gym  # noqa: F401  (registers the envs)

    if segments < 1:
        raise ValueError(f"segments={segments!r}: must be at least 1")
    tilts = list(tilts)
    if (0.0, 0.0) not in tilts:
        tilts.insert(0, (0.0, 0.0))
    env: Any = gym.make("RusMuscle-v0", **{**dict(env_kwargs or {}), "subjects": subjects, "obs_mode": "features",
                                      "segmentation": segmentation})
    u = env.unwrapped
    check_tilts(tilts, u.max_tilt)
    ids = list(u.subject_ids)[: n_subjects or None]
    runs: list[Run] = []
    for sid in ids:
        for t in tilts:
            runs.append(run_episode(env, sid, t, seed, segments))
            if progress:
                r = runs[-1]
                print(f"subject {sid} tilt {t}: RMSE {1e3 * r.rmse:.3f} mm, force RMSE {r.force_rmse:.3f} N",
                      file=sys.stderr, flush=True)
        if no_compression:
            sim = u.task.sim
            keep = sim.compliance
            sim.compliance = 0.0
            try:
                r = run_episode(env, sid, (0.0, 0.0), seed, segments)
            finally:
                sim.compliance = keep
            r.tilt = None
            runs.append(r)
    env.close()
    return {"env": "RusMuscle-v0", "env_kwargs": dict(env_kwargs or {}), "subjects": [int(i) for i in ids],
            "seed": seed, "segmentation": segmentation,
            "segments": segments, "runs": [asdict(r) for r in runs],
            "summary": summarise(runs)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.muscle_headroom", description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", default="val", help="a split, ids (1000-1019) or a phantom (default val)")
    ap.add_argument("--n-subjects", type=int, default=None, help="only the first N subjects")
    ap.add_argument("--tilts", default=None, help="IN:OUT degrees, comma-separated (default: ±8° grid, ±4° axes)")
    ap.add_argument("--segments", type=int, default=10, help="arc segments of the per-segment oracle (default 10)")
    ap.add_argument("--segmentation", default="label_noise", help="label_noise (default) or unet")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-floor", action="store_true", help="skip the no-compression reference run")
    ap.add_argument("--env-kwargs", nargs="*", default=None, metavar="KEY:VALUE", help="more RusMuscle-v0 kwargs")
    ap.add_argument("--out", required=True, help="directory for results.json and headroom.md")
    ap.add_argument("--progress", action="store_true", help="one line per episode on stderr")
    args = ap.parse_args(argv)
    try:
        from rus_gym.cli_args import parse_env_kwargs

        subjects = cli_subjects(args.subjects)
        tilts = parse_tilts(args.tilts) if args.tilts else list(DEFAULT_TILTS)
        doc = headroom(subjects, args.n_subjects, tilts, args.segments, args.seed, args.segmentation,
                       not args.no_floor, args.progress, parse_env_kwargs(args.env_kwargs))
    except (ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    md = markdown(doc["summary"], f"RusMuscle-v0 tilt headroom: subjects {args.subjects} ({len(doc['subjects'])}), "
                  f"seed {doc['seed']}, segmentation {doc['segmentation']}; the law "
                  f"{doc['summary']['law_rmse_mm']:.3f} mm, force RMSE {doc['summary']['law_force_rmse_n']:.3f} N")
    write_report(args.out, doc, md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
