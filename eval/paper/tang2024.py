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
paper writes mm). The ISC on/off comparison of 3.3 (Fig. 13) needs the full environment and is reported by
the environment's evaluation, not here.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from eval.paper._common import Row, write_results
from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import apply, pose6_from_transform, rotz
from rus_gym.pipeline import CameraAdjustResult, PlanParams, adjust_camera, deproject_keypoints, plan_cardiac

__all__ = [
    "PAPER_CAMERA_POSE_STD",
    "PAPER_FIT",
    "PAPER_KEYPOINT_DEVIATION_MM",
    "add_arguments",
    "camera_rows",
    "fit_rows",
    "run",
]

PAPER_KEYPOINT_DEVIATION_MM = (2.36, 2.91, 1.60, 2.19)
"""Tang 3.1: maximum Euclidean deviation of keypoints A, B, C, D over 20 trials."""
PAPER_CAMERA_POSE_STD = {"x": 1.13, "y": 1.12, "z": 0.72, "rx": 0.38, "ry": 0.41, "rz": 0.84}
"""Tang 3.1: ± of the adjusted camera pose (mm, deg)."""
PAPER_FIT = {"mse": 0.28, "rmse": 0.46, "max": 1.19}
"""Tang 3.2: upper bounds over the 8 slices (mm; MSE printed in mm)."""

KEYPOINT_IDS = (5, 6, 11, 12)
"""COCO-17 indices of A (left shoulder), B (right shoulder), C (left hip), D (right hip)."""


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("tang2024")
    g.add_argument("--subject", type=int, default=1100, help="virtual subject id (default: first test id)")
    g.add_argument("--trials", type=int, default=20, help="random initial camera poses (paper: 20)")
    g.add_argument("--seed", type=int, default=0, help="seed of the experiment's generator")
    g.add_argument("--camera-preset", default="azure_kinect", help="RGB-D camera preset of rus_gym.world")
    g.add_argument(
        "--keypoint-noise-px",
        type=float,
        default=3.0,
        help="detector pixel noise at full resolution (rus_gym.world default 3 px)",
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
        """Capture, detect A–D, lift them with the depth image: 4×3 world points (the paper's step i)."""
        cam = self.camera_loop
        depth, _ = cam.capture(self.scene, T_world_camera, self.rng)
        pix, _ = self.detector.detect(self.keypoints_world, T_world_camera, cam.K, depth)
        sel = pix[list(KEYPOINT_IDS)]
        if not np.all(np.isfinite(sel)):
            raise DegenerateInputError("a shoulder or hip keypoint is out of the camera's view")
        K = cam.K
        return deproject_keypoints(sel, depth, K.fx, K.fy, K.cx, K.cy, T_ref_camera=T_world_camera, window=3)


def _look_at(
    position: NDArray[np.float64], target: NDArray[np.float64], x_hint: NDArray[np.float64]
) -> NDArray[np.float64]:
    z = target - position
    z /= np.linalg.norm(z)
    x = x_hint - (x_hint @ z) * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, position
    return T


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
        T = _look_at(pos, target, x_hint)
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
    # parked out of the field of view (base joint turned by 180°). Left at its home pose it stands between
    # the camera and the chest and hides the ROI (73k of 368k pixels at the adjusted pose).
    q = np.array(scene.q, dtype=np.float64)
    q[0] += np.pi
    scene.reset(q)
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
            noise_px=float(args.keypoint_noise_px) * s, rng=np.random.default_rng([int(args.seed), 1])
        ),
        keypoints_world=apply(scene.T_world_body, subject.keypoints),
        rng=rng,
    )
    return rig, subject


def _path_views(
    rig: _Rig, T_adj: NDArray[np.float64], centre: NDArray[np.float64]
) -> list[NDArray[np.float64]]:
    views = []
    for side in (0.0, -0.12, 0.12):
        pos = T_adj[:3, 3] + side * T_adj[:3, 0]
        T = T_adj if side == 0.0 else _look_at(pos, centre, T_adj[:3, 0])
        depth, _ = rig.camera_full.capture(rig.scene, T, rig.rng)
        _, world = rig.camera_full.point_cloud(depth, None, T)
        views.append(np.asarray(world.points))
    return views


def run(out_dir: str | Path, args: argparse.Namespace) -> Path:
    """Run both experiments and write ``results.json`` / ``results.md`` into ``out_dir``."""
    t0 = time.perf_counter()
    rig, subject = _build_rig(args)
    kp_true = rig.keypoints_world[list(KEYPOINT_IDS)]
    centre = kp_true.mean(axis=0)
    exp_rng = np.random.default_rng([int(args.seed), 2])
    results: list[CameraAdjustResult] = []
    rejected = 0
    while len(results) < int(args.trials):
        T0 = _random_start(rig, centre, exp_rng)
        try:
            results.append(adjust_camera(rig.detect, T0))
        except DegenerateInputError:
            # a keypoint without depth (hidden by the robot arm, which stays at its home pose here, or at a
            # grazing silhouette): the trial is drawn again, as an operator would restart from another pose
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
    extra = {
        "setup": {
            "subject": int(args.subject),
            "trials": int(args.trials),
            "seed": int(args.seed),
            "camera_preset": args.camera_preset,
            "keypoint_noise_px": float(args.keypoint_noise_px),
            "camera_distance_m": 0.67,
            "threshold_m": 0.01,
            "max_iterations": 5,
        },
        "diagnostics": {
            "converged_fraction": float(np.mean([r.converged for r in results])),
            "rejected_initial_poses": rejected,
            "mean_iterations": float(np.mean([r.iterations for r in results])),
            "mean_keypoint_error_to_truth_mm": kp_err.tolist(),
            "slice_points": [int(p.slice_points.shape[0]) for p in plan.paths],
            "slice_width_mm": (widths * 1e3).tolist(),
            "slice_rmse_mm": (rmse * 1e3).tolist(),
            "views_points": [int(v.shape[0]) for v in views],
            "wall_time_s": time.perf_counter() - t0,
        },
    }
    notes = (
        f"Virtual subject {int(args.subject)} (test split), `{args.camera_preset}` RGB-D preset, keypoint "
        f"detector noise {float(args.keypoint_noise_px):g} px; {int(args.trials)} random initial camera "
        "poses; camera threshold 10 mm, 5 iterations, 670 mm (Tang 3.1). Path fitting: 8 slices of 0.8 mm "
        "from three views (Tang 3.2); the MSE is in mm² (the paper prints mm). Generated by "
        "`python -m eval.paper tang2024 --out DIR`."
    )
    return write_results(out_dir, "tang2024", rows, notes, extra)
