"""Picture of a scan scene: ``python -m rus_gym.world --subject 0 --robot ur5 --out scene.png``.

Builds the scene of a subject, presses the probe onto the chest and renders it headless (``MUJOCO_GL=egl``)
with a transverse scan path drawn on the skin; optionally also the RGB-D camera's colour and depth images.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rus_gym.geometry import transform
from rus_gym.world.build import build_scene
from rus_gym.world.probes import PROBE_SHAPES
from rus_gym.world.robots import ROBOTS
from rus_gym.world.scene import CAMERA_MOUNTS, Scene


def _chest_path(scene: Scene, y: float, half_width: float, n: int = 40) -> np.ndarray:
    """World points of a transverse line on the skin at body y = ``y``."""
    xs = np.linspace(-half_width, half_width, n)
    pts, _ = scene.skin_surface(xs, np.full(n, y))
    T = scene.T_world_body
    return pts @ T[:3, :3].T + T[:3, 3]


def main(argv: Sequence[str] | None = None) -> int:
    """Render the picture; returns the process exit code."""
    ap = argparse.ArgumentParser(prog="python -m rus_gym.world", description=__doc__.splitlines()[0])
    ap.add_argument("--subject", type=int, default=0, help="subject id of rus_gym.anatomy (default 0)")
    ap.add_argument("--robot", choices=sorted(ROBOTS), default="ur5")
    ap.add_argument("--probe", choices=sorted(PROBE_SHAPES), default="phased")
    ap.add_argument("--camera", choices=CAMERA_MOUNTS, default="bracket")
    ap.add_argument("--width", type=int, default=800)
    ap.add_argument("--height", type=int, default=600)
    ap.add_argument("--out", type=Path, default=Path("scene.png"))
    ap.add_argument(
        "--rgbd", action="store_true", help="also write the RGB-D camera's colour and depth images"
    )
    args = ap.parse_args(argv)

    import cv2

    from rus_gym.anatomy import make_subject

    subject = make_subject(args.subject)
    scene = build_scene(
        subject.heightmap, robot=args.robot, probe=args.probe, camera=args.camera, keypoints=subject.keypoints
    )
    y = -0.2
    path = _chest_path(scene, y, 0.08)
    p, n = scene.skin_surface(0.02, y)
    T = scene.T_world_body @ transform(np.diag([1.0, -1.0, -1.0]), p - 0.003 * n)
    for _ in range(45):
        scene.set_probe_target(T)
        scene.step_control_period()
    img = scene.render_rgb(args.width, args.height, path=path)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), img[:, :, ::-1])
    print(
        f"{args.out}: subject {args.subject}, {args.robot} + {args.probe} probe, "
        f"contact force {scene.contact_force_normal():.2f} N"
    )
    if args.rgbd and args.camera != "none":
        from rus_gym.world.camera import RGBDCamera

        cam = RGBDCamera("kinect")
        depth, rgb = cam.capture(scene, None, np.random.default_rng(0))
        stem = args.out.with_suffix("")
        cv2.imwrite(f"{stem}_rgb.png", rgb[:, :, ::-1])
        d8 = np.clip(depth / max(float(depth.max()), 1e-6) * 255.0, 0, 255).astype(np.uint8)
        cv2.imwrite(f"{stem}_depth.png", d8)
        print(f"{stem}_rgb.png, {stem}_depth.png: {args.camera} camera, {cam.K.width}×{cam.K.height}")
    scene.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
