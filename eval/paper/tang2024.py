"""Tang et al. 2024 (000_53a12383734bd41e.txt), section 3.1–3.2, reproduced on a virtual subject.

**Camera adjustment (3.1, Fig. 10).** The subject (:func:`rus_gym.anatomy.subject.make_subject`, a test
id) lies in the MuJoCo scene of :func:`rus_gym.world.build_scene`; an eye-in-hand RGB-D camera
(:class:`rus_gym.world.camera.RGBDCamera`, ray cast with its depth-noise model) starts from ``trials``
random poses 0.6–0.85 m above the torso (±8 cm, looking at a point within ±3 cm of the torso centre, yawed
±30°). At each pose the keypoint detector model (:class:`rus_gym.world.keypoints.KeypointDetector`) finds
the shoulders and hips in the image, they are lifted to 3D with the depth image
(:func:`rus_gym.pipeline.deproject_keypoints`), and :func:`rus_gym.pipeline.adjust_camera` moves the camera
(threshold 10 mm, at most 5 iterations, distance 670 mm — the paper's settings). The robot is taken to
reach the commanded camera pose exactly (the paper's figures are about the method, not the arm) and is
parked out of the camera's view. Reported:
the maximum Euclidean deviation of each final keypoint from its mean over the trials (paper 2.36, 2.91,
1.60, 2.19 mm) and the standard deviation of the final camera pose (paper ±1.13, ±1.12, ±0.72 mm and
±0.38°, ±0.41°, ±0.84°; the paper's text names "rx and ry" but lists three angles, read as rx, ry, rz).

The adjustment loop captures at half the preset's resolution (the detector's pixel noise scaled with it, so
the angular noise is the same) to keep 20 × ~4 ray casts affordable; the path-fitting captures are full size.

**Path fitting (3.2, Fig. 11–12).** From the first trial's adjusted pose and two poses 12 cm to either side
(looking at the same centre), three full-resolution clouds go through :func:`rus_gym.pipeline.plan_cardiac`
with θ = 0 and 8 paths of 0.8 mm slices; per slice the MSE, RMSE and maximum distance of the slice points
to their nearest curve points (paper: MSE ≤ 0.28, RMSE ≤ 0.46, MA ≤ 1.19 mm; we report the MSE in mm², the
paper writes mm).

**ISC enabled versus disabled (3.3, Fig. 13).** ``RusCardiac-v0`` (``obs_mode="features"``, all eight planned
paths of the subject in boustrophedon order, one episode to truncation) is scanned twice from the same
``env.reset(seed=isc_seed)``: with the paper's system (:func:`policies.baselines.make_baseline`
``"isc_admittance"``: admittance force control and image steering control) and with the ISC mode disabled
(``"admittance"``: force control kept, steering off). Per step the env's ``info`` gives the desired steering
angle Φ of Eq. 15 computed on the current frame (with the env's gain K = 0.5; the dead band and the μ0 gate
as the env applies them), the mean grey value μ0 of Ω (Eq. 14) and the path progress. The scan speed is
the same in both modes, so step k of both runs is the same planned path point; the runs are compared on
their common steps. Reported, with minus without: the mean μ0 (paper: higher with ISC), the mean |Φ| (paper:
closer to 0° with ISC) and the mean |ΔΦ| between consecutive frames (paper: smoother with ISC); and at the
path point of the largest |Φ_without − Φ_with| (our "green marker") that difference and the μ0 difference
there (paper 39.5° and 0.041). A Fig. 13-style plot (Φ and μ0 against progress, path boundaries marked) is
written beside ``results.json``.
"""

from __future__ import annotations

import argparse
import io
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eval.paper._common import Row, write_results
from rus_gym.envs.plans.tang import TANG_KEYPOINTS, capture_views, detect_abcd, look_at, park_arm, side_views
from rus_gym.errors import DegenerateInputError, RusGymError, check_choice
from rus_gym.files import write_atomic
from rus_gym.geometry import apply, pose6_from_transform, rotz
from rus_gym.pipeline import CameraAdjustResult, KeypointsNotSeenError, PlanParams, adjust_camera, plan_cardiac

__all__ = [
    "EXPERIMENTS",
    "ISC_FIGURE",
    "PAPER_CAMERA_POSE_STD",
    "PAPER_FIT",
    "PAPER_ISC",
    "PAPER_KEYPOINT_DEVIATION_MM",
    "IscTrace",
    "add_arguments",
    "camera_rows",
    "fit_rows",
    "isc_figure_png",
    "isc_marker",
    "isc_rollout",
    "isc_rows",
    "run",
]

PAPER_KEYPOINT_DEVIATION_MM = (2.36, 2.91, 1.60, 2.19)
"""Tang 3.1: maximum Euclidean deviation of keypoints A, B, C, D over 20 trials."""
PAPER_CAMERA_POSE_STD = {"x": 1.13, "y": 1.12, "z": 0.72, "rx": 0.38, "ry": 0.41, "rz": 0.84}
"""Tang 3.1: ± of the adjusted camera pose (mm, deg)."""
PAPER_FIT = {"mse": 0.28, "rmse": 0.46, "max": 1.19}
"""Tang 3.2: upper bounds over the 8 slices (mm; MSE printed in mm)."""

PAPER_ISC = {"mu0_at_marker": 0.041, "steering_angle_difference_deg": 39.5}
"""Tang 3.3 at the green marker of Fig. 13: μ0 difference (with − without ISC) and desired steering-angle
difference."""
EXPERIMENTS = ("camera", "isc")
"""``camera``: 3.1 and 3.2 (path fitting uses the first adjusted camera pose); ``isc``: 3.3."""
ISC_FIGURE = "fig13_isc.png"
"""File name of the Fig. 13-style plot, beside ``results.json``."""

KEYPOINT_IDS = TANG_KEYPOINTS
"""COCO-17 indices of A (left shoulder), B (right shoulder), C (left hip), D (right hip) — the env's."""


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("tang2024")
    g.add_argument("--subject", type=int, default=1100, help="virtual subject id (default: first test id)")
    g.add_argument("--trials", type=int, default=20, help="random initial camera poses (paper: 20)")
    g.add_argument("--seed", type=int, default=0, help="seed of the experiment's generator")
    g.add_argument("--camera-preset", default="structured_light",
                   help="RGB-D camera preset of rus_gym.world (default: structured_light, the paper's camera class)")
    g.add_argument("--keypoint-bias-mm", type=float, default=4.0,
                   help="detector bias: σ of each landmark's fixed 3-D offset (rus_gym.world default 4 mm)")
    g.add_argument("--keypoint-jitter-px", type=float, default=0.5,
                   help="detector jitter per detection at full resolution (default 0.5 px)")
    g.add_argument(
        "--keypoint-noise-px",
        type=float,
        default=0.0,
        help="the former detector model: fresh pixel noise per detection at full resolution (default 0: off)",
    )
    g.add_argument(
        "--experiments",
        type=_experiments_arg,
        default=list(EXPERIMENTS),
        help=f"comma-separated subset of {', '.join(EXPERIMENTS)} (default: all)",
    )
    g.add_argument("--isc-seed", type=int, default=0, help="env.reset seed of both ISC scans (Fig. 13)")
    g.add_argument(
        "--isc-paths", default="all", choices=("all", "one"), help="planned paths per ISC scan (paper: all 8)"
    )
    g.add_argument(
        "--isc-max-steps", type=int, default=None, help="cap on the steps of each ISC scan (default: to the end)"
    )


def _circular_std(a: NDArray[np.float64]) -> float:
    centre = np.angle(np.mean(np.exp(1j * a)))
    d = np.angle(np.exp(1j * (a - centre)))
    return float(np.std(d))


def camera_rows(final_keypoints: NDArray[np.float64], final_poses: NDArray[np.float64]) -> list[Row]:
    """Rows of 3.1 from the trials' final keypoints (n×4×3, m) and camera poses (n×4×4)."""
    kp = np.asarray(final_keypoints, dtype=np.float64)
    dev = np.linalg.norm(kp - kp.mean(axis=0), axis=2).max(axis=0) * 1e3
    rows = [
        Row(
            f"camera adjustment: max deviation of keypoint {n} ({20 if kp.shape[0] == 20 else kp.shape[0]} "
            "trials)",
            float(dev[i]),
            PAPER_KEYPOINT_DEVIATION_MM[i],
            "<=",
            "mm",
        )
        for i, n in enumerate("ABCD")
    ]
    p6 = np.array([pose6_from_transform(T) for T in final_poses])
    for j, name in enumerate(("x", "y", "z")):
        rows.append(
            Row(
                f"camera adjustment: std of final camera {name}",
                float(np.std(p6[:, j]) * 1e3),
                PAPER_CAMERA_POSE_STD[name],
                "<=",
                "mm",
            )
        )
    for j, name in enumerate(("rx", "ry", "rz")):
        rows.append(
            Row(
                f"camera adjustment: std of final camera {name}",
                float(np.rad2deg(_circular_std(p6[:, 3 + j]))),
                PAPER_CAMERA_POSE_STD[name],
                "<=",
                "deg",
            )
        )
    return rows


def fit_rows(
    mse_m2: NDArray[np.float64], rmse_m: NDArray[np.float64], max_m: NDArray[np.float64]
) -> list[Row]:
    """Rows of 3.2 from the per-slice errors (SI units): the worst slice against the paper's bounds."""
    n = len(rmse_m)
    return [
        Row(
            f"path fitting: max MSE over {n} slices of 0.8 mm",
            float(np.max(mse_m2) * 1e6),
            PAPER_FIT["mse"],
            "<=",
            "mm^2",
        ),
        Row(
            f"path fitting: max RMSE over {n} slices of 0.8 mm",
            float(np.max(rmse_m) * 1e3),
            PAPER_FIT["rmse"],
            "<=",
            "mm",
        ),
        Row(
            f"path fitting: max error (MA) over {n} slices of 0.8 mm",
            float(np.max(max_m) * 1e3),
            PAPER_FIT["max"],
            "<=",
            "mm",
        ),
    ]


@dataclass(frozen=True)
class IscTrace:
    """One scan of ``RusCardiac-v0`` under a baseline law: the env's ``info`` per step (after each step)."""

    policy: str
    progress: NDArray[np.float64]
    """Path progress in [0, 1] over all scanned paths."""
    steering_angle: NDArray[np.float64]
    """Desired steering angle Φ of Eq. 15 on the current frame (rad)."""
    mu0: NDArray[np.float64]
    """Mean grey value μ0 of Ω (Eq. 14, [0, 1])."""
    path_index: NDArray[np.int64]
    force: NDArray[np.float64]
    terminated: bool
    """The env ended the scan (force abort or contact loss) rather than at the end of the paths."""

    def __len__(self) -> int:
        return len(self.progress)


def isc_rollout(
    subject: int, policy: str, seed: int, paths: str = "all", max_steps: int | None = None
) -> IscTrace:
    """Scan ``subject`` with the baseline ``policy`` from ``env.reset(seed=seed)`` to the episode's end."""
    import rus_gym  # noqa: F401  (registers RusCardiac-v0)
    from policies.baselines import make_baseline, make_baseline_env

    env = make_baseline_env("RusCardiac-v0", policy, subjects=[int(subject)], paths=paths, obs_mode="features")
    try:
        law = make_baseline(policy, env)
        obs, _ = env.reset(seed=int(seed))
        rec: dict[str, list[float]] = {k: [] for k in ("progress", "steering_angle", "mu0", "path_index", "force")}
        terminated = False
        while max_steps is None or len(rec["progress"]) < max_steps:
            action, _ = law.predict(obs)
            obs, _, terminated, truncated, info = env.step(action)
            for k, v in rec.items():
                v.append(float(info[k]))
            if terminated or truncated:
                break
    finally:
        env.close()
    return IscTrace(
        policy=policy,
        progress=np.asarray(rec["progress"], dtype=np.float64),
        steering_angle=np.asarray(rec["steering_angle"], dtype=np.float64),
        mu0=np.asarray(rec["mu0"], dtype=np.float64),
        path_index=np.asarray(rec["path_index"], dtype=np.int64),
        force=np.asarray(rec["force"], dtype=np.float64),
        terminated=bool(terminated),
    )


def _common(with_isc: IscTrace, without_isc: IscTrace) -> int:
    n = min(len(with_isc), len(without_isc))
    if n < 2:
        raise DegenerateInputError(f"the ISC scans share {n} steps; at least 2 are needed")
    if not np.allclose(with_isc.progress[:n], without_isc.progress[:n], atol=1e-9):
        raise DegenerateInputError("the two ISC scans did not follow the same path points step by step")
    return n


def isc_marker(with_isc: IscTrace, without_isc: IscTrace) -> int:
    """Step of the largest |Φ_without − Φ_with| over the common steps (our counterpart of the green marker)."""
    n = _common(with_isc, without_isc)
    return int(np.argmax(np.abs(without_isc.steering_angle[:n] - with_isc.steering_angle[:n])))


def isc_rows(with_isc: IscTrace, without_isc: IscTrace) -> list[Row]:
    """Rows of 3.3 (Fig. 13) from the two scans, compared step by step on their common steps."""
    n = _common(with_isc, without_isc)
    k = isc_marker(with_isc, without_isc)
    phi_on, phi_off = np.rad2deg(with_isc.steering_angle[:n]), np.rad2deg(without_isc.steering_angle[:n])
    mu_on, mu_off = with_isc.mu0[:n], without_isc.mu0[:n]
    n_paths = len(np.unique(with_isc.path_index[:n]))
    tag = f"ISC on vs off ({n_paths} path{'s' if n_paths != 1 else ''}, {n} frames)"
    return [
        Row(f"{tag}: mean μ0, with − without ISC", float(mu_on.mean() - mu_off.mean()), 0.0, ">=", "grey [0, 1]"),
        Row(
            f"{tag}: μ0 with − without ISC at the largest steering-angle difference (green marker)",
            float(mu_on[k] - mu_off[k]),
            PAPER_ISC["mu0_at_marker"],
            "~",
            "grey [0, 1]",
        ),
        Row(f"{tag}: mean abs(Φ), with − without ISC", float(np.abs(phi_on).mean() - np.abs(phi_off).mean()), 0.0,
            "<=", "deg"),
        Row(
            f"{tag}: largest abs(Φ_without − Φ_with) at one path point (green marker)",
            float(abs(phi_off[k] - phi_on[k])),
            PAPER_ISC["steering_angle_difference_deg"],
            "~",
            "deg",
        ),
        Row(
            f"{tag}: mean abs(ΔΦ) between consecutive frames, with − without ISC",
            float(np.abs(np.diff(phi_on)).mean() - np.abs(np.diff(phi_off)).mean()),
            0.0,
            "<=",
            "deg",
        ),
    ]


def isc_figure_png(with_isc: IscTrace, without_isc: IscTrace) -> bytes:
    """Fig. 13 of the paper from the two scans: (A) Φ in degrees, (B) μ0, against progress; path boundaries
    dotted, the largest steering-angle difference as a green line."""
    import matplotlib

    matplotlib.use("Agg")  # before pyplot: rendered headless
    import matplotlib.pyplot as plt

    n = _common(with_isc, without_isc)
    k = isc_marker(with_isc, without_isc)
    x = with_isc.progress[:n]
    bounds = x[1:][np.diff(with_isc.path_index[:n]) != 0]
    fig, (ax_phi, ax_mu) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    try:
        for tr, label, style in ((without_isc, "ISC disabled", "C1"), (with_isc, "ISC enabled", "C0")):
            ax_phi.plot(x, np.rad2deg(tr.steering_angle[:n]), style, lw=0.8, label=label)
            ax_mu.plot(x, tr.mu0[:n], style, lw=0.8, label=label)
        for ax in (ax_phi, ax_mu):
            for b in bounds:
                ax.axvline(b, color="0.6", ls=":", lw=0.8)
            ax.axvline(x[k], color="green", lw=1.2)
            ax.grid(alpha=0.3)
        ax_phi.axhline(0.0, color="0.3", lw=0.6)
        ax_phi.set_ylabel("desired steering angle Φ (deg)")
        ax_phi.set_title("(A) desired steering angle", loc="left", fontsize=10)
        ax_mu.set_ylabel("mean grey value μ0")
        ax_mu.set_title("(B) mean grey value of Ω", loc="left", fontsize=10)
        ax_mu.set_xlabel("path progress (dotted: path boundaries; green: largest Φ difference)")
        ax_phi.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
    finally:
        plt.close(fig)
    return buf.getvalue()


@dataclass
class _Rig:
    """Scene, cameras and detector of the experiment (world-frame poses)."""

    scene: Any
    camera_loop: Any
    camera_full: Any
    detector: Any
    keypoints_world: NDArray[np.float64]
    rng: np.random.Generator

    def detect(self, T_world_camera: NDArray[np.float64]) -> NDArray[np.float64]:
        """Capture, detect A–D, lift them with the depth image: 4×3 world points (the paper's step i), NaN rows
        for keypoints not seen — the env's own detection (:func:`rus_gym.envs.plans.tang.detect_abcd`)."""
        return detect_abcd(self.scene, self.camera_loop, self.detector, T_world_camera, self.rng, window=3)[0]


def _in_view(rig: _Rig, T: NDArray[np.float64], margin: float = 20.0) -> bool:
    K = rig.camera_loop.K
    Tc = np.linalg.inv(T)
    p = apply(Tc, rig.keypoints_world[list(KEYPOINT_IDS)])
    nz = rig.camera_loop.noise
    if np.any(p[:, 2] < nz.min_range + 0.05) or np.any(p[:, 2] > nz.max_range - 0.05):
        return False
    u = K.fx * p[:, 0] / p[:, 2] + K.cx
    v = K.fy * p[:, 1] / p[:, 2] + K.cy
    return bool(np.all((u > margin) & (u < K.width - margin) & (v > margin) & (v < K.height - margin)))


def _random_start(rig: _Rig, centre: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    for _ in range(200):
        pos = centre + np.array([*rng.uniform(-0.08, 0.08, 2), rng.uniform(0.6, 0.85)])
        target = centre + np.array([*rng.uniform(-0.03, 0.03, 2), 0.0])
        x_hint = rotz(rng.uniform(-np.deg2rad(30), np.deg2rad(30))) @ np.array([-1.0, 0.0, 0.0])
        T = look_at(pos, target, x_hint)
        if _in_view(rig, T):
            return T
    raise DegenerateInputError("no random initial camera pose sees all four keypoints")


def _build_rig(args: argparse.Namespace) -> tuple[_Rig, Any]:
    from rus_gym.anatomy.subject import make_subject
    from rus_gym.world import build_scene
    from rus_gym.world.camera import CAMERA_PRESETS, CameraIntrinsics, RGBDCamera
    from rus_gym.world.keypoints import KeypointDetector

    subject = make_subject(int(args.subject))
    scene = build_scene(subject.heightmap, keypoints=subject.keypoints)
    # The camera poses are commanded directly (no IK); the arm that would carry the eye-in-hand camera is
    # parked out of the field of view, as in the env's planning stage (it would hide 73k of 368k pixels).
    park_arm(scene)
    rng = np.random.default_rng(int(args.seed))
    full = CAMERA_PRESETS[args.camera_preset].intrinsics
    s = 0.5
    half = CameraIntrinsics(
        int(full.width * s),
        int(full.height * s),
        full.fx * s,
        full.fy * s,
        (full.cx + 0.5) * s - 0.5,
        (full.cy + 0.5) * s - 0.5,
    )
    rig = _Rig(
        scene=scene,
        camera_loop=RGBDCamera(args.camera_preset, intrinsics=half),
        camera_full=RGBDCamera(args.camera_preset),
        detector=KeypointDetector(
            noise_px=float(args.keypoint_noise_px) * s, rng=np.random.default_rng([int(args.seed), 1]),
            bias_m=float(args.keypoint_bias_mm) * 1e-3, jitter_px=float(args.keypoint_jitter_px) * s,
        ),
        keypoints_world=apply(scene.T_world_body, subject.keypoints),
        rng=rng,
    )
    return rig, subject


def _path_views(
    rig: _Rig, T_adj: NDArray[np.float64], centre: NDArray[np.float64]
) -> list[NDArray[np.float64]]:
    """The env's capture code with this experiment's view geometry (the adjusted pose and ±12 cm beside it)."""
    return capture_views(rig.scene, rig.camera_full, side_views()(T_adj, centre), rig.rng, colour=False)


@dataclass
class _Part:
    """One experiment's contribution to the results: rows, set-up, diagnostics and a note for the markdown."""

    rows: list[Row]
    setup: dict[str, Any]
    diagnostics: dict[str, Any]
    notes: str


def _camera_experiment(args: argparse.Namespace) -> _Part:
    """3.1 (camera adjustment from ``trials`` random poses) and 3.2 (path fitting from the first result)."""
    rig, _ = _build_rig(args)
    kp_true = rig.keypoints_world[list(KEYPOINT_IDS)]
    centre = kp_true.mean(axis=0)
    exp_rng = np.random.default_rng([int(args.seed), 2])
    results: list[CameraAdjustResult] = []
    rejected = 0
    while len(results) < int(args.trials):
        T0 = _random_start(rig, centre, exp_rng)
        try:
            results.append(adjust_camera(rig.detect, T0))
        except KeypointsNotSeenError:
            # no view of the search sees all four (a keypoint without depth at a grazing silhouette): the trial
            # is drawn again, as an operator would restart from another pose
            rejected += 1
            if rejected > 2 * int(args.trials):
                raise
    final_kp = np.stack([r.keypoints for r in results])
    final_T = np.stack([r.T_ref_camera for r in results])
    rows = camera_rows(final_kp, final_T)

    views = _path_views(rig, results[0].T_ref_camera, centre)
    plan = plan_cardiac(views, results[0].keypoints, PlanParams(n_paths=8, overlap=0.0008))
    mse = np.array([p.errors.mse for p in plan.paths])
    rmse = np.array([p.errors.rmse for p in plan.paths])
    mx = np.array([p.errors.max for p in plan.paths])
    rows += fit_rows(mse, rmse, mx)
    widths = np.array([p.slice_width for p in plan.paths])

    kp_err = np.linalg.norm(final_kp - kp_true, axis=2).mean(axis=0) * 1e3
    setup = {
        "trials": int(args.trials),
        "seed": int(args.seed),
        "camera_preset": args.camera_preset,
        "keypoint_noise_px": float(args.keypoint_noise_px),
        "keypoint_bias_mm": float(args.keypoint_bias_mm),
        "keypoint_jitter_px": float(args.keypoint_jitter_px),
        "camera_distance_m": 0.67,
        "threshold_m": 0.01,
        "max_iterations": 5,
    }
    diagnostics = {
        "converged_fraction": float(np.mean([r.converged for r in results])),
        "rejected_initial_poses": rejected,
        "mean_iterations": float(np.mean([r.iterations for r in results])),
        "mean_keypoint_error_to_truth_mm": kp_err.tolist(),
        "slice_points": [int(p.slice_points.shape[0]) for p in plan.paths],
        "slice_width_mm": (widths * 1e3).tolist(),
        "slice_rmse_mm": (rmse * 1e3).tolist(),
        "views_points": [int(v.shape[0]) for v in views],
    }
    notes = (
        f"Camera adjustment: `{args.camera_preset}` RGB-D preset, keypoint detector bias "
        f"{float(args.keypoint_bias_mm):g} mm (fixed per landmark) and jitter {float(args.keypoint_jitter_px):g} px "
        f"(+ {float(args.keypoint_noise_px):g} px fresh noise); {int(args.trials)} random initial camera poses; camera "
        "threshold 10 mm, 5 iterations, 670 mm (Tang 3.1). Path fitting: 8 slices of 0.8 mm from three views "
        "(Tang 3.2); the MSE is in mm² (the paper prints mm)."
    )
    return _Part(rows, setup, diagnostics, notes)


def _trace_summary(tr: IscTrace) -> dict[str, Any]:
    phi = np.rad2deg(tr.steering_angle)
    return {
        "steps": len(tr),
        "terminated": tr.terminated,
        "final_progress": float(tr.progress[-1]) if len(tr) else 0.0,
        "mean_mu0": float(tr.mu0.mean()),
        "mean_abs_steering_angle_deg": float(np.abs(phi).mean()),
        "mean_abs_steering_step_deg": float(np.abs(np.diff(phi)).mean()) if len(tr) > 1 else 0.0,
        "std_steering_angle_deg": float(np.std(phi)),
        "max_abs_steering_angle_deg": float(np.abs(phi).max()) if len(tr) else 0.0,
        "mean_force_n": float(tr.force.mean()),
    }


def _isc_experiment(out_dir: Path, args: argparse.Namespace) -> _Part:
    """3.3 (Fig. 13): the two scans, their rows and the plot (written into ``out_dir``)."""
    scans = {
        name: isc_rollout(int(args.subject), name, int(args.isc_seed), args.isc_paths, args.isc_max_steps)
        for name in ("isc_admittance", "admittance")
    }
    on, off = scans["isc_admittance"], scans["admittance"]
    rows = isc_rows(on, off)
    write_atomic(out_dir / ISC_FIGURE, isc_figure_png(on, off))
    k = isc_marker(on, off)
    setup = {
        "isc_seed": int(args.isc_seed),
        "isc_paths": args.isc_paths,
        "isc_max_steps": args.isc_max_steps,
        "isc_env": "RusCardiac-v0",
        "isc_policies": {"enabled": "isc_admittance", "disabled": "admittance"},
    }
    diagnostics = {
        "isc": {
            "enabled": _trace_summary(on),
            "disabled": _trace_summary(off),
            "common_steps": min(len(on), len(off)),
            "marker_step": k,
            "marker_progress": float(on.progress[k]),
            "figure": ISC_FIGURE,
        }
    }
    paths_text = "all planned paths" if args.isc_paths == "all" else "one planned path"
    cut = " (the scans ended at different steps; compared on their common steps)" if len(on) != len(off) else ""
    notes = (
        f"ISC enabled versus disabled (Tang 3.3, Fig. 13): `RusCardiac-v0`, {paths_text}, "
        f"reset seed {int(args.isc_seed)}, baselines `isc_admittance` (enabled) and `admittance` (disabled); Φ is "
        f"Eq. 15 with the env's gain K = 0.5 (the paper states no K), μ0 the mean grey of Ω{cut}. "
        f"Green marker: the step of the largest steering-angle difference.\n\n![Fig. 13: Φ and μ0, ISC on and off]"
        f"({ISC_FIGURE})"
    )
    return _Part(rows, setup, diagnostics, notes)


def _experiments(spec: str | list[str]) -> list[str]:
    names = [n.strip() for n in (spec.split(",") if isinstance(spec, str) else spec) if n.strip()]
    if not names:
        raise ValueError(f"experiments={spec!r}; allowed: a comma-separated subset of {', '.join(EXPERIMENTS)}")
    for n in names:
        check_choice("experiment", n, EXPERIMENTS)
    return [n for n in EXPERIMENTS if n in names]


def _experiments_arg(spec: str) -> list[str]:
    try:
        return _experiments(spec)
    except (RusGymError, ValueError) as e:
        raise argparse.ArgumentTypeError(str(e)) from e


def run(out_dir: str | Path, args: argparse.Namespace) -> Path:
    """Run the chosen experiments and write ``results.json`` / ``results.md`` (and the plot) into ``out_dir``."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    names = _experiments(getattr(args, "experiments", list(EXPERIMENTS)))
    parts: list[_Part] = []
    if "camera" in names:
        parts.append(_camera_experiment(args))
    if "isc" in names:
        parts.append(_isc_experiment(out, args))
    rows = [r for p in parts for r in p.rows]
    setup: dict[str, Any] = {"subject": int(args.subject), "experiments": names}
    diagnostics: dict[str, Any] = {}
    for p in parts:
        setup.update(p.setup)
        diagnostics.update(p.diagnostics)
    diagnostics["wall_time_s"] = time.perf_counter() - t0
    notes = "\n\n".join(
        [f"Virtual subject {int(args.subject)} (test split).", *(p.notes for p in parts),
         "Generated by `python -m eval.paper tang2024 --out DIR`."]
    )
    return write_results(out, "tang2024", rows, notes, {"setup": setup, "diagnostics": diagnostics})
