"""ARUS subcommands of ``python -m rus_gym.pipeline`` (003_5c615332ef8e7054.txt II-B to II-D; the library is
:mod:`rus_gym.pipeline.arus`).

``handeye [--poses VIEWS.npz | --simulate N [--render]] [--out FILE.json]`` — camera-to-flange AX = XB with every
OpenCV method (``--render``: the views are images of the scene's camera, not projected corners). ``VIEWS.npz`` holds
``R_gripper2base`` (n×3×3 or n×3 rotation vectors), ``t_gripper2base`` (n×3), ``R_target2cam``, ``t_target2cam``
(the board poses from ``cv2.solvePnP``) and optionally ``T_true`` (4×4, the known ``EE T_C``); translations in
``--units`` (m or mm). Prints the comparison table (errors against the truth if there is one, and the board-pose
spread, which needs none).

``us-calib [FRAMES.npz | --simulate N] --out calib.json`` — sphere-phantom ultrasound calibration (Eq. 2–4).
``FRAMES.npz`` holds ``frames`` (n×H×W B-mode, uint8), ``T_base_flange`` (n×4×4, m) and optionally
``pixel_mm``; ``--sphere-position`` fixes ``p^O`` (m) from trilateration, ``--estimate-scale`` estimates the
pixel size too. Writes ``EE T_I``, ``T_s``, ``p^O`` and the residual RMSE (mm) as the paper reports it.

``arus-plan --cloud CLOUD --out traj.csv|traj.npy [--fiducials F] [--T-base-cloud T]`` — ROI and scan
trajectory (II-D) of a depth cloud: rows ``x, y, z, qx, qy, qz, qw`` (m; quaternion x, y, z, w) 0.5 mm apart.
``F``: 4×3 marker positions in the cloud's frame (.npy, .csv or JSON list); ``T``: the 4×4 ``O T_EE · EE T_C``
(.npy or JSON) putting the output in the robot's base frame.
"""

from __future__ import annotations

import argparse
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from rus_gym.errors import CorruptFileError
from rus_gym.files import write_atomic

__all__ = ["add_arus_commands", "load_array"]


def load_array(path: str | Path, name: str) -> np.ndarray:
    """A numeric array from .npy, .csv/.txt (comma or whitespace separated) or .json (nested lists)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{name} file {str(p)!r} does not exist")
    try:
        if p.suffix.lower() == ".npy":
            a = np.load(p, allow_pickle=False)
        elif p.suffix.lower() == ".json":
            a = np.asarray(json.loads(p.read_text()), dtype=np.float64)
        else:
            text = p.read_text()
            a = np.loadtxt(io.StringIO(text), delimiter="," if "," in text else None, ndmin=2)
    except (ValueError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"{name} file {str(p)!r} is not a readable numeric array: {e}") from e
    return np.asarray(a, dtype=np.float64)


def _npz(path: str | Path, name: str, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{name} file {str(p)!r} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
    except (ValueError, OSError) as e:
        raise CorruptFileError(f"{name} file {str(p)!r} is not a readable .npz archive: {e}") from e
    missing = [k for k in required if k not in data]
    if missing:
        raise CorruptFileError(f"{name} file {str(p)!r} lacks {missing}; it holds {sorted(data)}")
    return data


def _handeye(args: argparse.Namespace) -> int:
    from rus_gym.pipeline.arus import compare_hand_eye_methods, hand_eye_table, simulate_handeye_views

    scale = 1e-3 if args.units == "mm" else 1.0
    if args.poses is None and args.render:
        from rus_gym.anatomy.phantoms import phantom
        from rus_gym.pipeline.arus import render_handeye_views
        from rus_gym.world import build_scene

        ph = phantom("arus_forearm_simple")
        scene = build_scene(ph.heightmap, robot="panda", probe="linear", camera="eye_in_hand",
                            respiration_amplitude=0.0)
        v = render_handeye_views(scene, args.simulate, seed=args.seed)
        Rg, tg, Rt, tt, T_true = v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam, v.T_flange_camera
        source: dict[str, Any] = {"rendered_views": args.simulate, "seed": args.seed,
                                  "scene": "Panda, eye-in-hand RealSense, chessboard on arus_forearm_simple",
                                  "reprojection_rms_px": v.reprojection_px}
    elif args.poses is None:
        v = simulate_handeye_views(args.simulate, pixel_noise=args.pixel_noise, seed=args.seed)
        Rg, tg, Rt, tt, T_true = v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam, v.T_flange_camera
        source = {"simulated_views": args.simulate, "pixel_noise_px": args.pixel_noise,
                                  "seed": args.seed, "reprojection_rms_px": v.reprojection_px}
    else:
        d = _npz(args.poses, "poses", ("R_gripper2base", "t_gripper2base", "R_target2cam", "t_target2cam"))
        Rg, Rt = d["R_gripper2base"], d["R_target2cam"]
        tg, tt = d["t_gripper2base"] * scale, d["t_target2cam"] * scale
        T_true = None
        if "T_true" in d:
            T_true = np.array(d["T_true"], dtype=np.float64)
            T_true[:3, 3] *= scale
        source = {"poses": str(args.poses), "units": args.units}
    rows = compare_hand_eye_methods(Rg, tg, Rt, tt, T_true, methods=args.methods)
    print(hand_eye_table(rows))
    if args.out:
        doc = {"tool": "rus_gym.pipeline handeye", "inputs": source, "units": "m, deg, mm as named",
               "rows": [{**r.row(), "T_flange_camera": r.T_flange_camera.tolist()} for r in rows]}
        write_atomic(args.out, json.dumps(doc, indent=1))
        print(f"wrote {args.out}")
    return 0


def _us_calib(args: argparse.Namespace) -> int:
    from rus_gym.pipeline.arus import calibrate_us, rotation_error_deg, simulate_sphere_frames, sphere_centres

    truth = None
    pixel_mm: float | None
    if args.frames is None:
        sf = simulate_sphere_frames(args.simulate, seed=args.seed, elevation_sd=args.elevation_mm * 1e-3,
                                    robot_noise_mm=args.robot_noise_mm)
        frames, poses, pixel_mm = sf.frames, sf.T_base_flange, sf.pixel_mm
        truth = sf
        source: dict[str, Any] = {"simulated_frames": args.simulate, "seed": args.seed,
                                  "elevation_sd_mm": args.elevation_mm, "robot_noise_mm": args.robot_noise_mm}
    else:
        d = _npz(args.frames, "frames", ("frames", "T_base_flange"))
        frames, poses = d["frames"], d["T_base_flange"]
        pixel_mm = float(d["pixel_mm"]) if "pixel_mm" in d else None
        source = {"frames": str(args.frames)}
    if args.pixel_mm is not None:
        pixel_mm = args.pixel_mm
    if pixel_mm is None and not args.estimate_scale:
        raise ValueError("pixel_mm is unknown: pass --pixel-mm, store pixel_mm in the .npz or use --estimate-scale")
    centres, radii = sphere_centres(frames, method=args.detector)
    cal = calibrate_us(poses, centres, pixel_mm, estimate_scale=args.estimate_scale,
                       sphere_position=args.sphere_position, loss=args.loss)
    print(f"{cal.n_frames} of {len(frames)} frames with a sphere; residual RMSE {cal.rmse_mm:.3f} mm, "
          f"sd {cal.sd_mm:.3f} mm (ARUS: 2.75 mm, sd 1.04 mm); pixel {cal.pixel_mm[0]:.4f} × "
          f"{cal.pixel_mm[1]:.4f} mm")
    doc: dict[str, Any] = {"tool": "rus_gym.pipeline us-calib", "inputs": source, "units": "m (mm where named)",
                           "T_ee_image": cal.T_ee_image.tolist(), "pixel_mm": list(cal.pixel_mm),
                           "T_s": cal.T_s.tolist(), "sphere_position": cal.sphere_position.tolist(),
                           "rmse_mm": cal.rmse_mm, "sd_mm": cal.sd_mm, "n_frames": cal.n_frames,
                           "residuals_mm": cal.residuals_mm.tolist()}
    if truth is not None:
        X = truth.T_flange_image
        doc["truth"] = {"rotation_error_deg": rotation_error_deg(cal.T_ee_image[:3, :3], X[:3, :3]),
                        "translation_error_mm": float(np.linalg.norm(cal.T_ee_image[:3, 3] - X[:3, 3]) * 1e3),
                        "sphere_error_mm": float(np.linalg.norm(cal.sphere_position - truth.sphere_position) * 1e3)}
        print(f"against the truth: {doc['truth']['rotation_error_deg']:.3f} deg, "
              f"{doc['truth']['translation_error_mm']:.3f} mm, sphere {doc['truth']['sphere_error_mm']:.3f} mm")
    write_atomic(args.out, json.dumps(doc, indent=1))
    print(f"wrote {args.out}")
    return 0


def _arus_plan(args: argparse.Namespace) -> int:
    from rus_gym.pipeline.arus import arus_roi, arus_trajectory
    from rus_gym.pipeline.cli import load_cloud

    pts = load_cloud(args.cloud, args.cloud_units)
    fid = None if args.fiducials is None else load_array(args.fiducials, "fiducials")
    T = None if args.T_base_cloud is None else load_array(args.T_base_cloud, "T-base-cloud")
    roi = arus_roi(pts, fid, T_base_cloud=T, voxel=args.voxel_mm * 1e-3, min_height=args.min_height_mm * 1e-3,
                   viewpoint=args.viewpoint, up=args.up)
    traj = arus_trajectory(roi, args.spacing_mm * 1e-3, end_margin=args.end_margin_mm * 1e-3)
    out = Path(args.out)
    if out.suffix.lower() == ".npy":
        buf = io.BytesIO()
        np.save(buf, traj)
        write_atomic(out, buf.getvalue())
    else:
        s = io.StringIO()
        s.write("# ARUS trajectory (rus_gym.pipeline arus-plan): x, y, z in m; quaternion qx, qy, qz, qw\n")
        np.savetxt(s, traj, delimiter=",", fmt="%.9f", header="x,y,z,qx,qy,qz,qw", comments="")
        write_atomic(out, s.getvalue())
    print(f"wrote {args.out}: {len(traj)} poses, {args.spacing_mm:g} mm apart, over {len(roi.points)} ROI points")
    return 0


def add_arus_commands(sub: Any) -> None:
    """Register ``handeye``, ``us-calib`` and ``arus-plan`` on an ``argparse`` sub-parser set."""
    from rus_gym.pipeline.arus import HAND_EYE_METHODS, SPHERE_DETECTORS

    h = sub.add_parser("handeye", help="ARUS II-B: camera-to-flange AX = XB, every OpenCV method compared")
    h.add_argument("--poses", default=None, help=".npz with R/t_gripper2base, R/t_target2cam [, T_true]")
    h.add_argument("--simulate", type=int, default=20, help="simulated board views when --poses is absent")
    h.add_argument("--pixel-noise", type=float, default=0.2, help="corner noise of the simulation (px)")
    h.add_argument("--render", action="store_true",
                   help="render the views with the scene's eye-in-hand camera (chessboard on the simple phantom)")
    h.add_argument("--seed", type=int, default=0)
    h.add_argument("--units", default="m", choices=["m", "mm"], help="translation units of --poses")
    h.add_argument("--methods", nargs="*", default=list(HAND_EYE_METHODS), choices=list(HAND_EYE_METHODS))
    h.add_argument("--out", default=None, help="JSON to write (table rows and each method's EE T_C)")
    h.set_defaults(func=_handeye)
    u = sub.add_parser("us-calib", help="ARUS II-C: sphere-phantom ultrasound calibration (Eq. 2-4)")
    u.add_argument("frames", nargs="?", default=None, help=".npz with frames, T_base_flange [, pixel_mm]")
    u.add_argument("--simulate", type=int, default=60, help="simulated frames when FRAMES is absent")
    u.add_argument("--seed", type=int, default=0)
    u.add_argument("--elevation-mm", type=float, default=0.3, help="simulation: plane-to-centre scatter (mm)")
    u.add_argument("--robot-noise-mm", type=float, default=0.0, help="simulation: flange position noise (mm)")
    u.add_argument("--pixel-mm", type=float, default=None, help="pixel size (mm), overrides the file's")
    u.add_argument("--estimate-scale", action="store_true", help="estimate the pixel size too")
    u.add_argument("--sphere-position", type=float, nargs=3, default=None, help="known p^O (m, base frame)")
    u.add_argument("--detector", default="ransac", choices=list(SPHERE_DETECTORS))
    u.add_argument("--loss", default="linear", choices=["linear", "soft_l1", "huber", "cauchy"])
    u.add_argument("--out", required=True, help="calibration JSON to write")
    u.set_defaults(func=_us_calib)
    p = sub.add_parser("arus-plan", help="ARUS II-D: ROI and N x 7 scan trajectory of a depth cloud")
    p.add_argument("--cloud", required=True, help="depth cloud (.ply/.pcd/.xyz/.npy), camera frame")
    p.add_argument("--cloud-units", default="m", choices=["m", "mm"])
    p.add_argument("--fiducials", default=None, help="K x 3 marker positions in the cloud's frame")
    p.add_argument("--T-base-cloud", default=None, help="4 x 4 O T_EE EE T_C (.npy/.json); default identity")
    p.add_argument("--viewpoint", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                   help="a point on the camera's side of the table, cloud frame (default the origin)")
    p.add_argument("--up", type=float, nargs=3, default=None,
                   help="the table's approximate normal in the cloud's frame (e.g. 0 0 -1 for a camera looking down)")
    p.add_argument("--out", required=True, help="trajectory to write (.csv or .npy)")
    p.add_argument("--spacing-mm", type=float, default=0.5)
    p.add_argument("--voxel-mm", type=float, default=8.0)
    p.add_argument("--min-height-mm", type=float, default=10.0)
    p.add_argument("--end-margin-mm", type=float, default=10.0)
    p.set_defaults(func=_arus_plan)
