"""ARUS's scan trajectory in the env's scene (003_5c615332ef8e7054.txt, section II-D), cached per subject, and the
surface poses of the visual servo's re-scan segments.

The trajectory is :func:`rus_gym.pipeline.arus.plan_from_scene`: one RGB-D capture from the eye-in-hand camera
above the target, the RANSAC table plane, the points 1 cm above it inside the four fiducials, 8 mm voxels, the
surface mesh and the ``N × 7`` trajectory 0.5 mm apart with the probe normal to the surface and the array
across the target. The markers the paper's operator picks in a GUI are the target's centreline, shortened by
:data:`END_MARGIN` at each end (a subject's forearm from the elbow toward the wrist, 20 cm on subject 1100; a
phantom along its length, 17.5 cm; the paper's in-vivo reconstruction is 189.7 mm long). Depth noise comes from a
generator seeded by the subject id, so the plan is deterministic per subject.

The plan is cached (:func:`rus_gym.envs.plans.cached_paths`) under a key of :data:`PLAN_VERSION` and the plan's
inputs: the body's height map and keypoints, the body pose, the robot and the settings.

:func:`surface_poses` builds probe poses on the skin at given body-frame points with one array direction — what
the local and global visual servos' re-scan segments are made of.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import DegenerateInputError

__all__ = ["END_MARGIN", "PLAN_VERSION", "SPACING", "cached_trajectory", "plan_key", "surface_poses"]

PLAN_VERSION = "arus-plan-2"
"""Bump with any change of the planner that changes its output."""
SPACING = 0.0005
"""ARUS II-D: poses 0.5 mm apart."""
END_MARGIN = 0.03
"""The centreline's ends left out (m): wrist and elbow regions without the extensors; the phantoms' end walls."""
NORMAL_SMOOTH = 0.01
"""Moving-average window of the surface normals of :func:`surface_poses` (m)."""


def plan_key(scene: Any, spacing: float = SPACING) -> str:
    """The cache key: :data:`PLAN_VERSION` and the plan's inputs (height map, keypoints, body pose, robot,
    settings)."""
    hm = scene.heightmap
    h = hashlib.sha256(np.ascontiguousarray(hm.z, dtype=np.float64).tobytes()).hexdigest()
    kp = scene.keypoints
    payload = {
        "version": PLAN_VERSION,
        "heightmap": [h, hm.x0, hm.y0, hm.dx, hm.dy],
        "keypoints": None if kp is None else np.round(np.nan_to_num(kp, nan=1e9), 9).tolist(),
        "T_world_body": np.round(scene.T_world_body, 9).tolist(),
        "robot": scene.robot.name,
        "camera": scene.camera,
        "settings": [spacing, END_MARGIN],
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


def cached_trajectory(subject_id: int, scene: Any, spacing: float = SPACING) -> NDArray[np.float64]:
    """The subject's ARUS trajectory as ``N × 4 × 4`` world poses, planned once and cached (memory and disk).
    The scene is left reset at its home pose after planning."""
    from rus_gym.envs.plans import cached_paths
    from rus_gym.pipeline.arus import plan_from_scene, trajectory_transforms

    def plan() -> list[NDArray[np.float64]]:
        rng = np.random.default_rng([abs(int(subject_id)), 17])
        return [plan_from_scene(scene, rng=rng, spacing=spacing, end_margin=END_MARGIN)]

    return trajectory_transforms(cached_paths("arus", subject_id, plan_key(scene, spacing), plan)[0])


def surface_poses(surface: Any, xy: ArrayLike, x_axis: ArrayLike, T_world_body: ArrayLike,
                  spacing: float = SPACING) -> NDArray[np.float64]:
    """World probe poses (N×4×4) on the skin at body-frame points ``xy`` (K×2, a polyline resampled every
    ``spacing``): beam along the inward surface normal (smoothed over :data:`NORMAL_SMOOTH`), array along
    ``x_axis`` (body frame) projected normal to the beam.

    ``surface(x, y) -> (points, normals)``: the skin in the body frame (:meth:`Scene.skin_surface`)."""
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2 or not np.all(np.isfinite(p)):
        raise DegenerateInputError(f"xy has {len(p)} points; allowed: a finite polyline of at least 2 points")
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if cum[-1] < spacing:
        raise DegenerateInputError(f"xy is {cum[-1] * 1e3:.2f} mm long; allowed: at least {spacing * 1e3} mm")
    t = np.arange(0.0, cum[-1] + 1e-12, spacing)
    q = np.stack([np.interp(t, cum, p[:, 0]), np.interp(t, cum, p[:, 1])], axis=1)
    pts, normals = surface(q[:, 0], q[:, 1])
    pts, normals = np.asarray(pts, np.float64), np.array(normals, np.float64)
    k = max(round(NORMAL_SMOOTH / spacing), 1)
    if len(q) > k:
        pad = np.concatenate([np.repeat(normals[:1], k // 2, 0), normals, np.repeat(normals[-1:], k - 1 - k // 2, 0)])
        c = np.cumsum(np.concatenate([np.zeros((1, 3)), pad]), axis=0)
        normals = (c[k:] - c[:-k]) / k
    z = -normals / np.linalg.norm(normals, axis=1, keepdims=True)
    xa = np.asarray(x_axis, dtype=np.float64)
    x = xa[None, :] - np.sum(z * xa, axis=1, keepdims=True) * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    Tw = np.asarray(T_world_body, np.float64)
    out = np.zeros((len(q), 4, 4))
    out[:, :3, :3] = np.einsum("ij,njk->nik", Tw[:3, :3], np.stack([x, y, z], axis=2))
    out[:, :3, 3] = pts @ Tw[:3, :3].T + Tw[:3, 3]
    out[:, 3, 3] = 1.0
    return out
