"""MORUSS (Grube et al. 2026, 002_0b90136ebd219552.txt) in simulation:
``python -m eval.paper moruss --out DIR [--moruss-quick]``.

Ours comes from ``RusForensic-v0`` (baselines ``moruss`` = base at b*, ``fixed_left``, ``fixed_right``; features
observation, ``env.reset(seed=--moruss-seed + k)``, the baseline's own ``env_kwargs`` through
:func:`policies.baselines.make_baseline_env`) and :func:`rus_gym.pipeline.csa.csa`. Tolerances, stated up front
(``Row.tolerance`` is relative):

* Table 2: the mean ASSD is "about" the paper's, within **50 %** (the suite's default; our subjects are
  parametric bodies, not the paper's 14 CT datasets); the mean ESF holds at **≤ 1.0** (the paper's finding:
  the ROI encloses the target) and beside it "about" the paper's mean within 50 %;
* Table 3: each mean C_i is "about" the paper's within **15 %**, except the contralateral fixed base (paper
  1–11 %, a relative tolerance means nothing there), which holds at **≤ 15 %**; the findings: C_i(b*) **≥ 95 %**
  for every target but the liver, and for the liver **≥ 80 %** (paper 88.12 %);
* Table 4 (the lab phantom ``moruss_body``): ASSD / HD95 / Dice against the consensus "about" the paper's
  within 50 % (world frame and after ICP); the finding "all scans fully covered the target" holds at a
  mean C_i ≥ 95 %.

**Table 2 / Table 3 (IV-A).** Per test subject (``--moruss-subjects``, default the first 3 of the ``test``
split) and target (liver, right/left kidney, right/left femur; Table 3 has no left-femur row in the paper,
ours is reported without a paper value in ``diagnostics``) one episode per base placement. ASSD and ESF are the
last step's ``atlas_assd`` and ``esf`` (the plan's registered atlas against the subject's true structure). C_i
is the paper's Table 3 measure, the **reachable target coverage** ``C_i(b)`` of the simulation analysis: the
share of the subject's true target inside the union of the US windows of its skin (1 cm, the CSA's resolution)
that the arm reaches from the pose the base was sent to (b* from the registered atlas's look-up table, or the
fixed base; :meth:`~rus_gym.envs.forensic.ForensicEnv.reachable_coverage`, the CSA's coverage at one base on the
subject instead of the atlas). The executed scan's coverage — target voxels inside the coupled field of view
along the path, ``final_fov_coverage`` (the env's frames are < 1 mm apart, so this is the interpolated-scan
volume of section IV) — is reported beside it in ``diagnostics[target]["scanned"]``; it is what a single
boustrophedon path over the reachable ROI images, not what the windows could.
The paper ran IV-A without the exploration step (the CT surface as the camera's cloud); ours runs the
exploration (``registration="atlas"``). A subject whose pipeline fails (exploration, registration, planning) is
recorded in ``diagnostics.failed`` with its error and left out of the means — the report does not fail.
Rows are means over the subjects that ran; the sd is in ``diagnostics``.

**Fig. 4.** ``max_θ C_i(x, y, θ)`` of :func:`csa` on the mean atlas (:meth:`CsaResult.floor_map`), one panel
per target, b* marked: ``fig4_floor_map.png``. Its row: the share of floor cells whose C_i reaches γ = 0.95 of
the best (the valid region's size; the paper shows the map, no number, so the row has no paper value and only
documents the map).

**Table 4 (IV-B, lab phantom).** The env scans the phantom (``subjects="moruss_body"``) only for its liver:
``RusForensic-v0``'s targets are the CT organs (liver, kidneys, femurs); the phantom's heart and femoral vein
are not env targets, so their rows say so and carry no value. ``--moruss-repeats`` liver scans (paper: 5), each
from a new random start in the room (the env's reset drives the base from there to b* and lands it with the
platform's ≈ 5 mm localisation error). Each repetition's segmentation: the true liver voxels (2 mm grid) inside
that scan's coupled field of view (the env's ``_filled_fov`` count's voxels; our stand-in for the paper's
manual segmentation of the US volume — a perfect segmenter, so the residual differences are coverage and
positioning only), placed in the world frame the robot *believes* (its goal pose b*, not its true pose — the
paper's world-frame error "captures global positioning error"). Consensus: voxel-wise majority vote
(:func:`~rus_gym.pipeline.forensic_metrics.consensus`); ASSD, HD95, Dice of each against it in the world frame
and after :func:`icp_align`; SNR and CNR of the B-mode frames (:func:`snr`, :func:`cnr`): signal = the pixels
whose voxel is in the liver, background = the other non-zero pixels of the same frames (zero: outside the
sector or uncoupled), pooled per repetition. An episode that ends early (a force abort, ``terminated``) keeps
the coverage it reached; the count of such episodes is in the notes and ``diagnostics``.

``--moruss-quick`` (tests): one subject, the right kidney only (all three placements), the Fig. 4 panel of
that target from a coarser capability map (2²⁰ configurations instead of 2²³: the map is built once per cache,
tests start from an empty one), two phantom repetitions at 50 mm/s. The report (``results.json``,
``results.md``, the PNG) is computed whole, then each file is written atomically.
"""

from __future__ import annotations

import argparse
import io
import time
import warnings
from pathlib import Path
from typing import Any, Final

import numpy as np

from eval.paper._common import Row, scan_speed_option, write_results
from rus_gym.cli_args import parse_ids
from rus_gym.errors import check_choice
from rus_gym.files import write_atomic

__all__ = ["FIG4", "PAPER_TABLE_2", "PAPER_TABLE_3", "PAPER_TABLE_4", "TARGETS", "add_arguments", "run",
           "table_2_rows", "table_3_rows"]

TARGETS: Final = ("liver", "kidney_right", "kidney_left", "femur_right", "femur_left")
PAPER_TABLE_2: Final = {"liver": (19.53, 0.70), "kidney_right": (12.89, 0.58), "kidney_left": (15.17, 0.97),
                        "femur_right": (24.56, 0.75), "femur_left": (24.34, 0.77)}
"""Table 2: target → (mean ASSD mm, mean ESF)."""
PAPER_TABLE_3: Final = {"liver": (80.41, 10.98, 88.12), "kidney_right": (98.14, 1.20, 98.05),
                        "kidney_left": (2.91, 98.76, 99.21), "femur_right": (97.61, 7.29, 98.93)}
"""Table 3: target → mean C_i (%) for fixed-right, fixed-left, b*."""
PAPER_TABLE_4: Final = {
    "liver": {"assd_world": 3.51, "hd95_world": 7.78, "dice_world": 0.75, "assd_icp": 0.96, "hd95_icp": 2.92,
              "dice_icp": 0.93, "snr": 16.34, "cnr": 1.78},
    "heart": {"assd_world": 2.96, "hd95_world": 7.16, "dice_world": 0.60, "assd_icp": 0.77, "hd95_icp": 2.59,
              "dice_icp": 0.90, "snr": 17.42, "cnr": 1.09},
    "leg vein": {"assd_world": 1.55, "hd95_world": 3.68, "dice_world": 0.46, "assd_icp": 0.63, "hd95_icp": 1.68,
                 "dice_icp": 0.76, "snr": 15.08, "cnr": 0.65},
}
"""Table 4: structure → metric (mm, mm, –, mm, mm, –, dB, –)."""
TABLE_4_UNITS: Final = {"assd": "mm", "hd95": "mm", "dice": "", "snr": "dB", "cnr": ""}
CONTRALATERAL: Final = {"liver": "fixed_left", "kidney_right": "fixed_left", "kidney_left": "fixed_right",
                        "femur_right": "fixed_left", "femur_left": "fixed_right"}
PLACEMENTS: Final = {"fixed_right": "moruss_fixed_right", "fixed_left": "moruss_fixed_left", "csa": "moruss"}
POLICY: Final = {"csa": "moruss", "fixed_left": "fixed_left", "fixed_right": "fixed_right"}
FIG4: Final = "fig4_floor_map.png"
QUICK_SPEED: Final = 0.05
QUICK_SAMPLES: Final = 1 << 20
"""Capability-map configurations of Fig. 4 with ``--moruss-quick`` (the default map: 2²³)."""


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("moruss")
    g.add_argument("--moruss-quick", action="store_true",
                   help="reduced run for tests: one subject, the right kidney, two phantom scans (module docstring)")
    g.add_argument("--moruss-subjects", default=None,
                   help="test subjects of Tables 2-3, comma-separated ids (default 1100,1101,1102; quick: 1100)")
    g.add_argument("--moruss-targets", default=None,
                   help=f"targets, comma-separated of {','.join(TARGETS)} (default all; quick: kidney_right)")
    g.add_argument("--moruss-repeats", type=int, default=None, help="phantom liver scans of Table 4 (default 5; "
                                                                    "quick 2)")
    g.add_argument("--moruss-seed", type=int, default=0, help="env.reset seed of the first episode")
    g.add_argument("--moruss-scan-speed", type=float, default=None,
                   help="probe speed, m/s (default the env's 0.025; quick 0.05)")


def _episode(policy: str, subject: Any, target: str, seed: int, speed: float, record: bool = False
             ) -> dict[str, Any]:
    """One episode of ``policy`` on ``target``: the last step's info, the env (closed unless ``record``)."""
    import rus_gym  # noqa: F401
    from policies.baselines import make_baseline, make_baseline_env

    env = make_baseline_env("RusForensic-v0", policy, subjects=subject, targets=(target,), obs_mode="features",
                            scan_speed=speed, record_frames=record)
    try:
        obs, _ = env.reset(seed=seed, options={"target": target})
        reach = float(env.unwrapped.reachable_coverage())  # type: ignore[attr-defined]
        law = make_baseline(policy, env)
        done, steps = False, 0
        info: dict[str, Any] = {}
        while not done:
            action, _ = law.predict(obs)
            obs, _, term, trunc, info = env.step(action)
            steps += 1
            done = term or trunc
    except BaseException:
        env.close()
        raise
    out: dict[str, Any] = {"reachable_coverage": reach, "final_fov_coverage": float(info["final_fov_coverage"]),
                           "final_coverage": float(info["final_coverage"]), "esf": float(info["esf"]),
                           "atlas_assd": float(info["atlas_assd"]),
                           "reachable_path": float(info["reachable_path"]), "steps": steps, "terminated": bool(term)}
    if record:
        out["env"] = env
    else:
        env.close()
    return out


def simulate(subjects: list[int], targets: list[str], seed: int, speed: float) -> tuple[dict[str, Any], dict[int, str]]:
    """Every (subject, target, placement) episode: ``runs[target][placement]`` = list of per-subject results
    and the failed subjects with their errors."""
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {t: {p: [] for p in POLICY} for t in targets}
    failed: dict[int, str] = {}
    k = 0
    for sid in subjects:
        done: dict[str, dict[str, dict[str, Any]]] = {}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for t in targets:
                    done[t] = {}
                    for p, policy in POLICY.items():
                        r = _episode(policy, [sid], t, seed + k, speed)
                        r["subject"] = sid
                        done[t][p] = r
                        k += 1
        except Exception as e:
            failed[sid] = f"{type(e).__name__}: {e}"
            continue
        for t in targets:
            for p in POLICY:
                runs[t][p].append(done[t][p])
    return runs, failed


def _safe(f: Any, *args: Any, scale: float = 1.0) -> float:
    """``scale · f(*args)``, or NaN where the input is degenerate (an empty segmentation, a uniform region)."""
    from rus_gym.errors import DegenerateInputError

    try:
        return scale * float(f(*args))
    except DegenerateInputError:
        return float("nan")


def _mean_sd(values: list[float]) -> tuple[float, float]:
    """Mean and sd of the finite values (NaN, NaN when none is)."""
    a = np.asarray(values, np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def table_2_rows(runs: dict[str, Any]) -> tuple[list[Row], dict[str, Any]]:
    """Table 2: mean ASSD (mm) and ESF of the b* episodes per target."""
    rows, diag = [], {}
    for t, by in runs.items():
        eps = by["csa"]
        assd_m, assd_s = _mean_sd([r["atlas_assd"] * 1e3 for r in eps])
        esf_m, esf_s = _mean_sd([r["esf"] for r in eps])
        p_assd, p_esf = PAPER_TABLE_2[t]
        n = len(eps)
        rows += [
            Row(f"Table 2 {t}: ASSD estimated vs true structure (mean of {n})", assd_m, p_assd, "~", "mm"),
            Row(f"Table 2 {t}: ESF <= 1 (ROI encloses the target; mean of {n})", esf_m, 1.0, "<=", ""),
            Row(f"Table 2 {t}: ESF about the paper's (mean of {n})", esf_m, p_esf, "~", ""),
        ]
        diag[t] = {"assd_mm": [assd_m, assd_s], "esf": [esf_m, esf_s], "esf_max": max((r["esf"] for r in eps),
                                                                                         default=float("nan"))}
    return rows, diag


def table_3_rows(runs: dict[str, Any]) -> tuple[list[Row], dict[str, Any]]:
    """Table 3: mean C_i (%) per placement and target, and the paper's findings. C_i(b) is the paper's
    *reachable* target coverage (its Table 3 caption; :meth:`rus_gym.envs.forensic.ForensicEnv.reachable_coverage`
    at the pose the base was sent to); the executed scan's coverage (``final_fov_coverage``) is in
    ``diagnostics[target]["scanned"]``."""
    rows: list[Row] = []
    diag: dict[str, dict[str, Any]] = {}
    for t, by in runs.items():
        c = {p: _mean_sd([100.0 * r["reachable_coverage"] for r in by[p]]) for p in POLICY}
        diag[t] = {p: list(v) for p, v in c.items()}
        diag[t]["scanned"] = {p: list(_mean_sd([100.0 * r["final_fov_coverage"] for r in by[p]])) for p in POLICY}
        diag[t]["reachable_path"] = {p: _mean_sd([r["reachable_path"] for r in by[p]])[0] for p in POLICY}
        diag[t]["terminated"] = {p: sum(r["terminated"] for r in by[p]) for p in POLICY}
        n = len(by["csa"])
        if t not in PAPER_TABLE_3:
            continue
        paper = dict(zip(("fixed_right", "fixed_left", "csa"), PAPER_TABLE_3[t]))
        contra = CONTRALATERAL[t]
        for p, label in (("fixed_right", "fixed-right"), ("fixed_left", "fixed-left"), ("csa", "b*")):
            if p == contra:
                rows.append(Row(f"Table 3 {t}: C_i({label}), contralateral, <= 15 % (paper {paper[p]:.2f} %; "
                                f"mean of {n})", c[p][0], 15.0, "<=", "%"))
            else:
                rows.append(Row(f"Table 3 {t}: C_i({label}) (mean of {n})", c[p][0], paper[p], "~", "%",
                                tolerance=0.15))
        bound = 80.0 if t == "liver" else 95.0
        rows.append(Row(f"Table 3 {t}: finding C_i(b*) >= {bound:.0f} % (paper {paper['csa']:.2f} %)",
                        c["csa"][0], bound, ">=", "%"))
    return rows, diag


def fig4(targets: list[str], n_samples: int = 1 << 23) -> tuple[bytes, list[Row], dict[str, Any]]:
    """Fig. 4: the CSA floor map ``max_θ C_i`` on the mean atlas per target, as PNG bytes; ``n_samples``: the
    capability map's configurations (:func:`rus_gym.pipeline.csa.capability_map`; its default 2²³)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rus_gym.anatomy.atlas import atlas
    from rus_gym.pipeline.csa import capability_map, csa

    a = atlas()
    cmap = capability_map(n_samples=n_samples)
    fig, axes = plt.subplots(1, len(targets), figsize=(4.2 * len(targets), 4.0), squeeze=False)
    rows, diag = [], {}
    for ax, t in zip(axes[0], targets):
        r = csa(a, t, cmap=cmap)
        m = r.floor_map()
        im = ax.imshow(100 * m.T, origin="lower", cmap="viridis", vmin=0, vmax=100,
                       extent=(r.xs[0], r.xs[-1], r.ys[0], r.ys[-1]), aspect="equal")
        ax.plot(r.b_star[0], r.b_star[1], "r*", ms=12, label="b*")
        ax.set_title(f"{t}: max_θ C_i(b) [%]")
        ax.set_xlabel("x (atlas, m)")
        ax.set_ylabel("y (atlas, m)")
        ax.legend(loc="upper right", fontsize=8)
        fig.colorbar(im, ax=ax, shrink=0.8)
        share = float(np.mean(m >= r.gamma * float(r.coverage.max()))) if r.coverage.max() > 0 else 0.0
        rows.append(Row(f"Fig. 4 {t}: floor cells with max_θ C_i >= {r.gamma:.2f} max (map only; no paper value)",
                        share, None, "~", "fraction"))
        diag[t] = {"max_coverage": float(r.coverage.max()), "b_star": [float(v) for v in r.b_star],
                   "coverage_at_b_star": float(r.coverage[r.b_star_index]), "valid_share": share,
                   "grid_shape": list(r.grid_shape), "seconds": r.seconds}
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue(), rows, diag


def _phantom_repetition(seed: int, speed: float) -> dict[str, Any]:
    """One phantom liver scan: the FOV-imaged liver voxels (body frame 2 mm grid), the believed-vs-true base
    transform, and SNR / CNR of the frames."""
    from rus_gym.pipeline.forensic_metrics import cnr, snr

    r = _episode("moruss", "moruss_body", "liver", seed, speed, record=True)
    env = r.pop("env")
    try:
        e = env.unwrapped
        seg = e._filled_fov & e._grid.target
        true_pose, goal_pose = e.base_pose, e.goal_pose
        frames = e.tracked_frames()
        # signal/background pixels: pixels of each frame whose world point falls in a liver / non-liver voxel
        g = e._grid
        T_body_world = e.task.scene.T_body_world
        img = frames.images.astype(np.float64)
        n, h, w = img.shape
        sx, sy = frames.spacing
        rr, cc = np.mgrid[0:h, 0:w]
        sig, bg = np.zeros(img.shape, bool), np.zeros(img.shape, bool)
        for k in range(n):
            T = T_body_world @ frames.T_ref_image[k]
            p = T[:3, 0] * (cc.ravel() * sx)[:, None] + T[:3, 1] * (rr.ravel() * sy)[:, None] + T[:3, 3]
            idx = np.floor((p - g.origin) / VOXEL_M + 0.5).astype(np.int64)
            ok = np.all((idx >= 0) & (idx < np.array(g.shape)), axis=1)
            inside = np.zeros(p.shape[0], bool)
            inside[ok] = g.target[tuple(idx[ok].T)]
            coupled = img[k].ravel() > 0
            sig[k] = (inside & coupled).reshape(h, w)
            bg[k] = (~inside & coupled).reshape(h, w)
        r["snr"] = _safe(snr, img, sig) if sig.any() else float("nan")
        r["cnr"] = _safe(cnr, img, sig, bg) if sig.any() and bg.any() else float("nan")
        r.update({"seg": seg, "origin": g.origin.copy(), "shape": g.shape, "true_pose": true_pose,
                  "goal_pose": goal_pose, "T_world_body": e.task.scene.T_world_body.copy()})
    finally:
        env.close()
    return r


VOXEL_M: Final = 0.002
"""The env's coverage grid voxel (m), :data:`rus_gym.envs.forensic.VOXEL`."""


def _believed(seg: np.ndarray, origin: np.ndarray, T_world_body: np.ndarray, true_pose: np.ndarray,
              goal_pose: np.ndarray) -> np.ndarray:
    """``seg`` (body frame voxels) as the robot would place it: its points moved by the planar transform taking
    the base's true pose to the pose it believes (its goal), re-voxelised on the same grid."""
    def planar(p: np.ndarray) -> np.ndarray:
        c, s = np.cos(p[2]), np.sin(p[2])
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = p[:2]
        return T

    T_w = planar(goal_pose) @ np.linalg.inv(planar(true_pose))
    T = np.linalg.inv(T_world_body) @ T_w @ T_world_body
    idx = np.argwhere(seg)
    p = origin + idx * VOXEL_M
    q = p @ T[:3, :3].T + T[:3, 3]
    j = np.floor((q - origin) / VOXEL_M + 0.5).astype(np.int64)
    ok = np.all((j >= 0) & (j < np.array(seg.shape)), axis=1)
    out = np.zeros(seg.shape, bool)
    out[tuple(j[ok].T)] = True
    return out


def table_4_rows(repeats: int, seed: int, speed: float) -> tuple[list[Row], dict[str, Any]]:
    """Table 4 on the phantom's liver (module docstring); heart and leg vein: rows without a value."""
    from rus_gym.pipeline.forensic_metrics import assd, consensus, dice, hd95, icp_align

    rows: list[Row] = []
    diag: dict[str, Any] = {}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reps = [_phantom_repetition(seed + 1000 + k, speed) for k in range(repeats)]
    except Exception as e:
        reason = f"{type(e).__name__}: {e}"
        diag["liver_error"] = reason
        for m, v in PAPER_TABLE_4["liver"].items():
            rows.append(Row(f"Table 4 liver: {m} (not run: {reason[:120]})", float("nan"), v, "~",
                            TABLE_4_UNITS[m.split("_")[0]]))
        reps = []
    if reps:
        segs = [_believed(r["seg"], r["origin"], r["T_world_body"], r["true_pose"], r["goal_pose"]) for r in reps]
        ref = consensus(segs)
        vals: dict[str, list[float]] = {k: [] for k in PAPER_TABLE_4["liver"]}
        for s in segs:
            vals["assd_world"].append(_safe(assd, s, ref, VOXEL_M, scale=1e3))
            vals["hd95_world"].append(_safe(hd95, s, ref, VOXEL_M, scale=1e3))
            vals["dice_world"].append(_safe(dice, s, ref))
            a = s if min(int(s.sum()), int(ref.sum())) < 3 else icp_align(s, ref, VOXEL_M)  # ICP needs 3 points
            vals["assd_icp"].append(_safe(assd, a, ref, VOXEL_M, scale=1e3))
            vals["hd95_icp"].append(_safe(hd95, a, ref, VOXEL_M, scale=1e3))
            vals["dice_icp"].append(_safe(dice, a, ref))
        vals["snr"] = [r["snr"] for r in reps]
        vals["cnr"] = [r["cnr"] for r in reps]
        cov = _mean_sd([100 * r["final_fov_coverage"] for r in reps])
        rows.append(Row(f"Table 4 liver: finding 'the scans fully cover the target', mean C_i >= 95 % "
                        f"({repeats} scans)", cov[0], 95.0, ">=", "%"))
        for m, v in PAPER_TABLE_4["liver"].items():
            frame = "world frame" if m.endswith("world") else "after ICP" if m.endswith("icp") else "B-mode"
            rows.append(Row(f"Table 4 liver: {m.split('_')[0].upper()} vs consensus, {frame} (mean of {repeats})"
                            if frame != "B-mode" else f"Table 4 liver: {m.upper()} (mean of {repeats})",
                            _mean_sd(vals[m])[0], v, "~", TABLE_4_UNITS[m.split("_")[0]]))
        diag["liver"] = {m: list(_mean_sd(x)) for m, x in vals.items()}
        diag["liver"]["coverage_pct"] = list(cov)
        diag["liver"]["base_offset_mm"] = [float(np.hypot(*(r["true_pose"][:2] - r["goal_pose"][:2])) * 1e3)
                                           for r in reps]
        diag["liver"]["seg_voxels"] = [int(s.sum()) for s in segs]
        diag["liver"]["terminated"] = [r["terminated"] for r in reps]
    for name in ("heart", "leg vein"):
        for m, v in PAPER_TABLE_4[name].items():
            rows.append(Row(f"Table 4 {name}: {m} (not run: RusForensic-v0 has no {name} target; its targets are "
                            "liver, kidneys, femurs)", float("nan"), v, "~", TABLE_4_UNITS[m.split("_")[0]]))
    return rows, diag


def run(out_dir: str | Path, args: argparse.Namespace) -> Path:
    """Write ``results.json`` / ``results.md`` / ``fig4_floor_map.png`` into ``out_dir``."""
    t0 = time.perf_counter()
    quick = bool(getattr(args, "moruss_quick", False))
    seed = int(getattr(args, "moruss_seed", 0))
    subj_text = getattr(args, "moruss_subjects", None) or ("1100" if quick else "1100,1101,1102")
    subjects = parse_ids(subj_text)
    tgt_text = getattr(args, "moruss_targets", None) or ("kidney_right" if quick else ",".join(TARGETS))
    targets = [t.strip() for t in tgt_text.split(",") if t.strip()]
    for t in targets:
        check_choice("moruss-targets", t, TARGETS)
    if not targets:
        raise ValueError(f"--moruss-targets={tgt_text!r} is empty; allowed: some of {list(TARGETS)}")
    repeats = getattr(args, "moruss_repeats", None)
    repeats = int(repeats) if repeats is not None else (2 if quick else 5)
    if repeats < 2:
        raise ValueError(f"--moruss-repeats={repeats!r}; allowed: an integer >= 2 (a consensus needs repeats)")
    speed = scan_speed_option(args, "moruss-scan-speed", quick, QUICK_SPEED, 0.025)

    runs, failed = simulate(subjects, targets, seed, speed)
    rows2, d2 = table_2_rows(runs)
    rows3, d3 = table_3_rows(runs)
    png, rows_f, d_f = fig4(targets, QUICK_SAMPLES if quick else 1 << 23)
    rows4, d4 = table_4_rows(repeats, seed, speed)
    ran = [s for s in subjects if s not in failed]
    aborted = sum(r["terminated"] for by in runs.values() for eps in by.values() for r in eps)
    n_eps = sum(len(eps) for by in runs.values() for eps in by.values())
    notes = "\n\n".join([
        f"Tables 2-3: RusForensic-v0 on test subjects {ran} (failed: {failed or 'none'}), targets {targets}, "
        f"baselines moruss (b*), fixed_left, fixed_right; atlas registration after the camera's exploration; "
        f"probe speed {speed * 1e3:.0f} mm/s; reset seeds from {seed}. Table 3's C_i = the paper's reachable "
        "coverage C_i(b) on each subject at the pose the base was sent to (the US windows of its skin the arm "
        "reaches; ForensicEnv.reachable_coverage); the executed scans' coverage (final_fov_coverage) is in "
        f"diagnostics.table3.<target>.scanned. Scans ended early by a force abort: {aborted} of {n_eps}.",
        f"Fig. 4: `{FIG4}` (CSA floor map max_θ C_i on the mean atlas, b* marked).",
        f"Table 4: {repeats} liver scans of the phantom `moruss_body` from random room starts; segmentation = "
        "true liver voxels in each scan's field of view, placed by the believed base pose; consensus by majority "
        "vote. Heart and leg vein: not env targets (no value).",
        f"Generated by `python -m eval.paper moruss --out DIR{' --moruss-quick' if quick else ''}`.",
    ])
    setup = {"quick": quick, "subjects": subjects, "targets": targets, "repeats": repeats, "seed": seed,
             "scan_speed": speed, "tolerances": {"table2_assd": 0.5, "table3_coverage": 0.15, "table4": 0.5}}
    per_episode = {t: {p: [{k: v for k, v in r.items()} for r in by[p]] for p in by} for t, by in runs.items()}
    diag = {"table2": d2, "table3": d3, "fig4": d_f, "table4": d4, "failed": {str(k): v for k, v in failed.items()},
            "episodes": per_episode, "wall_time_s": time.perf_counter() - t0}
    out = Path(out_dir)
    path = write_results(out, "moruss", [*rows2, *rows3, *rows_f, *rows4], notes,
                         {"setup": setup, "diagnostics": diag})
    write_atomic(out / FIG4, png)
    return path
