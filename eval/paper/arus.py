"""ARUS (003_5c615332ef8e7054.txt) in simulation: ``python -m eval.paper arus --out DIR [--arus-quick]``.

Every figure below is the paper's; ours comes from ``RusMuscle-v0``, :mod:`rus_gym.pipeline.arus` and the
shipped U-Net of :mod:`rus_gym.segmentation`. Tolerances, stated up front (``Row.tolerance`` is relative):

* absolute figures of the real system (position, force, reconstruction, time) are "about" the paper's: within
  **50 %** (``~``, the suite's default), except the mean force, within **20 %** (the law holds f_dz = 3 N);
* Dice and IoU: within **15 %** of the paper's (``~``);
* findings (Table I's "VS does not improve accuracy but costs time", the hand-eye check) are bounds named in
  the row's metric, with the paper's own figure beside the bound in the text (the paper gives no threshold).

**Table I (III-A 1.5, simple phantom): the four visual-servoing configurations.** One episode each of the
baselines ``hybrid_pi``, ``hybrid_pi_local_vs``, ``hybrid_pi_global_vs``, ``hybrid_pi_both`` on
``arus_simple`` (features observation, ``env.reset(seed=--arus-seed)``, the baseline's own ``env_kwargs``
through :func:`policies.baselines.make_baseline_env`): position RMSE, force mean / RMSE / sd, reconstruction
RMSE and execution time from the last step's ``final_*`` metrics. The paper prints Table I only in prose: the
position RMSE (3.35, 3.10, 3.28, 3.25 mm), reconstruction RMSE (1.22, 1.20, 1.20, 1.21 mm) and time (295, 394,
425, 549 s) per configuration, and for the force only ranges over the four (mean 2.543–2.654 N, RMSE
0.7183–0.7264 N, sd 0.7121–0.7174 N): our rows use the range's midpoint. Findings: the best VS configuration's
reconstruction-RMSE gain over none, relative to none's (paper 0.02 of 1.22 mm, 1.6 %), holds at ≤ 5 % (relative:
the phantoms' RMSEs differ by an order of magnitude); the shortest VS run's time over the no-VS run's (paper
394 / 295 = 1.34) holds at ≥ 1.05 (a visual servo that re-scans anything costs time).
The episodes' segmentation (``--arus-segmentation``): ``auto`` (the default) runs the env with the shipped
U-Net where the phantom has weights — the paper's pipeline segments every frame with its U-Net and the servos
judge those segmentations — and with the env's label-noise model otherwise; the label-noise frames are so
consistent from one to the next (one-pixel erosion or dilation, the force in [1, 5] N throughout) that neither
servo finds anything to re-scan, so the time finding cannot hold with them. The rows name the segmentation used.
When the simple phantom runs without a U-Net and the realistic one with it, the full run adds Table I's two
findings on ``arus_realistic`` (the four configurations there; a supplement, the paper ran Table I on the
simple phantom only).

**Simple-phantom figures (III-A 1.1, 1.4, 2.1; Fig. 11–13)** from the ``hybrid_pi`` episode: reconstruction
RMSE / mean / sd (1.22 / 0.94 / 0.77 mm), position tracking RMSE (5.67 mm), force RMSE / mean / sd / MRE
(0.2485 N / 2.9582 N / 0.2450 N / 0.0894, the text of 2.1; the Fig. 12 caption prints 0.3561 / 3.0120 / 0.3559,
kept in ``setup``). The Fig. 12 heat map of that episode is ``fig12_force_heat_map.png`` beside
``results.json``. **Realistic phantom (III-B)** (not with ``--arus-quick``): the same from one ``hybrid_pi``
episode on ``arus_realistic`` (3.71 / 2.57 / 2.68 mm, 6.20 mm, 0.5611 / 3.1101 / 0.5502 N).

**Segmentation (III-A 1.3, Tables II–III).** Dice and IoU per class of the shipped fast U-Net
(:func:`rus_gym.segmentation.load_segmenter`, or ``--arus-weights TASK=FILE``) on the test split of its task
(:func:`rus_gym.segmentation.load_dataset`, ``--arus-seg-sources`` × ``--arus-seg-frames``), pooled over the
frames (:func:`rus_gym.segmentation.train.evaluate_frames`): ``arus_simple`` for III-A (overall 0.85 / 0.84),
``arus_realistic`` for Table II (five classes), ``forearm`` (virtual subjects) for Table III (in vivo: bones, three
muscle layers — our four extensors' mean is compared with the layers' mean). A task without weights gets its
rows with no value and the reason in the metric — the report does not fail. Per class IoU ≤ Dice by definition;
the paper's IoU above its Dice fits an IoU averaged with the background class, so the overall IoU is also given
as ``mean_iou_with_background`` (:mod:`rus_gym.segmentation.metrics`).

**Calibration (II-B, II-C, III-A 1.2).** Hand-eye: ``--arus-handeye-views`` simulated chessboard views
(:func:`rus_gym.pipeline.arus.simulate_handeye_views`: corner noise ``--arus-pixel-noise`` px, robot pose noise
0.1 mm and 0.01° — the Franka's repeatability), every OpenCV method (:func:`compare_hand_eye_methods`). The
paper validated ``EE T_C`` by eye (the robot moved to a marker the camera saw); ours: the error of a marker
0.4 m in front of the camera mapped through the estimate instead of the truth, ≤ 2 mm (what such a visual check
resolves; our reading). US calibration: ``--arus-sphere-frames`` sphere-phantom frames
(:func:`simulate_sphere_frames`), RANSAC centres (:func:`sphere_centres`), Eq. 2 (:func:`calibrate_us`), the
residual RMSE and sd as the paper reports them (2.75 mm, sd 1.04 mm) at two stated noise levels: the
simulator's default (image plane 0.3 mm sd from the sphere centre, exact robot poses — ours at most the paper's)
and our reading of the paper's conditions (plane 2 mm sd from the centre: a sweep of hundreds of frames over the
sphere; flange positions 1 mm sd: the arm's absolute accuracy, not calibrated in the paper — about the paper's).

``--arus-quick`` (tests): probe speed 20 mm/s instead of 5 mm/s, label-noise segmentation, 1 × 4
segmentation frames per task, 16 sphere frames, 12 board views, no realistic-phantom episode. The report
(``results.json``, ``results.md``, the PNG) is computed whole, then each file is written atomically.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path
from typing import Any, Final

import numpy as np

from eval.paper._common import Row, scan_speed_option, write_results
from rus_gym.errors import check_choice
from rus_gym.files import write_atomic

__all__ = [
    "CONFIGS",
    "HEAT_MAP",
    "MARKER_DISTANCE",
    "PAPER_REALISTIC",
    "PAPER_SEGMENTATION",
    "PAPER_SIMPLE",
    "PAPER_TABLE_I",
    "PAPER_US_CALIBRATION",
    "SEGMENTATION_CHOICES",
    "US_NOISE_LEVELS",
    "add_arguments",
    "episode_segmentation",
    "handeye_rows",
    "marker_error_mm",
    "run",
    "segmentation_rows",
    "table_i_rows",
    "us_calibration_rows",
]

CONFIGS: Final = {"none": "hybrid_pi", "local": "hybrid_pi_local_vs", "global": "hybrid_pi_global_vs",
                  "both": "hybrid_pi_both"}
"""Table I's configuration → the RusMuscle-v0 baseline running it."""
PAPER_TABLE_I: Final = {
    "none": {"position_rmse": 3.35, "reconstruction_rmse": 1.22, "execution_time": 295.0},
    "local": {"position_rmse": 3.10, "reconstruction_rmse": 1.20, "execution_time": 394.0},
    "global": {"position_rmse": 3.28, "reconstruction_rmse": 1.20, "execution_time": 425.0},
    "both": {"position_rmse": 3.25, "reconstruction_rmse": 1.21, "execution_time": 549.0},
}
"""III-A 1.5 (Table I): mm, mm, s per configuration."""
PAPER_TABLE_I_FORCE: Final = {"mean": (2.543, 2.654), "rmse": (0.7183, 0.7264), "sd": (0.7121, 0.7174)}
"""III-A 1.5: the force figures' ranges over the four configurations (N)."""
PAPER_SIMPLE: Final = {"reconstruction_rmse": 1.22, "reconstruction_mean": 0.94, "reconstruction_sd": 0.77,
                       "position_rmse": 5.67, "force_rmse": 0.2485, "force_mean": 2.9582, "force_sd": 0.2450,
                       "force_mre": 0.0894}
"""III-A 1.1 (Fig. 13), 1.4 (Fig. 11), 2.1 (text; mm and N)."""
PAPER_FIG12_CAPTION: Final = {"force_rmse": 0.3561, "force_mean": 3.0120, "force_sd": 0.3559, "force_mre": 0.0894}
PAPER_REALISTIC: Final = {"reconstruction_rmse": 3.71, "reconstruction_mean": 2.57, "reconstruction_sd": 2.68,
                          "position_rmse": 6.20, "force_rmse": 0.5611, "force_mean": 3.1101, "force_sd": 0.5502}
"""III-B 1.1 (Fig. 14), 1.4 (Fig. 15), 2.1 (Fig. 16)."""
PAPER_SEGMENTATION: Final[dict[str, dict[str, tuple[float, float]]]] = {
    "arus_simple": {"overall": (0.85, 0.84)},
    "arus_realistic": {
        "bone": (0.71, 0.84), "extensor_carpi_ulnaris": (0.92, 0.96), "extensor_digiti_minimi": (0.89, 0.95),
        "extensor_digitorum": (0.84, 0.92), "extensor_carpi_radialis_brevis": (0.88, 0.93), "overall": (0.85, 0.92),
    },
    "forearm": {"bone": (0.79, 0.82), "muscle": ((0.71 + 0.83 + 0.86) / 3, (0.88 + 0.89 + 0.90) / 3),
                "overall": (0.80, 0.87)},
}
"""Task → class → the paper's (Dice, IoU): III-A 1.3, Table II, Table III ("muscle": the mean of its three
layers)."""
SEG_SOURCES: Final = {"arus_simple": "III-A 1.3 (simple phantom)", "arus_realistic": "Table II (realistic phantom)",
                      "forearm": "Table III (in vivo; virtual subjects' forearm)"}
PAPER_US_CALIBRATION: Final = (2.75, 1.04)
"""III-A 1.2: residual RMSE and sd of the sphere positions (mm)."""
US_NOISE_LEVELS: Final = {"default": (0.3, 0.0), "paper-like": (2.0, 1.0)}
"""Name → (image-plane-to-sphere-centre sd, flange position sd), mm (module docstring)."""
MARKER_DISTANCE: Final = 0.4
"""m in front of the camera: the marker of the hand-eye check."""
MARKER_BOUND_MM: Final = 2.0
ROBOT_NOISE: Final = (0.1, 0.01)
"""Hand-eye views: flange pose noise (mm, deg), 1σ per axis."""
SEGMENTATION_CHOICES: Final = ("auto", "unet", "label_noise")
"""``--arus-segmentation``: the episodes' segmentation (:func:`episode_segmentation`)."""
HEAT_MAP: Final = "fig12_force_heat_map.png"
QUICK_SPEED: Final = 0.02
TOL_ABS, TOL_FORCE_MEAN, TOL_SEG = 0.5, 0.2, 0.15


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("arus")
    g.add_argument("--arus-quick", action="store_true",
                   help="small and fast (tests): 20 mm/s probe, 1x4 segmentation frames, 16 sphere frames, 12 views, "
                        "no realistic-phantom episode")
    g.add_argument("--arus-seed", type=int, default=0, help="env.reset seed of every episode and the simulations' seed")
    g.add_argument("--arus-scan-speed", type=float, default=None, help="probe speed of the episodes (m/s; 0.005)")
    g.add_argument("--arus-seg-sources", type=int, default=None,
                   help="test sources per segmentation task (subjects or speckle seeds; default 16)")
    g.add_argument("--arus-seg-frames", type=int, default=None, help="frames per source (default 16)")
    g.add_argument("--arus-weights", action="append", default=[], metavar="TASK=FILE",
                   help="weights file of a segmentation task instead of the shipped one (repeatable)")
    g.add_argument("--arus-sphere-frames", type=int, default=None, help="sphere-phantom frames (default 60)")
    g.add_argument("--arus-handeye-views", type=int, default=None, help="chessboard views (default 20)")
    g.add_argument("--arus-pixel-noise", type=float, default=0.2, help="chessboard corner noise (px)")
    g.add_argument("--arus-segmentation", default=None,
                   help="the episodes' segmentation: auto (the shipped U-Net where the phantom has weights, else the "
                        "label-noise model; the default), unet or label_noise (the default with --arus-quick)")


# ------------------------------------------------------------------------------------------------------
# episodes
# ------------------------------------------------------------------------------------------------------


def _episode(baseline: str, subjects: str, seed: int, speed: float, heat_map: bool = False,
             segmentation: str = "label_noise") -> dict[str, Any]:
    """One episode of ``baseline`` on ``subjects`` with the env's ``segmentation``: its ``final_*`` metrics (m, N,
    s), steps, wall time and, with ``heat_map``, the Fig. 12 PNG's bytes."""
    import rus_gym  # noqa: F401
    from policies.baselines import make_baseline, make_baseline_env

    t0 = time.perf_counter()
    env = make_baseline_env("RusMuscle-v0", baseline, subjects=subjects, obs_mode="features", scan_speed=speed,
                            segmentation=segmentation)
    try:
        obs, _ = env.reset(seed=seed)
        law = make_baseline(baseline, env)
        done, steps, term = False, 0, False
        info: dict[str, Any] = {}
        while not done:
            action, _ = law.predict(obs)
            obs, _, term, trunc, info = env.step(action)
            steps += 1
            done = bool(term or trunc)
        png = None
        if heat_map:
            with tempfile.TemporaryDirectory() as d:
                png = env.unwrapped.save_force_heat_map(Path(d) / HEAT_MAP).read_bytes()  # type: ignore[attr-defined]
    finally:
        env.close()
    final = {k: float(v) for k, v in info.items() if k.startswith("final_")}
    return {"final": final, "steps": steps, "terminated": bool(term), "wall_s": time.perf_counter() - t0,
            "heat_map": png}


def _mm(v: float) -> float:
    return v * 1e3


def table_i_rows(runs: dict[str, dict[str, Any]], segmentation: str = "label_noise",
                 phantom: str = "arus_simple") -> list[Row]:
    """Table I: per configuration (keys of :data:`CONFIGS`) ours beside the paper's, then the two findings;
    ``segmentation``: the env's, named in the rows. On another ``phantom`` than the paper's simple one (a
    supplement), only the findings."""
    rows: list[Row] = []
    simple = phantom == "arus_simple"
    for cfg, run in runs.items() if simple else ():
        f, p = run["final"], PAPER_TABLE_I[cfg]
        lab = f"Table I, {cfg} VS ({CONFIGS[cfg]}, {segmentation} segmentation)"
        rows += [
            Row(f"{lab}: position RMSE", _mm(f["final_position_rmse"]), p["position_rmse"], "~", "mm", TOL_ABS),
            Row(f"{lab}: force mean (paper range {PAPER_TABLE_I_FORCE['mean'][0]}-{PAPER_TABLE_I_FORCE['mean'][1]}"
                " N, midpoint)", f["final_force_mean"], float(np.mean(PAPER_TABLE_I_FORCE["mean"])), "~", "N",
                TOL_FORCE_MEAN),
            Row(f"{lab}: force RMSE (paper range {PAPER_TABLE_I_FORCE['rmse'][0]}-{PAPER_TABLE_I_FORCE['rmse'][1]}"
                " N, midpoint)", f["final_force_rmse"], float(np.mean(PAPER_TABLE_I_FORCE["rmse"])), "~", "N",
                TOL_ABS),
            Row(f"{lab}: force sd (paper range {PAPER_TABLE_I_FORCE['sd'][0]}-{PAPER_TABLE_I_FORCE['sd'][1]} N, "
                "midpoint)", f["final_force_sd"], float(np.mean(PAPER_TABLE_I_FORCE["sd"])), "~", "N", TOL_ABS),
            Row(f"{lab}: reconstruction RMSE", _mm(f["final_reconstruction_rmse"]), p["reconstruction_rmse"], "~",
                "mm", TOL_ABS),
            Row(f"{lab}: execution time", f["final_execution_time"], p["execution_time"], "~", "s", TOL_ABS),
        ]
    if "none" in runs and any(c in runs for c in ("local", "global", "both")):
        base = runs["none"]["final"]
        vs = [runs[c]["final"] for c in ("local", "global", "both") if c in runs]
        gain = 100.0 * (1.0 - min(v["final_reconstruction_rmse"] for v in vs) / base["final_reconstruction_rmse"])
        ratio = min(v["final_execution_time"] for v in vs) / base["final_execution_time"]
        lab = f"Table I finding ({segmentation} segmentation" + ("" if simple else f"; supplement on {phantom}") + ")"
        rows += [
            Row(f"{lab}, VS does not improve accuracy: reconstruction RMSE gain of the best VS configuration over "
                "none, % of none's (paper 0.02 mm of 1.22 mm = 1.6 %; holds at <= 5 %)", gain, 5.0, "<=", "%"),
            Row(f"{lab}, VS costs time: shortest VS execution time / none's (paper 394/295 = 1.34; holds "
                "at >= 1.05)", ratio, 1.05, ">=", ""),
        ]
    return rows


def phantom_rows(final: dict[str, float], paper: dict[str, float], label: str) -> list[Row]:
    """Reconstruction, tracking and force figures of one ``hybrid_pi`` episode beside ``paper``'s."""
    rows = [
        Row(f"{label}: reconstruction RMSE", _mm(final["final_reconstruction_rmse"]), paper["reconstruction_rmse"],
            "~", "mm", TOL_ABS),
        Row(f"{label}: reconstruction mean error", _mm(final["final_reconstruction_mean"]),
            paper["reconstruction_mean"], "~", "mm", TOL_ABS),
        Row(f"{label}: reconstruction error sd", _mm(final["final_reconstruction_sd"]), paper["reconstruction_sd"],
            "~", "mm", TOL_ABS),
        Row(f"{label}: position tracking RMSE", _mm(final["final_position_rmse"]), paper["position_rmse"], "~", "mm",
            TOL_ABS),
        Row(f"{label}: force RMSE", final["final_force_rmse"], paper["force_rmse"], "~", "N", TOL_ABS),
        Row(f"{label}: force mean", final["final_force_mean"], paper["force_mean"], "~", "N", TOL_FORCE_MEAN),
        Row(f"{label}: force sd", final["final_force_sd"], paper["force_sd"], "~", "N", TOL_ABS),
    ]
    if "force_mre" in paper:
        rows.append(Row(f"{label}: force MRE", final["final_force_mre"], paper["force_mre"], "~", "", TOL_ABS))
    return rows


# ------------------------------------------------------------------------------------------------------
# segmentation
# ------------------------------------------------------------------------------------------------------


def _weights_arg(specs: list[str]) -> dict[str, str]:
    from rus_gym.segmentation import SEGMENTATION_TASKS

    out = {}
    for s in specs:
        task, sep, path = s.partition("=")
        if not sep or not path:
            raise ValueError(f"--arus-weights={s!r}; allowed: TASK=FILE with TASK one of {sorted(SEGMENTATION_TASKS)}")
        out[check_choice("arus-weights task", task, SEGMENTATION_TASKS)] = path
    return out


def segmentation_rows(task: str, n_sources: int, per_source: int, seed: int = 0,
                      weights: str | None = None) -> tuple[list[Row], dict[str, Any]]:
    """Dice and IoU of ``task``'s U-Net on its test split beside the paper's (:data:`PAPER_SEGMENTATION`); without
    weights, the rows carry no value and say why."""
    import torch

    from rus_gym.segmentation import load_dataset, load_segmenter
    from rus_gym.segmentation.train import evaluate_frames

    paper = PAPER_SEGMENTATION[task]
    src = SEG_SOURCES[task]
    try:
        seg = load_segmenter(task, "fast", weights)
    except FileNotFoundError as e:
        why = f"no weights for task {task!r}" + (f" ({weights})" if weights else " shipped")
        rows = [Row(f"{src}: {name} {m} - not measured: {why}", float("nan"), p[k], "~", "", TOL_SEG)
                for name, p in paper.items() for k, m in enumerate(("Dice", "IoU"))]
        return rows, {"task": task, "weights": None, "error": str(e)}
    frames = load_dataset(task, "test", n_sources, per_source, seed=seed)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rep = evaluate_frames(seg, frames)
    finally:
        torch.set_num_threads(n)
    cls = rep["classes"]

    def val(v: float | None) -> float:
        return float("nan") if v is None else float(v)

    muscles = [c for c in cls if c not in ("background", "bone")]
    rows = []
    for name, (pd, pi) in paper.items():
        if name == "overall":
            d, i = val(rep["overall"]["dice"]), val(rep["overall"]["iou"])
        elif name == "muscle":
            d = float(np.nanmean([val(cls[c]["dice"]) for c in muscles]))
            i = float(np.nanmean([val(cls[c]["iou"]) for c in muscles]))
        else:
            d, i = val(cls[name]["dice"]), val(cls[name]["iou"])
        what = f"{name} (mean of our {len(muscles)} extensors; paper: of 3 layers)" if name == "muscle" else name
        rows += [Row(f"{src}: {what} Dice", d, pd, "~", "", TOL_SEG),
                 Row(f"{src}: {what} IoU", i, pi, "~", "", TOL_SEG)]
    rows.append(Row(f"{src}: overall IoU as mean IoU with the background class", val(rep["mean_iou_with_background"]),
                    paper["overall"][1], "~", "", TOL_SEG))
    rep.update(task=task, weights=str(weights or "shipped"), variant=seg.variant, n_sources=n_sources,
               per_source=per_source)
    return rows, rep


# ------------------------------------------------------------------------------------------------------
# calibration
# ------------------------------------------------------------------------------------------------------


def marker_error_mm(T_est: np.ndarray, T_true: np.ndarray, distance: float = MARKER_DISTANCE) -> float:
    """Distance (mm) between a marker ``distance`` m along the camera's optical axis mapped into the flange frame
    by ``T_est`` and by ``T_true`` (both ``EE T_C``)."""
    p = np.array([0.0, 0.0, float(distance), 1.0])
    return float(np.linalg.norm((np.asarray(T_est) @ p - np.asarray(T_true) @ p)[:3]) * 1e3)


def handeye_rows(n_views: int, pixel_noise: float, seed: int = 0) -> tuple[list[Row], dict[str, Any]]:
    """Per OpenCV method the marker error of its ``EE T_C`` (II-B; module docstring)."""
    from rus_gym.pipeline.arus import compare_hand_eye_methods, simulate_handeye_views

    v = simulate_handeye_views(n_views, pixel_noise=pixel_noise, robot_noise_mm=ROBOT_NOISE[0],
                               robot_noise_deg=ROBOT_NOISE[1], seed=seed)
    comp = compare_hand_eye_methods(v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam,
                                    v.T_flange_camera)
    rows = []
    for c in comp:
        err = marker_error_mm(c.T_flange_camera, v.T_flange_camera)
        note = "" if math.isfinite(err) else " - the method found no solution"
        rows.append(Row(f"hand-eye ({c.method}): marker error at {MARKER_DISTANCE:g} m, {n_views} views, "
                        f"{pixel_noise:g} px (paper: checked by eye; holds at <= {MARKER_BOUND_MM:g} mm){note}",
                        err, MARKER_BOUND_MM, "<=", "mm"))
    diag = {"views": n_views, "pixel_noise_px": pixel_noise, "robot_noise_mm_deg": list(ROBOT_NOISE),
            "reprojection_rms_px": v.reprojection_px,
            "methods": [{k: (float(x) if isinstance(x, float) and math.isfinite(x) else x if not isinstance(x, float)
                             else None) for k, x in c.row().items()} for c in comp]}
    return rows, diag


def us_calibration_rows(n_frames: int, seed: int = 0) -> tuple[list[Row], dict[str, Any]]:
    """Sphere-phantom US calibration (Eq. 2) at the :data:`US_NOISE_LEVELS`: residual RMSE and sd."""
    from rus_gym.pipeline.arus import calibrate_us, rotation_error_deg, simulate_sphere_frames, sphere_centres

    rows, diag = [], {}
    for name, (elev_mm, robot_mm) in US_NOISE_LEVELS.items():
        sf = simulate_sphere_frames(n_frames, seed=seed, elevation_sd=elev_mm * 1e-3, robot_noise_mm=robot_mm)
        centres, _ = sphere_centres(sf.frames)
        cal = calibrate_us(sf.T_base_flange, centres, sf.pixel_mm)
        rel = "<=" if name == "default" else "~"
        lab = (f"US calibration, {name} noise (plane {elev_mm:g} mm sd from the sphere centre, flange "
               f"{robot_mm:g} mm sd; {cal.n_frames}/{n_frames} frames)")
        rows += [Row(f"{lab}: residual RMSE", cal.rmse_mm, PAPER_US_CALIBRATION[0], rel, "mm", TOL_ABS),
                 Row(f"{lab}: residual sd", cal.sd_mm, PAPER_US_CALIBRATION[1], rel, "mm", TOL_ABS)]
        X = sf.T_flange_image
        diag[name] = {"elevation_sd_mm": elev_mm, "robot_noise_mm": robot_mm, "n_frames": n_frames,
                      "n_detected": cal.n_frames, "rmse_mm": cal.rmse_mm, "sd_mm": cal.sd_mm,
                      "rotation_error_deg": rotation_error_deg(cal.T_ee_image[:3, :3], X[:3, :3]),
                      "translation_error_mm": float(np.linalg.norm(cal.T_ee_image[:3, 3] - X[:3, 3]) * 1e3),
                      "sphere_error_mm": float(np.linalg.norm(cal.sphere_position - sf.sphere_position) * 1e3)}
    return rows, diag


# ------------------------------------------------------------------------------------------------------


def episode_segmentation(choice: str, phantom: str) -> str:
    """The env's ``segmentation`` for ``phantom`` (``"arus_simple"`` or ``"arus_realistic"``, also its segmentation
    task's name) under ``choice``: ``"auto"`` is ``"unet"`` when the task's fast weights are shipped, else
    ``"label_noise"``; ``"unet"`` without shipped weights raises :class:`FileNotFoundError` naming them."""
    from rus_gym.segmentation.segmenter import shipped_weights

    check_choice("arus-segmentation", choice, SEGMENTATION_CHOICES)
    have = shipped_weights(phantom, "fast").is_file()
    if choice == "unet" and not have:
        raise FileNotFoundError(f"--arus-segmentation=unet: no shipped fast weights for {phantom!r} "
                                f"({shipped_weights(phantom, 'fast')}); allowed: auto or label_noise")
    return "unet" if choice == "unet" or (choice == "auto" and have) else "label_noise"


def _positive_int(name: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"{name}={v!r}; allowed: an integer >= 1")
    return v


def run(out_dir: str | Path, args: argparse.Namespace) -> Path:
    """Write ``results.json``, ``results.md`` and the Fig. 12 heat map into ``out_dir``."""
    t0 = time.perf_counter()
    quick = bool(getattr(args, "arus_quick", False))
    seed = int(getattr(args, "arus_seed", 0))
    speed = scan_speed_option(args, "arus-scan-speed", quick, QUICK_SPEED, 0.005)

    def opt(name: str, quick_v: int, full_v: int) -> int:
        v = getattr(args, name, None)
        return _positive_int(f"--{name.replace('_', '-')}", quick_v if v is None and quick else full_v if v is None
                             else v)

    n_src, n_per = opt("arus_seg_sources", 1, 16), opt("arus_seg_frames", 4, 16)
    n_sphere, n_views = opt("arus_sphere_frames", 16, 60), opt("arus_handeye_views", 12, 20)
    pixel_noise = float(getattr(args, "arus_pixel_noise", 0.2))
    if not (math.isfinite(pixel_noise) and pixel_noise >= 0):
        raise ValueError(f"--arus-pixel-noise={pixel_noise!r}; allowed: a noise >= 0 px")
    weights = _weights_arg(list(getattr(args, "arus_weights", []) or []))
    seg_choice = getattr(args, "arus_segmentation", None) or ("label_noise" if quick else "auto")
    seg = {ph: episode_segmentation(seg_choice, ph) for ph in ("arus_simple", "arus_realistic")}

    runs = {cfg: _episode(b, "arus_simple", seed, speed, cfg == "none", seg["arus_simple"])
            for cfg, b in CONFIGS.items()}
    rows = table_i_rows(runs, seg["arus_simple"])
    rows += phantom_rows(runs["none"]["final"], PAPER_SIMPLE,
                         f"simple phantom (III-A, hybrid_pi, {seg['arus_simple']} segmentation)")
    diag: dict[str, Any] = {"table_i": {c: {k: v for k, v in r.items() if k != "heat_map"} for c, r in runs.items()}}
    if not quick:
        # the supplement: Table I's findings on the realistic phantom when its U-Net is in the episodes (its
        # hybrid_pi episode gives III-B's figures too)
        sup = seg["arus_realistic"] == "unet" and seg["arus_simple"] != "unet"
        real = {cfg: _episode(b, "arus_realistic", seed, speed, segmentation=seg["arus_realistic"])
                for cfg, b in (CONFIGS.items() if sup else [("none", "hybrid_pi")])}
        if sup:
            rows += table_i_rows(real, seg["arus_realistic"], "arus_realistic")
            diag["table_i_realistic"] = {c: {k: v for k, v in r.items() if k != "heat_map"} for c, r in real.items()}
        rows += phantom_rows(real["none"]["final"], PAPER_REALISTIC,
                             f"realistic phantom (III-B, hybrid_pi, {seg['arus_realistic']} segmentation)")
        diag["realistic"] = {k: v for k, v in real["none"].items() if k != "heat_map"}
    diag["segmentation"] = {}
    for task in PAPER_SEGMENTATION:
        r, d = segmentation_rows(task, n_src, n_per, seed, weights.get(task))
        rows += r
        diag["segmentation"][task] = d
    r, diag["handeye"] = handeye_rows(n_views, pixel_noise, seed)
    rows += r
    r, diag["us_calibration"] = us_calibration_rows(n_sphere, seed)
    rows += r
    diag["wall_time_s"] = time.perf_counter() - t0
    png = runs["none"]["heat_map"]
    setup = {"quick": quick, "seed": seed, "scan_speed": speed, "segmentation_choice": seg_choice,
             "episode_segmentation": seg, "seg_sources": n_src, "seg_frames": n_per,
             "sphere_frames": n_sphere, "handeye_views": n_views, "pixel_noise_px": pixel_noise,
             "robot_noise_mm_deg": list(ROBOT_NOISE), "us_noise_levels_mm": {k: list(v) for k, v in
                                                                              US_NOISE_LEVELS.items()},
             "weights": weights, "heat_map": HEAT_MAP, "fig12_caption": PAPER_FIG12_CAPTION,
             "tolerances": {"absolute": TOL_ABS, "force_mean": TOL_FORCE_MEAN, "segmentation": TOL_SEG}}
    notes = "\n\n".join([
        f"RusMuscle-v0 on the simple phantom `arus_simple`, one episode per Table I configuration (reset seed {seed}, "
        f"probe speed {speed * 1e3:g} mm/s, the env's `{seg['arus_simple']}` segmentation)"
        f"{'; quick run' if quick else ''}. Fig. 12 heat map of the `hybrid_pi` episode: `{HEAT_MAP}`.",
        "Tolerances: `~` rows within 50 % of the paper (mean force 20 %, Dice/IoU 15 %); finding rows carry their "
        "bound in the paper column and the paper's own figure in the metric.",
        f"Segmentation: the fast U-Net on {n_src} x {n_per} test frames per task; rows without a value name the "
        "missing weights. Hand-eye: simulated chessboard views, every OpenCV method. US calibration: simulated "
        "sphere-phantom frames at the two noise levels named in the rows.",
        "Generated by `python -m eval.paper arus --out DIR`.",
    ])
    out = Path(out_dir)
    write_atomic(out / HEAT_MAP, png)
    return write_results(out, "arus", rows, notes, {"setup": setup, "diagnostics": diag})
