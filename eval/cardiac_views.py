"""Does the cardiac plan look at the heart? ``python -m eval.cardiac_views --subjects 1100-1119 [--roi R]``.

For each subject, RusCardiac-v0's scripted plan (Tang's pipeline, cached) is rendered pose by pose at the
planned probe poses (every ``--stride``-th pose of all eight paths, the probe on the skin, every scanline
coupled) and the ground-truth label frame is read: the **share of planned poses with heart in the sector**
(any myocardium or blood-pool pixel of the heart in the field of view) and the **visible heart area** (heart
pixels that are imaged unshadowed — :attr:`rus_gym.ultrasound.simulator.Frame.visible` — as a fraction of the
sector). Issue #14's bar: the share ≥ 0.9 for every test subject 1100–1119.

With ``--correlation``, it also runs ``isc_admittance`` and ``random`` episodes (one path each) on the subjects
and reports, frame by frame, the Spearman rank correlation of the env's image-quality signal
(``info["image_quality"]``) and of Tang's μ0 with the visible heart area (issue #14: ≥ 0.5 for the former).

With ``--heart-prior`` it instead fits RusCardiac-v0's heart prior
(:data:`rus_gym.envs.cardiac.HEART_PRIOR_OFFSET`): the mean offset, in the body frame, from the centroid of the
planned probe positions to the heart's centre over the given (training) subjects, its spread, and how far the
prior lands from each subject's heart.

Writes a JSON summary (``--out``) and prints one row per subject.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def subject_views(env: Any, subject_id: int, stride: int = 4) -> dict[str, Any]:
    """The share of planned poses with heart in the sector and the visible heart area there, for one subject."""
    task = env.unwrapped._build_task(subject_id)
    sim, sc = task.sim, task.scene
    lut, sector = task.heart_lut, task.sector_px
    seen, area, per_path = [], [], []
    for P in task.paths:
        hits = []
        for T in P[::stride]:
            fr = sim.render(sc.T_body_world @ T)
            tgt = lut[fr.labels]
            hits.append(bool(tgt.any()))
            seen.append(hits[-1])
            area.append(float(np.count_nonzero(tgt & fr.visible)) / sector)
        per_path.append(float(np.mean(hits)))
    return {"subject": int(subject_id), "share_heart_in_sector": float(np.mean(seen)),
            "mean_visible_heart_area": float(np.mean(area)), "share_per_path": per_path, "poses": len(seen)}


def quality_correlation(ids: list[int], policies: Sequence[str] = ("isc_admittance", "random"),
                        seed: int = 0) -> dict[str, Any]:
    """Spearman ρ over all frames of one episode per subject and policy: image quality vs visible heart area, and
    μ0 vs visible heart area."""
    import gymnasium as gym
    from scipy.stats import spearmanr

    from policies.baselines import make_baseline

    q, mu0, area = [], [], []
    for sid in ids:
        for name in policies:
            env = gym.make("RusCardiac-v0", subjects=[sid], obs_mode="features")
            pol = make_baseline(name, env)
            obs, _ = env.reset(seed=seed)
            done = False
            while not done:
                a, _ = pol.predict(obs, deterministic=True)
                obs, _, term, trunc, info = env.step(a)
                q.append(info["image_quality"])
                mu0.append(info["mu0"])
                area.append(info["heart_area"])
                done = term or trunc
            env.close()
    rho_q = float(spearmanr(q, area).statistic)
    rho_mu0 = float(spearmanr(mu0, area).statistic)
    return {"policies": list(policies), "frames": len(q), "spearman_quality_vs_heart_area": rho_q,
            "spearman_mu0_vs_heart_area": rho_mu0}


def heart_prior_fit(env: Any, ids: Sequence[int]) -> dict[str, Any]:
    """The heart prior's offset fitted on ``ids``: mean and sd (body frame, m) of heart centre − plan centroid;
    the distance from that fitted prior to each true centre; and the distance from the env's shipped prior
    (:data:`~rus_gym.envs.cardiac.HEART_PRIOR_OFFSET` of the env's ROI) — the residual a policy faces on
    subjects outside the fit."""
    from rus_gym.anatomy import make_subject
    from rus_gym.envs.cardiac import HEART_PRIOR_OFFSET, plan_centroid

    offsets = []
    for sid in ids:
        task = env.unwrapped._build_task(int(sid))
        heart = np.asarray(make_subject(int(sid)).landmarks["heart"], dtype=np.float64)
        offsets.append(heart - plan_centroid(task.paths, task.scene.T_body_world))
    D = np.array(offsets)
    mean = D.mean(axis=0)
    resid = np.linalg.norm(D - mean, axis=1)
    shipped = np.linalg.norm(D - np.asarray(HEART_PRIOR_OFFSET[env.unwrapped.roi]), axis=1)
    return {"subjects": [int(i) for i in ids], "offset_m": mean.tolist(), "sd_m": D.std(axis=0).tolist(),
            "residual_mm": {"mean": float(resid.mean() * 1e3), "max": float(resid.max() * 1e3)},
            "shipped_prior_to_heart_mm": {"mean": float(shipped.mean() * 1e3), "max": float(shipped.max() * 1e3)},
            "per_subject_offset_m": D.tolist()}


def main(argv: Sequence[str] | None = None) -> int:
    import gymnasium as gym

    import rus_gym  # noqa: F401  (registers the envs)

    ap = argparse.ArgumentParser(prog="python -m eval.cardiac_views", description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", default="1100-1119", help="ids: 1100-1119 or 1,2,3 (default 1100-1119)")
    ap.add_argument("--roi", default="parasternal", help="RusCardiac-v0's roi= (parasternal or tang2024)")
    ap.add_argument("--stride", type=int, default=4, help="every k-th planned pose (default 4)")
    ap.add_argument("--out", default=None, help="JSON summary path")
    ap.add_argument("--correlation", action="store_true",
                    help="also the frame-by-frame Spearman ρ of image quality (and μ0) with the visible heart area")
    ap.add_argument("--heart-prior", action="store_true",
                    help="fit the env's heart prior offset on these subjects (use training subjects) instead")
    args = ap.parse_args(argv)
    try:
        from rus_gym.cli_args import parse_ids

        ids = parse_ids(args.subjects)
        env = gym.make("RusCardiac-v0", subjects=ids, roi=args.roi, obs_mode="features")
    except (ValueError, KeyError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.heart_prior:
        fit = heart_prior_fit(env, ids)
        env.close()
        mm = np.array(fit["offset_m"]) * 1e3
        sd = np.array(fit["sd_m"]) * 1e3
        own, env_prior = fit["residual_mm"], fit["shipped_prior_to_heart_mm"]
        print(f"roi {args.roi}, {len(ids)} subjects: offset (body frame) "
              + ", ".join(f"{m:+.1f} ± {d:.1f}" for m, d in zip(mm, sd, strict=True))
              + f" mm; fitted prior to heart {own['mean']:.1f} mm mean, {own['max']:.1f} max; "
              f"the env's prior to heart {env_prior['mean']:.1f} mm mean, {env_prior['max']:.1f} max")
        if args.out:
            from rus_gym.files import write_atomic

            write_atomic(Path(args.out), json.dumps({"roi": args.roi, **fit}, indent=1).encode())
            print(f"wrote {args.out}")
        return 0
    rows = []
    print(f"{'subject':>8} {'heart in sector':>16} {'visible heart area':>19}  per path")
    for sid in ids:
        r = subject_views(env, sid, args.stride)
        rows.append(r)
        print(f"{sid:>8} {r['share_heart_in_sector']:>16.2f} {r['mean_visible_heart_area']:>19.3f}  "
              + " ".join(f"{x:.2f}" for x in r["share_per_path"]))
    env.close()
    doc = {"roi": args.roi, "stride": args.stride, "rows": rows,
           "min_share": min(r["share_heart_in_sector"] for r in rows),
           "mean_share": float(np.mean([r["share_heart_in_sector"] for r in rows])),
           "mean_visible_heart_area": float(np.mean([r["mean_visible_heart_area"] for r in rows]))}
    print(f"min share {doc['min_share']:.2f}, mean share {doc['mean_share']:.2f}, "
          f"mean visible heart area {doc['mean_visible_heart_area']:.3f}")
    if args.correlation:
        doc["correlation"] = c = quality_correlation(ids)
        print(f"Spearman over {c['frames']} frames ({', '.join(c['policies'])}): image quality vs visible heart "
              f"area {c['spearman_quality_vs_heart_area']:+.2f}; μ0 vs visible heart area "
              f"{c['spearman_mu0_vs_heart_area']:+.2f}")
    if args.out:
        from rus_gym.files import write_atomic

        write_atomic(Path(args.out), json.dumps(doc, indent=1).encode())
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
