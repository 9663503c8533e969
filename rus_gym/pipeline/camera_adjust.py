"""Camera positioning-pose adjustment of Tang et al. 2024, section 2.2.1 (Fig. 5).

Steps: (i) keypoints left shoulder A, right shoulder B, left hip C, right hip D are detected in the
colour image and lifted to 3D with the depth image (:func:`deproject_keypoints`); (ii) a least-squares
plane is fitted through them (:func:`posture_plane`): normal ``n``, projections A′B′C′D′ and their
centre W; (iii) the camera pose (:func:`camera_target_pose`) has its origin on the normal through W at
the camera distance (670 mm in section 3.1), its Z axis along the normal (looking at W), its X axis
along A′B′ and ``Y = Z × X``; (iv) the robot moves the camera there and repeats until two consecutive
target poses differ by less than the threshold (10 mm) or 5 iterations are done (:func:`adjust_camera`).

Finding the body (the part of the iteration the paper leaves implicit): step (i) needs all four keypoints. When
a detection misses some of them — outside the image, or below the detector's confidence — the adjustment
looks for a view that sees them before it goes on (:func:`find_keypoint_view`):

1. *completion*: with three of the four seen, the fourth is estimated by completing the parallelogram
   A–B–D–C (shoulder and hip lines are near-parallel, so ``A ≈ B + C − D`` and so on) and Tang's target pose
   is computed from the completed set — it centres the camera on the torso, which brings the missing
   keypoint into view in one move;
2. *search*: otherwise (or if that view still misses one) the camera is translated in its own image plane,
   keeping its orientation and its distance to the body (the paper's 670 mm working distance), on rings of
   ``search_step`` up to ``search_radius`` in eight directions each, nearest first; a pose the robot cannot
   reach (``is_reachable``) is skipped;
3. only when no reachable pose of the search sees all four does it raise :class:`KeypointsNotSeenError`,
   naming the missing keypoints and the poses tried.

A body whose keypoints are all seen at every pose takes exactly the paper's iteration: the same detections,
in the same order, as without the search.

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

from rus_gym.errors import DegenerateInputError, RusGymError
from rus_gym.geometry import apply, as_transform
from rus_gym.pipeline._checks import points3, positive

__all__ = [
    "CAMERA_DISTANCE",
    "MAX_ITERATIONS",
    "POSE_THRESHOLD",
    "CameraAdjustResult",
    "KeypointsNotSeenError",
    "PosturePlane",
    "adjust_camera",
    "camera_target_pose",
    "complete_keypoints",
    "deproject_keypoints",
    "find_keypoint_view",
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
KEYPOINT_LABELS = ("A (left shoulder)", "B (right shoulder)", "C (left hip)", "D (right hip)")
SEARCH_STEP = 0.05
"""Ring spacing of the view search (m): a tenth of the Azure Kinect's ~0.55 m horizontal field at 670 mm."""
SEARCH_RADIUS = 0.25
"""Largest camera offset of the view search (m): half the torso's width, beyond it the body leaves the view."""
SEARCH_DIRECTIONS = 8
"""Directions per search ring."""


class KeypointsNotSeenError(RusGymError, ValueError):
    """No reachable camera pose of the adjustment's search sees all four keypoints A, B, C, D."""

    def __init__(self, missing: list[int], poses_tried: list[NDArray[np.float64]], n_unreachable: int = 0,
                 subject: int | str | None = None):
        self.missing = list(missing)
        self.poses_tried = [np.asarray(T, dtype=np.float64) for T in poses_tried]
        self.n_unreachable = int(n_unreachable)
        self.subject = subject
        super().__init__(self._message())

    def _message(self) -> str:
        names = ", ".join(KEYPOINT_LABELS[i] for i in self.missing)
        who = f"subject {self.subject}: " if self.subject is not None else ""
        origins = np.array([T[:3, 3] for T in self.poses_tried]) if self.poses_tried else np.zeros((0, 3))
        span = ""
        if len(origins):
            lo, hi = origins.min(axis=0), origins.max(axis=0)
            span = (" with camera origins in x [{:.0f}, {:.0f}], y [{:.0f}, {:.0f}], z [{:.0f}, {:.0f}] mm"
                    .format(*(1e3 * np.stack([lo, hi], axis=1)).ravel()))
        return (f"{who}keypoint(s) {names} not seen from any of the {len(self.poses_tried)} camera poses tried"
                f"{span} ({self.n_unreachable} more out of the robot's reach); allowed: a body whose shoulders "
                f"and hips a reachable camera pose within {SEARCH_RADIUS * 1e3:.0f} mm of the start can see")

    def with_subject(self, subject: int | str) -> KeypointsNotSeenError:
        """The same error, naming ``subject``."""
        return KeypointsNotSeenError(self.missing, self.poses_tried, self.n_unreachable, subject)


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
    """Camera poses visited, starting with the initial one (views found by the search included)."""
    search_poses: list[NDArray[np.float64]] = field(default_factory=list)
    """Poses the view search tried because a detection missed keypoints (empty when none did)."""


def _detected(detect_keypoints: Callable[[NDArray[np.float64]], ArrayLike], T: NDArray[np.float64]
              ) -> NDArray[np.float64]:
    """``detect_keypoints(T)`` as a 4×3 array (NaN rows: keypoints not seen)."""
    kp = np.asarray(detect_keypoints(T), dtype=np.float64)
    if kp.shape != (4, 3):
        raise ValueError(
            f"detected keypoints must be a 4×3 array of A, B, C, D (NaN rows for keypoints not seen), "
            f"got shape {kp.shape}"
        )
    return kp


def _missing(kp: NDArray[np.float64]) -> list[int]:
    return [int(i) for i in np.flatnonzero(~np.all(np.isfinite(kp), axis=1))]


# parallelogram A–B–D–C: A − B = C − D, so each corner is the sum of its two neighbours minus the opposite one
_COMPLETION = {0: (1, 2, 3), 1: (0, 3, 2), 2: (0, 3, 1), 3: (1, 2, 0)}


def complete_keypoints(keypoints: ArrayLike) -> NDArray[np.float64]:
    """A, B, C, D with one missing (NaN) row estimated from the other three (parallelogram A–B–D–C)."""
    kp = np.array(keypoints, dtype=np.float64)
    missing = _missing(kp)
    if len(missing) != 1:
        raise DegenerateInputError(
            f"complete_keypoints needs exactly one missing keypoint, got {len(missing)} missing; allowed: 3 seen"
        )
    m = missing[0]
    a, b, c = _COMPLETION[m]
    kp[m] = kp[a] + kp[b] - kp[c]
    return kp


def _search_offsets(step: float, radius: float) -> list[NDArray[np.float64]]:
    """Camera-plane offsets of the view search: rings of ``step`` up to ``radius``, nearest first."""
    out = []
    n_rings = int(np.floor(radius / step + 1e-9))
    for r in range(1, n_rings + 1):
        for k in range(SEARCH_DIRECTIONS):
            ang = 2.0 * np.pi * k / SEARCH_DIRECTIONS
            out.append(np.array([np.cos(ang), np.sin(ang), 0.0]) * r * step)
    return out


def find_keypoint_view(
    detect_keypoints: Callable[[NDArray[np.float64]], ArrayLike],
    T_start: ArrayLike,
    keypoints: ArrayLike | None = None,
    *,
    distance: float = CAMERA_DISTANCE,
    is_reachable: Callable[[NDArray[np.float64]], bool] | None = None,
    search_step: float = SEARCH_STEP,
    search_radius: float = SEARCH_RADIUS,
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[NDArray[np.float64]]]:
    """A camera pose near ``T_start`` from which all four keypoints are seen (see the module docstring).

    ``keypoints``: the detection already made at ``T_start`` (4×3, NaN rows not seen), else it is made here.
    Returns ``(T_ref_camera, keypoints, poses_tried)``; the poses tried start with ``T_start``. Raises
    :class:`KeypointsNotSeenError` when no reachable pose sees all four.
    """
    T0 = as_transform(T_start, "T_start").copy()
    step = positive("search_step", search_step)
    radius = positive("search_radius", search_radius)
    kp = _detected(detect_keypoints, T0) if keypoints is None else np.asarray(keypoints, dtype=np.float64)
    tried = [T0]
    if not _missing(kp):
        return T0, kp, tried
    first_missing = _missing(kp)
    unreachable = 0

    def reachable(T: NDArray[np.float64]) -> bool:
        nonlocal unreachable
        ok = is_reachable is None or bool(is_reachable(T))
        unreachable += not ok
        return ok

    if len(first_missing) == 1:
        try:
            T_c = camera_target_pose(complete_keypoints(kp), distance, viewpoint=T0[:3, 3])
        except DegenerateInputError:
            T_c = None
        if T_c is not None and reachable(T_c):
            kp_c = _detected(detect_keypoints, T_c)
            tried.append(T_c)
            if not _missing(kp_c):
                return T_c, kp_c, tried
    for off in _search_offsets(step, radius):
        T = T0.copy()
        T[:3, 3] = T0[:3, 3] + T0[:3, :3] @ off
        if not reachable(T):
            continue
        kp_s = _detected(detect_keypoints, T)
        tried.append(T)
        if not _missing(kp_s):
            return T, kp_s, tried
    raise KeypointsNotSeenError(first_missing, tried, unreachable)


def adjust_camera(
    detect_keypoints: Callable[[NDArray[np.float64]], ArrayLike],
    T_initial: ArrayLike,
    distance: float = CAMERA_DISTANCE,
    threshold: float = POSE_THRESHOLD,
    max_iterations: int = MAX_ITERATIONS,
    *,
    is_reachable: Callable[[NDArray[np.float64]], bool] | None = None,
    search_step: float = SEARCH_STEP,
    search_radius: float = SEARCH_RADIUS,
) -> CameraAdjustResult:
    """Tang 2.2.1 iv: iterate detect → plane → target pose → move until the move is below ``threshold``.

    ``detect_keypoints(T_ref_camera)`` captures from the given camera pose and returns A, B, C, D (4×3) in
    the reference frame (the robot, camera and keypoint detector of the user's system, or the simulator's),
    with a NaN row for a keypoint it did not see (out of view, or below its confidence). A detection that
    misses keypoints starts the view search of :func:`find_keypoint_view` from that pose (``is_reachable``,
    ``search_step``, ``search_radius`` are its arguments). After the last move the keypoints are detected
    once more from the final pose.
    """
    T = as_transform(T_initial, "T_initial").copy()
    positive("threshold", threshold)
    if not (isinstance(max_iterations, int) and max_iterations >= 1):
        raise ValueError(f"max_iterations={max_iterations!r} is not allowed; allowed: an integer >= 1")
    history = [T.copy()]
    searched: list[NDArray[np.float64]] = []

    def seen(T: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        kp = _detected(detect_keypoints, T)
        if not _missing(kp):
            return T, kp
        T_found, kp, tried = find_keypoint_view(
            detect_keypoints, T, kp, distance=distance, is_reachable=is_reachable, search_step=search_step,
            search_radius=search_radius,
        )
        searched.extend(tried[1:])
        history.append(T_found.copy())
        return T_found, kp

    converged = False
    it = 0
    for it in range(1, max_iterations + 1):  # noqa: B007 - used after the loop
        T, kp = seen(T)
        T_new = camera_target_pose(kp, distance, viewpoint=T[:3, 3])
        move, _ = pose_difference(T, T_new)
        T = T_new
        history.append(T.copy())
        if move < threshold:
            converged = True
            break
    T, kp = seen(T)
    return CameraAdjustResult(
        T_ref_camera=T, keypoints=kp, iterations=it, converged=converged, history=history,
        search_poses=searched,
    )
