"""Tang et al. 2024's planning stage run on a simulated scene: camera adjustment → RGB-D views → plan.

This is where the pure pipeline (:mod:`rus_gym.pipeline`) meets the simulated sensors of
:mod:`rus_gym.world`: the eye-in-hand RGB-D camera and the keypoint detector stand in for the D132s camera
and HigherHRNet. Used by RusCardiac-v0 at reset (cached per subject) and by ``python -m eval.paper tang2024``.

Steps (section 2.2–2.3):

1. the camera starts above the chest at a perturbed pose and is adjusted (2.2.1): detect the keypoints
   A, B, C, D (left/right shoulder, left/right hip; COCO 5, 6, 11, 12), lift them with the depth image, fit the
   posture plane, move to ``W + 670 mm · n`` looking along ``−n`` with X along A′B′, until the move is below
   10 mm or after 5 iterations;
2. ``n_views`` RGB-D captures: one from the adjusted pose and the others from poses tilted by
   ``view_tilt`` about the camera's X axis (towards the head and the feet), for the multi-view chain of 2.2.2;
3. :func:`rus_gym.pipeline.tang.plan_cardiac` on the world-frame clouds and keypoints.

The camera is moved directly to each pose (the robot that carries it is not simulated during planning and
is parked out of view; its reachability is the world's concern). The Azure Kinect preset is used by
default: its 59° vertical field sees shoulders and hips at Tang's 670 mm, the Kinect v1's 49° does not.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rus_gym.geometry import apply, rotx, roty, rotz, transform
from rus_gym.pipeline.camera_adjust import (
    CAMERA_DISTANCE,
    CameraAdjustResult,
    adjust_camera,
    deproject_keypoints,
)
from rus_gym.pipeline.tang import CardiacPlan, PlanParams, plan_cardiac
from rus_gym.world.camera import RGBDCamera
from rus_gym.world.keypoints import KeypointDetector
from rus_gym.world.scene import Scene

TANG_KEYPOINTS = (5, 6, 11, 12)
"""COCO indices of Tang's A (left shoulder), B (right shoulder), C (left hip), D (right hip)."""


@dataclass
class SimulatedPlan:
    """The plan and what produced it."""

    plan: CardiacPlan
    adjustment: CameraAdjustResult
    T_world_views: list[NDArray[np.float64]]
    n_points: list[int]


def initial_camera_pose(scene: Scene, rng: np.random.Generator, jitter_pos: float = 0.03,
                        jitter_rot: float = np.deg2rad(5.0)) -> NDArray[np.float64]:
    """A camera above the chest centre looking down (OpenCV axes), perturbed by ``rng`` (uniform jitter)."""
    kp = apply(scene.T_world_body, scene_keypoints(scene))[list(TANG_KEYPOINTS)]
    centre = kp.mean(axis=0)
    # x of the camera along the subject's right→left shoulder line is what Tang's adjustment converges to;
    # start from the image x along the body's -x (subject's right) with z down.
    R0 = scene.T_world_body[:3, :3] @ rotx(np.pi)
    d = rng.uniform(-1.0, 1.0, 3)
    a = rng.uniform(-1.0, 1.0, 3) * jitter_rot
    R = R0 @ rotx(a[0]) @ roty(a[1]) @ rotz(a[2])
    up = scene.T_world_body[:3, 2]
    t = centre + up * (CAMERA_DISTANCE + d[2] * jitter_pos) + scene.T_world_body[:3, :2] @ (d[:2] * jitter_pos)
    return transform(R, t)


def scene_keypoints(scene: Scene) -> NDArray[np.float64]:
    """The subject's 17 COCO keypoints (body frame) the scene was built with."""
    if scene.keypoints is None:
        raise ValueError("the scene was built without keypoints; pass keypoints= to build_scene")
    return np.asarray(scene.keypoints, dtype=np.float64)


def detect_abcd(scene: Scene, camera: RGBDCamera, detector: KeypointDetector, T_world_camera: NDArray[np.float64],
                rng: np.random.Generator) -> tuple[NDArray[np.float64], NDArray[np.float32], NDArray[np.uint8]]:
    """Capture from ``T_world_camera``, detect the keypoints, lift A, B, C, D to world points (4×3)."""
    depth, rgb = camera.capture(scene, T_world_camera, rng)
    kp_world = apply(scene.T_world_body, scene_keypoints(scene))
    px, conf = detector.detect(kp_world, T_world_camera, camera.K, depth)
    sel = list(TANG_KEYPOINTS)
    if not np.all(np.isfinite(px[sel])):
        missing = [i for i in sel if not np.all(np.isfinite(px[i]))]
        raise ValueError(f"keypoints {missing} (COCO indices) are out of the camera's view at this pose")
    K = camera.K
    # shoulders sit near the silhouette, where grazing-angle dropouts leave holes: a 9×9 median patch
    pts = deproject_keypoints(px[sel], depth, K.fx, K.fy, K.cx, K.cy, T_ref_camera=T_world_camera, window=4)
    return pts, depth, rgb


def plan_on_scene(scene: Scene, rng: np.random.Generator, *, n_views: int = 3, view_tilt: float = np.deg2rad(12.0),
                  camera: RGBDCamera | None = None, params: PlanParams | None = None,
                  stride: int = 1) -> SimulatedPlan:
    """Run Tang's planning stage on ``scene`` with sensor noise from ``rng``; see the module docstring."""
    cam = camera or RGBDCamera(preset="azure_kinect")
    det = KeypointDetector(rng=rng)
    # The camera poses are commanded directly; the arm is parked out of the field of view (base joint turned
    # by 180°) — at its home pose it stands between the camera and the chest and hides part of the ROI.
    q = scene.q.copy()
    q[0] += np.pi
    scene.reset(q)
    T0 = initial_camera_pose(scene, rng)
    adj = adjust_camera(lambda T: detect_abcd(scene, cam, det, T, rng)[0], T0)
    views = []
    poses = []
    tilts = [0.0] + [view_tilt * (1 if k % 2 else -1) * ((k + 1) // 2) for k in range(1, n_views)]
    centre = adj.keypoints.mean(axis=0)
    for tilt in tilts:
        # tilt about the line through the chest centre parallel to the camera's X axis
        T = adj.T_ref_camera.copy()
        R = T[:3, :3] @ rotx(tilt)
        dist = np.linalg.norm(T[:3, 3] - centre)
        T[:3, :3] = R
        T[:3, 3] = centre - R[:, 2] * dist
        depth, rgb = cam.capture(scene, T, rng)
        _, world = cam.point_cloud(depth, rgb, T, stride=stride)
        views.append(np.asarray(world.points))
        poses.append(T)
    # Tang 3.2 scans eight paths over the ROI; d − c of the 20 mm probe alone would give 5–6 here
    plan = plan_cardiac(views, adj.keypoints, params if params is not None else PlanParams(n_paths=8))
    return SimulatedPlan(plan=plan, adjustment=adj, T_world_views=poses, n_points=[len(v) for v in views])


_PLAN_SOURCES = ("pipeline/camera_adjust.py", "pipeline/cloud.py", "pipeline/paths.py", "pipeline/poses.py",
                 "pipeline/roi.py", "pipeline/tang.py", "envs/tang_plan.py", "world/camera.py",
                 "world/keypoints.py", "world/scene.py", "world/robots.py")
_MEMO: dict[tuple[int, str], list[NDArray[np.float64]]] = {}


def _plan_key(subject_id: int) -> str:
    from rus_gym.anatomy.cache import source_hash

    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(f"tang-plan-v1:{subject_id}:{source_hash()}".encode())
    for rel in _PLAN_SOURCES:
        h.update(rel.encode())
        h.update((root / rel).read_bytes())
    return h.hexdigest()[:24]


def cached_probe_paths(subject_id: int, scene: Scene) -> list[NDArray[np.float64]]:
    """The planned probe paths (each N×4×4 ``T_world_probe``) of a subject, planned once and cached.

    Planning costs seconds and open3d's parallel RANSAC is not bit-reproducible, so the plan of a subject is
    computed once (sensor noise seeded by the subject id), kept in memory and on disk under the cache root
    (``$RUS_GYM_CACHE`` or ``~/.cache/rus_gym``, ``plans/``) with a digest, keyed by the subject and the
    sources that decide it. A damaged file is rebuilt. Every env, process and run then scans the same paths.
    """
    from rus_gym.anatomy.cache import cache_dir, load_arrays, save_arrays
    from rus_gym.errors import CorruptFileError

    key = _plan_key(subject_id)
    memo = _MEMO.get((subject_id, key))
    if memo is not None:
        return memo
    path = cache_dir() / "plans" / f"tang_{subject_id}_{key}.npz"
    try:
        arrays = load_arrays(path)
        paths = [arrays[f"path_{k}"] for k in range(len(arrays))]
    except (FileNotFoundError, CorruptFileError, KeyError):
        planned = plan_on_scene(scene, np.random.default_rng(subject_id))
        paths = [np.ascontiguousarray(p.poses.T_ref_probe) for p in planned.plan.paths]
        save_arrays(path, {f"path_{k}": P for k, P in enumerate(paths)})
    _MEMO[(subject_id, key)] = paths
    return paths
