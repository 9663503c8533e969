"""Camera positioning-pose adjustment of Tang et al. 2024, section 2.2.1 (Fig. 5).

Steps: (i) keypoints left shoulder A, right shoulder B, left hip C, right hip D are detected in the
colour image and lifted to 3D with the depth image (:func:`deproject_keypoints`); (ii) a least-squares
plane is fitted through them (:func:`posture_plane`): normal ``n``, projections A′B′C′D′ and their
centre W; (iii) the camera pose (:func:`camera_target_pose`) has its origin on the normal through W at
the camera distance (670 mm in section 3.1), its Z axis along the normal (looking at W), its X axis
along A′B′ and ``Y = Z × X``; (iv) the robot moves the camera there and repeats until two consecutive
target poses differ by less than the threshold (10 mm) or 5 iterations are done (:func:`adjust_camera`).

Frames: keypoints and poses are in one reference frame ``ref`` (robot base or world); the camera frame is
the usual optical one (Z forward along the optical axis, X to the image right, Y down), so
``T_ref_camera``'s third column is the viewing direction. Choice where the paper is silent: the plane
normal is oriented towards the current camera (the body is seen from the front), so the new camera stays
on the same side of the body. The pose difference is the distance between the camera origins (the
paper's threshold is in mm); the rotation difference is reported beside it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import apply, as_transform
from rus_gym.pipeline._checks import points3, positive

__all__ = [
    "CAMERA_DISTANCE",
    "MAX_ITERATIONS",
    "POSE_THRESHOLD",
    "CameraAdjustResult",
    "PosturePlane",
    "adjust_camera",
    "camera_target_pose",
    "deproject_keypoints",
    "pose_difference",
    "posture_plane",
]

CAMERA_DISTANCE = 0.670
"""Tang 3.1: camera distance setting height, 670 mm."""
POSE_THRESHOLD = 0.010
"""Tang 3.1: predetermined camera pose difference threshold, 10 mm."""
MAX_ITERATIONS = 5
"""Tang 3.1: iteration count 5."""

KEYPOINT_NAMES = ("A", "B", "C", "D")
"""Left shoulder A, right shoulder B, left hip C, right hip D (Tang 2.2.1 i)."""


@dataclass(frozen=True)
class PosturePlane:
    """The human posture plane of Fig. 5C."""

    normal: NDArray[np.float64]
    """Unit normal ``n_i`` (oriented towards the viewer)."""
    centre: NDArray[np.float64]
    """W_i, the centre of the projected keypoints."""
    projections: NDArray[np.float64]
    """A′, B′, C′, D′ (4×3)."""
    rms: float
    """RMS distance of the keypoints from the plane (m)."""


def deproject_keypoints(
    pixels: ArrayLike,
    depth: ArrayLike,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    T_ref_camera: ArrayLike | None = None,
    window: int = 2,
) -> NDArray[np.float64]:
    """Lift keypoint pixels ``(u, v)`` (K×2, column/row) to 3D with a depth image (metres, 0 = no return).

    Pinhole model ``X = (u − cx) Z / fx``, ``Y = (v − cy) Z / fy``. ``Z`` is the median of the valid depths in
    a ``(2·window + 1)²`` patch (robust to holes at silhouette edges). Returns points in ``ref`` if
    ``T_ref_camera`` is given, else in the camera frame.
    """
    uv = np.asarray(pixels, dtype=np.float64)
    d = np.asarray(depth, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2 or not np.all(np.isfinite(uv)):
        raise ValueError(f"pixels must be a finite K×2 array of (u, v), got shape {uv.shape}")
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D image in metres, got shape {d.shape}")
    for name, v in (("fx", fx), ("fy", fy)):
        positive(name, v, unit="px")
    rows, cols = d.shape
    out = np.empty((uv.shape[0], 3))
    for k, (u, v) in enumerate(uv):
        iu, iv = round(float(u)), round(float(v))
        if not (0 <= iu < cols and 0 <= iv < rows):
            raise ValueError(f"pixels[{k}]=({u:.1f}, {v:.1f}) is outside the depth image of {cols}×{rows} px")
        patch = d[max(0, iv - window): iv + window + 1, max(0, iu - window): iu + window + 1]
        valid = patch[np.isfinite(patch) & (patch > 0)]
        if valid.size == 0:
            raise DegenerateInputError(f"keypoint {k} at ({u:.1f}, {v:.1f}) px has no valid depth around it")
        z = float(np.median(valid))
        out[k] = ((u - cx) * z / fx, (v - cy) * z / fy, z)
    return apply(as_transform(T_ref_camera, "T_ref_camera"), out) if T_ref_camera is not None else out


def posture_plane(keypoints: ArrayLike, viewpoint: ArrayLike | None = None) -> PosturePlane:
    """Tang 2.2.1 ii: least-squares plane through A, B, C, D (smallest principal axis of the centred points).

    The normal points towards ``viewpoint`` (e.g. the current camera origin) if given, else so that
    ``(B − A) × (C − A)`` and the normal agree — for a supine subject seen from above with A the left shoulder
    that is the anterior (upward) side.
    """
    k = points3(keypoints, "keypoints", 3)
    c = k.mean(axis=0)
    q = k - c
    _, s, vt = np.linalg.svd(q, full_matrices=False)
    if s.size < 2 or s[1] < 1e-6 * max(s[0], 1e-12):
        raise DegenerateInputError(
            f"keypoints are (nearly) collinear (singular values {s.tolist()}); no plane"
        )
    n = vt[-1]
    if viewpoint is not None:
        vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
        if n @ (vp - c) < 0:
            n = -n
    elif k.shape[0] >= 3 and n @ np.cross(k[1] - k[0], k[2] - k[0]) < 0:
        n = -n
    proj = k - np.outer(q @ n, n)
    rms = float(np.sqrt(np.mean((q @ n) ** 2)))
    return PosturePlane(normal=n, centre=proj.mean(axis=0), projections=proj, rms=rms)


def camera_target_pose(
    keypoints: ArrayLike, distance: float = CAMERA_DISTANCE, viewpoint: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Tang 2.2.1 iii: ``T_ref_camera`` at ``W + distance · n`` looking along ``−n`` at W, X along A′B′."""
    dist = positive("distance", distance)
    plane = posture_plane(keypoints, viewpoint)
    n = plane.normal
    z = -n  # optical axis towards the body
    ab = plane.projections[1] - plane.projections[0]
    x = ab - (ab @ z) * z
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise DegenerateInputError("keypoints A and B coincide after projection; camera X axis undefined")
    x /= nx
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, z
    T[:3, 3] = plane.centre + dist * n
    return T


def pose_difference(T1: ArrayLike, T2: ArrayLike) -> tuple[float, float]:
    """(distance between origins in m, rotation angle between the orientations in rad)."""
    a = np.asarray(T1, dtype=np.float64)
    b = np.asarray(T2, dtype=np.float64)
    dt = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    R = a[:3, :3].T @ b[:3, :3]
    ang = float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    return dt, ang


@dataclass
class CameraAdjustResult:
    """Outcome of :func:`adjust_camera`."""

    T_ref_camera: NDArray[np.float64]
    """Final camera pose."""
    keypoints: NDArray[np.float64]
    """Keypoints (4×3, ref frame) detected from the final pose."""
    iterations: int
    converged: bool
    history: list[NDArray[np.float64]] = field(default_factory=list)
    """Camera poses visited, starting with the initial one."""


def adjust_camera(
    detect_keypoints: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    T_initial: ArrayLike,
    distance: float = CAMERA_DISTANCE,
    threshold: float = POSE_THRESHOLD,
    max_iterations: int = MAX_ITERATIONS,
) -> CameraAdjustResult:
    """Tang 2.2.1 iv: iterate detect → plane → target pose → move until the move is below ``threshold``.

    ``detect_keypoints(T_ref_camera)`` captures from the given camera pose and returns A, B, C, D (4×3) in
    the reference frame (the robot, camera and keypoint detector of the user's system, or the simulator's).
    After the last move the keypoints are detected once more from the final pose.
    """
    T = as_transform(T_initial, "T_initial").copy()
    positive("threshold", threshold)
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise ValueError(f"max_iterations={max_iterations!r} is not allowed; allowed: an integer >= 1")
    history = [T.copy()]
    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 - used after the loop
        kp = points3(detect_keypoints(T), "detected keypoints", 4)
        T_new = camera_target_pose(kp, distance, viewpoint=T[:3, 3])
        move, _ = pose_difference(T, T_new)
        T = T_new
        history.append(T.copy())
        if move < threshold:
            converged = True
            break
    kp = points3(detect_keypoints(T), "detected keypoints", 4)
    return CameraAdjustResult(
        T_ref_camera=T, keypoints=kp, iterations=it, converged=converged, history=history
    )
