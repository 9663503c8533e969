"""Benchmarks of rus_gym.pipeline: ``python -m rus_gym.bench --only pipeline``."""

from __future__ import annotations

import os
import time

import numpy as np

from rus_gym.bench import Result, median_time, register
from rus_gym.pipeline.synthetic import synthetic_views
from rus_gym.pipeline.tang import plan_cardiac


@register("pipeline.tang.plan_s", unit="s")
def plan_s() -> Result:
    """Tang 2.2–2.3 from three raw 300k-point views (synthetic torso + couch + clutter) to probe poses;
    target ≤ 2 s."""
    views, kp, _ = synthetic_views(np.random.default_rng(0), n_views=3, points_per_view=300_000)
    out: dict[str, int] = {}

    def run() -> None:
        plan = plan_cardiac(views, kp)
        out["paths"] = len(plan.paths)
        out["poses"] = sum(len(p.poses.positions) for p in plan.paths)

    t = median_time(run, warmup=1, repeat=5)
    # process CPU time of one run (all threads): what the wall time would be on an otherwise idle core
    c0 = time.process_time()
    run()
    cpu = time.process_time() - c0
    return Result(
        t,
        extra={"target_s": 2.0, "cpu_s": cpu, "load_avg_1min": os.getloadavg()[0],
               "points_per_view": float(views[0].shape[0]), "paths": float(out["paths"]),
               "poses": float(out["poses"])},
    )


@register("pipeline.huang.reconstruct_s", unit="s")
def reconstruct_s() -> Result:
    """Huang's Bezier reconstruction of 102 tracked frames into a 96 × 106 × 262 voxel grid (the thyroid row of
    Table II), one core; target ≤ 0.5 s (the paper took 8.7 s). Reference: the same method in plain vectorised
    numpy, in the same run."""
    from rus_gym.bench import Reference
    from rus_gym.pipeline.reconstruct import VoxelGrid, reconstruct_bezier, reconstruct_bezier_numpy
    from rus_gym.pipeline.synthetic import synthetic_sweep

    frames = synthetic_sweep(lambda p: np.sin(60 * p[:, 0]) * np.cos(40 * p[:, 1]) + 50 * p[:, 2])
    grid = VoxelGrid(np.zeros(3), 0.0001, (96, 106, 262))
    t = median_time(lambda: reconstruct_bezier(frames, grid), warmup=1, repeat=5)
    t_ref = median_time(lambda: reconstruct_bezier_numpy(frames, grid), warmup=0, repeat=1)
    return Result(t, reference=Reference("numpy Bezier (same method, vectorised)", t_ref, "s"),
                  extra={"target_s": 0.5, "paper_s": 8.7, "frames": 102.0, "voxels": float(96 * 106 * 262)})


@register("pipeline.arus.trajectory_s", unit="s")
def arus_trajectory_s() -> Result:
    """ARUS II-D from one raw 640 × 480 RealSense capture of the realistic forearm phantom (≈ 300k points, depth
    noise) to the N × 7 trajectory at 0.5 mm: RANSAC plane, ROI, 8 mm voxels, outliers, mesh, path; one core."""
    from rus_gym.anatomy.phantoms import phantom
    from rus_gym.pipeline.arus import arus_roi, arus_trajectory, capture_scene_cloud
    from rus_gym.world import build_scene

    s = phantom("arus_forearm_realistic")
    scene = build_scene(s.heightmap, robot="panda", probe="linear", camera="eye_in_hand", respiration_amplitude=0.0)
    cap = capture_scene_cloud(scene, rng=np.random.default_rng(0))
    out: dict[str, int] = {}

    def run() -> None:
        up = cap.T_world_camera_estimated[:3, :3].T @ scene.T_world_body[:3, 2]
        roi = arus_roi(cap.points_camera, cap.fiducials_camera, T_base_cloud=cap.T_world_camera_estimated, up=up)
        out["poses"] = len(arus_trajectory(roi))
        out["roi_points"] = len(roi.points)

    t = median_time(run, warmup=1, repeat=5)
    return Result(t, extra={"points": float(len(cap.points_camera)), "poses": float(out["poses"]),
                            "roi_points": float(out["roi_points"])})
