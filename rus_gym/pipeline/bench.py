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


@register("pipeline.moruss.csa_s", unit="s")
def csa_s() -> Result:
    """MORUSS II-B: the full CSA of the liver on the atlas at the paper's resolution (50 mm floor, 8 headings,
    10 mm skin), one core, the capability map read from the cache (its one-off build time reported beside
    it); target ≤ 120 s (the paper took 11.86 h). Beside it: agreement of the map's reachability verdicts
    with per-pose DLS IK on 200 random (valid base pose × ROI window) pairs and 200 random (evaluated pose ×
    ROI window) pairs."""
    from rus_gym.anatomy.atlas import atlas
    from rus_gym.pipeline import csa as C

    t0 = time.perf_counter()
    cmap = C.capability_map()
    t_map = time.perf_counter() - t0
    a = atlas()
    out: dict[str, C.CsaResult] = {}

    def run() -> None:
        out["r"] = C.csa(a, "liver", cmap=cmap)

    t = median_time(run, warmup=0, repeat=1)
    c0 = time.process_time()
    run()
    cpu = time.process_time() - c0
    r = out["r"]
    rng = np.random.default_rng(0)
    evaluated = np.flatnonzero(r.feasible & (r.coverage > 0))
    agree = {}
    for name, pool in (("valid", np.flatnonzero(r.valid)), ("evaluated", evaluated)):
        ks = rng.choice(pool, 200)
        js = rng.integers(0, len(r.roi), 200)
        p, d = C.arm_frame_windows(r, ks, js, cmap)
        agree[name] = C.ik_agreement(cmap, p, d, n_seeds=6)["agreement"]
    k = r.b_star_index
    return Result(t, extra={
        "target_s": 120.0, "paper_s": 11.86 * 3600, "cpu_s": cpu, "map_s_this_run": t_map,
        "base_poses": float(len(r.base_poses)), "evaluated_poses": float(len(evaluated)),
        "roi_points": float(len(r.roi)), "ik_agreement_valid": agree["valid"],
        "ik_agreement_evaluated": agree["evaluated"], "coverage_b_star": float(r.coverage[k]),
        "b_star": ", ".join(f"{v:.3f}" for v in r.b_star), "load_avg_1min": os.getloadavg()[0]})


@register("pipeline.moruss.register_s", unit="s")
def register_s() -> Result:
    """MORUSS II-C-2: scale + ICP of the atlas skin to the explored body cloud of test subject 1100 (4 Azure
    Kinect views); median of 3. Beside it: the liver's ASSD to the true liver (6 mm surface voxels)."""
    from rus_gym.anatomy.atlas import atlas, structure_points
    from rus_gym.anatomy.subject import make_subject
    from rus_gym.pipeline import moruss as M
    from rus_gym.world import build_scene

    s = make_subject(1100)
    scene = build_scene(s.heightmap, robot="ur3_mobile", probe="convex", camera="none")
    t0 = time.perf_counter()
    ex = M.explore_body(scene, n_views=4, seed=0)
    t_explore = time.perf_counter() - t0
    a = atlas()
    out: dict[str, M.AtlasRegistration] = {}

    def run() -> None:
        out["r"] = M.register_atlas(a, ex)

    t = median_time(run, warmup=1, repeat=3)
    reg = out["r"]
    T = scene.T_world_body
    true = structure_points(s, "liver", 10**6) @ T[:3, :3].T + T[:3, 3]
    d = M.assd(reg.structure("liver"), true, surface_spacing=0.006)
    return Result(t, extra={"explore_s": t_explore, "scale": reg.scale, "fitness": reg.fitness,
                            "inlier_rmse_mm": 1e3 * reg.inlier_rmse, "liver_assd_mm": 1e3 * d,
                            "body_points": float(len(ex.body_points))})
