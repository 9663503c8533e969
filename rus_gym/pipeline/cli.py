"""Command line of rus_gym.pipeline for real data (Tang et al. 2024, Huang et al.).

``python -m rus_gym.pipeline plan-cardiac --cloud body.ply --keypoints kp.json [--views more.ply …]
--out plan.json`` — the planning stage (:func:`rus_gym.pipeline.plan_cardiac`); the poses come out in the
input cloud's frame, in metres and degrees (stated in the file).

``python -m rus_gym.pipeline handeye …``, ``… us-calib …``, ``… arus-plan …`` — ARUS calibration and planning
(:mod:`rus_gym.pipeline.arus_cli`).

``python -m rus_gym.pipeline isc --video echo.mp4 --out angles.csv`` — the image steering control
(Tang Algorithm 1) on every frame of a video: steering angle Φ (degrees), μ0, a, b per frame.

``python -m rus_gym.pipeline reconstruct FRAMES.npz --out volume.nii.gz [--method bezier|pnn] [--voxel-mm 0.2]``
— 3-D reconstruction of tracked B-scans (Huang IV, :mod:`rus_gym.pipeline.reconstruct`): ``FRAMES.npz`` holds
``images`` (N×H×W), ``T_ref_image`` (N×4×4 poses of the image planes, m; pixel (u, v) at (s_x·u, s_y·v, 0)) and
``spacing`` (s_x, s_y in m); the NIfTI file carries the voxel spacing and origin in mm.

``python -m rus_gym.pipeline csa --robot ur3_mobile [--targets …] --out lut.json`` — the MORUSS
configuration-space analysis (:mod:`rus_gym.pipeline.csa`): one base pose b* per target in the atlas frame.
``python -m rus_gym.pipeline explore --cloud room.ply [--targets liver …] --out body.json`` — couch plane and
body frame of a cloud with z up (:func:`rus_gym.pipeline.moruss.segment_body`), optionally the registered
atlas structures.

Keypoint file: JSON with ``A``, ``B``, ``C``, ``D`` (left shoulder, right shoulder, left hip, right hip; the
long names ``left_shoulder`` … are accepted too) as ``[x, y, z]`` in the cloud's frame, and an optional
``"units": "m" | "mm"`` (default m). Bad input ends with exit status 2 and a message naming the problem.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rus_gym.errors import CorruptFileError, RusGymError, check_choice
from rus_gym.files import read_json, write_atomic
from rus_gym.pipeline.arus_cli import add_arus_commands

__all__ = ["load_cloud", "load_keypoints", "load_view_priors", "main", "read_video_gray"]

KEYPOINT_ALIASES = {
    "A": ("A", "left_shoulder"),
    "B": ("B", "right_shoulder"),
    "C": ("C", "left_hip"),
    "D": ("D", "right_hip"),
}
UNIT_SCALE = {"m": 1.0, "mm": 1e-3}


def load_cloud(path: str | Path, units: str = "m") -> np.ndarray:
    """Points (N×3, metres) of a point-cloud file open3d reads (.ply, .pcd, .xyz, .pts) or a .npy array."""
    import open3d as o3d

    check_choice("units", units, UNIT_SCALE)
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"cloud file {str(p)!r} does not exist")
    if p.suffix.lower() == ".npy":
        try:
            pts = np.load(p, allow_pickle=False)
        except ValueError as e:
            raise CorruptFileError(f"cloud file {str(p)!r} is not a readable .npy array: {e}") from e
    else:
        pts = np.asarray(o3d.io.read_point_cloud(str(p)).points)  # type: ignore[arg-type]
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CorruptFileError(f"cloud file {str(p)!r} does not hold N×3 points (got shape {pts.shape})")
    if pts.shape[0] == 0:
        raise CorruptFileError(f"cloud file {str(p)!r} holds no points (empty or not a point-cloud file)")
    bad = ~np.all(np.isfinite(pts), axis=1)
    if bad.any():
        raise ValueError(
            f"cloud file {str(p)!r} has {int(bad.sum())} points with NaN/inf coordinates; "
            "allowed: finite coordinates (drop invalid depth pixels before saving)"
        )
    return pts * UNIT_SCALE[units]


def load_keypoints(path: str | Path) -> np.ndarray:
    """A, B, C, D (4×3, metres) from the keypoint JSON described in the module docstring."""
    p = Path(path)
    data = read_json(p, "keypoint file")
    if not isinstance(data, dict):
        raise CorruptFileError(f"keypoint file {str(p)!r} must hold a JSON object with keys A, B, C, D")
    units = check_choice("units", data.get("units", "m"), UNIT_SCALE)
    out = np.empty((4, 3))
    for i, (key, names) in enumerate(KEYPOINT_ALIASES.items()):
        val = next((data[n] for n in names if n in data), None)
        if val is None:
            raise ValueError(f"keypoint file {str(p)!r} lacks keypoint {key} (also accepted: {names[1]!r})")
        arr = np.asarray(val, dtype=np.float64)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"keypoint {key}={val!r} in {str(p)!r}; allowed: 3 finite numbers [x, y, z]")
        out[i] = arr * UNIT_SCALE[units]
    return out


def load_view_priors(path: str | Path, n_views: int, units: str = "m") -> list[np.ndarray]:
    """A JSON list of ``n_views`` 4×4 matrices ``T_cloud_viewk`` (the camera poses of the extra views in the
    main cloud's frame; translations in ``units``)."""
    p = Path(path)
    data = read_json(p, "view-prior file")
    arr = np.asarray(data, dtype=np.float64) if isinstance(data, list) else np.zeros((0,))
    if arr.shape != (n_views, 4, 4):
        raise ValueError(
            f"view-prior file {str(p)!r} holds shape {arr.shape}; allowed: a list of {n_views} 4×4 matrices, "
            "one per --views entry"
        )
    arr[:, :3, 3] *= UNIT_SCALE[check_choice("units", units, UNIT_SCALE)]
    return [a for a in arr]


def read_video_gray(path: str | Path) -> tuple[list[np.ndarray], float]:
    """All frames of a video as uint8 grey images, and its frame rate (0 if unknown)."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"video file {str(p)!r} does not exist")
    cap = cv2.VideoCapture(str(p))
    try:
        if not cap.isOpened():
            raise CorruptFileError(
                f"video file {str(p)!r} cannot be opened by OpenCV (unknown or corrupt format)"
            )
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame)
    finally:
        cap.release()
    if not frames:
        raise CorruptFileError(f"video file {str(p)!r} has no readable frames")
    return frames, fps


def _plan(args: argparse.Namespace) -> int:
    from rus_gym.pipeline.tang import PlanParams, plan_cardiac

    views = [load_cloud(args.cloud, args.cloud_units)]
    views += [load_cloud(v, args.cloud_units) for v in args.views]
    kp = load_keypoints(args.keypoints)
    priors = None
    if args.view_priors is not None:
        priors = [None, *load_view_priors(args.view_priors, len(args.views), args.cloud_units)]
    params = PlanParams(
        theta=float(np.deg2rad(args.theta_deg)),
        probe_width=args.probe_width_mm * 1e-3,
        overlap=args.overlap_mm * 1e-3,
        n_paths=args.n_paths,
        point_spacing=args.spacing_mm * 1e-3,
        register=not args.no_register,
    )
    plan = plan_cardiac(views, kp, params, view_priors=priors)
    doc: dict[str, Any] = {"tool": "rus_gym.pipeline plan-cardiac", "inputs": {
        "cloud": str(args.cloud), "views": [str(v) for v in args.views], "keypoints": str(args.keypoints),
        "cloud_units": args.cloud_units}}
    doc.update(plan.to_json())
    write_atomic(args.out, json.dumps(doc, indent=1))
    n = sum(len(p.poses.positions) for p in plan.paths)
    print(f"wrote {args.out}: {len(plan.paths)} paths, {n} probe poses")
    return 0


def _isc(args: argparse.Namespace) -> int:
    from rus_gym.control.isc import ImageSteeringController, ObservationRegion

    frames, fps = read_video_gray(args.video)
    rows, cols = frames[0].shape[:2]
    centre = (
        0.0 if args.apex_y is None else args.apex_y,
        (cols - 1) / 2.0 if args.apex_x is None else args.apex_x,
    )
    region = ObservationRegion(
        shape=(rows, cols),
        center=centre,
        r_min=args.r_min if args.r_min is not None else 0.25 * rows,
        r_max=args.r_max if args.r_max is not None else 0.75 * rows,
        theta_min=float(np.deg2rad(args.theta_start_deg)),
        theta_max=float(np.deg2rad(args.theta_end_deg)),
        m=args.m,
    )
    isc = ImageSteeringController(region, gain=args.gain, sigma_ratio=args.sigma_ratio, mu0_gate=args.gate)
    lines: list[list[Any]] = []
    for i, fr in enumerate(frames):
        if fr.shape != (rows, cols):
            raise CorruptFileError(
                f"frame {i} of {args.video!r} has shape {fr.shape}, frame 0 {(rows, cols)}"
            )
        r = isc(fr)
        t = i / fps if fps > 0 else float("nan")
        lines.append([i, f"{t:.6f}", f"{np.rad2deg(r.phi):.6f}", f"{r.mu0:.6f}", r.a, r.b, int(r.active)])
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "time_s", "phi_deg", "mu0", "a", "b", "active"])
    w.writerows(lines)
    write_atomic(args.out, buf.getvalue())
    print(f"wrote {args.out}: {len(lines)} frames")
    return 0


def _reconstruct(args: argparse.Namespace) -> int:
    from rus_gym.pipeline.reconstruct import TrackedFrames, empty_fraction, reconstruct, save_nifti

    frames = TrackedFrames.load(args.frames)
    if not (args.voxel_mm > 0):
        raise ValueError(f"--voxel-mm={args.voxel_mm!r}; allowed: a positive voxel edge in mm")
    vol, grid = reconstruct(frames, args.voxel_mm * 1e-3, args.method, margin=args.margin_mm * 1e-3)
    save_nifti(args.out, vol, grid)
    print(f"wrote {args.out}: {len(frames)} frames -> {' x '.join(map(str, grid.shape))} voxels of "
          f"{args.voxel_mm:g} mm ({args.method}), {100 * empty_fraction(vol):.1f} % empty")
    return 0


def _csa(args: argparse.Namespace) -> int:
    from rus_gym.anatomy.atlas import atlas, phantom_atlas
    from rus_gym.pipeline.csa import capability_map, csa, save_lut

    a = phantom_atlas() if args.atlas == "moruss_body" else atlas()
    targets = args.targets or (["liver", "heart", "femoral_vein_left"] if args.atlas == "moruss_body" else
                               ["liver", "kidney_right", "kidney_left", "femur_right", "femur_left"])
    cmap = capability_map(args.robot, n_samples=args.map_samples, position_step=args.map_step_mm * 1e-3)
    lut: dict[str, Any] = {}
    from rus_gym.pipeline.csa import CAPABILITY_VERSION

    meta: dict[str, Any] = {"tool": "rus_gym.pipeline csa", "robot": args.robot, "atlas": args.atlas,
                            "capability": CAPABILITY_VERSION,
                            "grid_m": args.grid_mm * 1e-3, "n_orientations": args.n_orientations,
                            "gamma": args.gamma, "w_m": args.w_m, "w_r": args.w_r, "per_target": {}}
    for t in targets:
        r = csa(a, t, robot=args.robot, grid=args.grid_mm * 1e-3, n_orientations=args.n_orientations,
                gamma=args.gamma, w_m=args.w_m, w_r=args.w_r, cmap=cmap)
        lut[t] = r.b_star
        i = r.b_star_index
        meta["per_target"][t] = {"coverage": float(r.coverage[i]), "max_coverage": float(r.coverage.max()),
                                 "manipulability": float(r.manipulability[i]),
                                 "robustness_m": float(r.robustness[i]), "seconds": round(r.seconds, 2)}
        print(f"{t}: b* = ({r.b_star[0]:+.3f} m, {r.b_star[1]:+.3f} m, {np.rad2deg(r.b_star[2]):.0f} deg), "
              f"C = {100 * r.coverage[i]:.1f} % (max {100 * r.coverage.max():.1f} %), R = "
              f"{1e3 * r.robustness[i]:.0f} mm, {r.seconds:.1f} s")
    save_lut(args.out, lut, meta=meta)
    print(f"wrote {args.out}: {len(lut)} targets")
    return 0


def _explore(args: argparse.Namespace) -> int:
    from rus_gym.anatomy.atlas import atlas
    from rus_gym.pipeline.moruss import register_atlas, segment_body

    ex = segment_body(load_cloud(args.cloud, args.cloud_units))
    doc: dict[str, Any] = {"tool": "rus_gym.pipeline explore", "inputs": {"cloud": str(args.cloud)},
                           "units": "m", "couch_plane": ex.couch_plane.tolist(),
                           "T_cloud_body": ex.T_world_body.tolist(), "body_points": len(ex.body_points)}
    if args.targets:
        reg = register_atlas(atlas(), ex)
        doc["T_cloud_atlas"] = reg.T_world_atlas.tolist()
        doc["scale"] = reg.scale
        doc["fitness"] = reg.fitness
        doc["inlier_rmse_m"] = reg.inlier_rmse
        doc["structures"] = {t: {"centroid": reg.structure(t).mean(axis=0).tolist(),
                                 "min": reg.structure(t).min(axis=0).tolist(),
                                 "max": reg.structure(t).max(axis=0).tolist()} for t in args.targets}
    write_atomic(args.out, json.dumps(doc, indent=1))
    print(f"wrote {args.out}: {len(ex.body_points)} body points")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m rus_gym.pipeline", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    add_arus_commands(sub)
    p = sub.add_parser("plan-cardiac", help="Tang 2.2-2.3: ROI, NURBS scan paths and probe poses")
    p.add_argument("--cloud", required=True, help="raw body cloud (.ply/.pcd/.xyz/.npy)")
    p.add_argument("--keypoints", required=True, help="JSON with A, B, C, D in the cloud's frame")
    p.add_argument("--views", nargs="*", default=[], help="more views, same frame ± calibration")
    p.add_argument("--out", required=True, help="plan JSON to write")
    p.add_argument("--view-priors", default=None,
                   help="JSON list of 4x4 poses of the --views in the --cloud frame (default: same frame)")
    p.add_argument("--cloud-units", default="m", choices=sorted(UNIT_SCALE))
    p.add_argument("--theta-deg", type=float, default=0.0, help="ROI angle θ (deg)")
    p.add_argument("--probe-width-mm", type=float, default=20.0, help="d, probe width (mm)")
    p.add_argument("--overlap-mm", type=float, default=0.8, help="c, overlap and slice width (mm)")
    p.add_argument("--n-paths", type=int, default=None, help="number of paths (default from d - c)")
    p.add_argument("--spacing-mm", type=float, default=5.0, help="arc-length spacing of path points (mm)")
    p.add_argument("--no-register", action="store_true", help="trust the views' frames (no FPFH/RANSAC/ICP)")
    p.set_defaults(func=_plan)
    q = sub.add_parser("isc", help="Tang Algorithm 1: steering angle and mu0 per video frame")
    q.add_argument("--video", required=True)
    q.add_argument("--out", required=True, help="CSV to write")
    q.add_argument("--apex-x", type=float, default=None, help="sector apex column (px), default centre")
    q.add_argument("--apex-y", type=float, default=None, help="sector apex row (px), default 0")
    q.add_argument("--r-min", type=float, default=None, help="inner radius (px), default 0.25 height")
    q.add_argument("--r-max", type=float, default=None, help="outer radius (px), default 0.75 height")
    q.add_argument("--theta-start-deg", type=float, default=-40.0)
    q.add_argument("--theta-end-deg", type=float, default=40.0)
    q.add_argument("--m", type=int, default=24, help="number of sub-regions (Fig. 8B: 24)")
    q.add_argument("--gain", type=float, default=1.0, help="K of Eq. 15")
    q.add_argument("--sigma-ratio", type=float, default=1.0, help="sigma = ratio * mu0")
    q.add_argument("--gate", type=float, default=0.16, help="steer only when mu0 > gate")
    q.set_defaults(func=_isc)
    r = sub.add_parser("reconstruct", help="Huang IV: tracked B-scans -> 3-D volume (NIfTI, mm affine)")
    r.add_argument("frames", help=".npz with images (NxHxW), T_ref_image (Nx4x4, m) and spacing (s_x, s_y in m)")
    r.add_argument("--out", required=True, help="volume to write (.nii or .nii.gz)")
    r.add_argument("--method", default="bezier", choices=["bezier", "pnn"],
                   help="bezier: the paper's cubic Bezier over 4 frames; pnn: pixel nearest neighbour + hole filling")
    r.add_argument("--voxel-mm", type=float, default=0.2, help="voxel edge (mm)")
    r.add_argument("--margin-mm", type=float, default=0.0, help="grid margin around the frames (mm)")
    r.set_defaults(func=_reconstruct)
    c = sub.add_parser("csa", help="MORUSS II-B: configuration-space analysis -> base-pose LUT (JSON)")
    c.add_argument("--robot", default="ur3_mobile", choices=["ur3_mobile"])
    c.add_argument("--atlas", default="mean", choices=["mean", "moruss_body"],
                   help="mean: the mean-subject atlas; moruss_body: the lab phantom's atlas")
    c.add_argument("--targets", nargs="*", default=None, help="structures (default: the paper's for the atlas)")
    c.add_argument("--out", required=True, help="LUT JSON to write")
    c.add_argument("--grid-mm", type=float, default=50.0, help="floor grid (mm)")
    c.add_argument("--n-orientations", type=int, default=8, help="base headings")
    c.add_argument("--gamma", type=float, default=0.95, help="coverage threshold of the valid set")
    c.add_argument("--w-m", type=float, default=0.5, help="weight of the normalised manipulability")
    c.add_argument("--w-r", type=float, default=0.5, help="weight of the normalised robustness")
    c.add_argument("--map-samples", type=int, default=1 << 23,
                   help="capability map: forward-kinematics samples (built once, cached)")
    c.add_argument("--map-step-mm", type=float, default=15.0, help="capability map: (r, z) cell size (mm)")
    c.set_defaults(func=_csa)
    e = sub.add_parser("explore", help="MORUSS II-C-1/2: couch plane, body frame (+ atlas registration)")
    e.add_argument("--cloud", required=True, help="room/body cloud with z up (.ply/.pcd/.xyz/.npy)")
    e.add_argument("--cloud-units", default="m", choices=sorted(UNIT_SCALE))
    e.add_argument("--targets", nargs="*", default=[], help="atlas structures to locate in the cloud")
    e.add_argument("--out", required=True, help="JSON to write")
    e.set_defaults(func=_explore)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (RusGymError, ValueError, FileNotFoundError, KeyError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"error: {msg}", file=sys.stderr)
        return 2
