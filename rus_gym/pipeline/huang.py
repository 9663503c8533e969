"""Huang et al.'s planning of a skin-inspired 3-D sweep (001_42faa4cbf2bf5233.txt, section II-A to II-D), as
plain functions on images and point clouds — usable on a user's own Kinect-style RGB-D data.

1. **Depth → points** (Eq. 1): ``x_k = (x_d − 320)·z_d / f``, ``y_k = (y_d − 240)·z_d / f``, ``z_k = z_d`` with the
   Kinect's ``f = 525`` px and the image centre (320, 240) (:func:`kinect_deproject`).
2. **Camera → robot** (Eq. 6): ``P_R = ᴿT_K · (r_x x_K, r_y y_K, r_z z_K, 1)ᵀ`` — the calibration's per-axis
   scale factors (Table I: 0.9896, 1.0015, −0.9929) absorb that a millimetre of the camera is not one of the
   robot (:func:`kinect_to_robot`); the probe's centre point in the gripper frame is ``ᶜᴾV_G`` (Table I) and a
   tip in the robot frame is ``gripperV_R + ᴿE_G · ᵀV_G`` (Eq. 5, :func:`tip_in_robot`). :data:`TABLE_I`
   holds the paper's calibration.
3. **Scan range** by the experience rule *Red > Green > Blue* on the colour image (:func:`skin_mask`).
4. **Single sweep** (II-C, :func:`sweep_line`): with ``L`` the range's extent along the image y axis and ``w``
   the probe width (pixels), the path runs along x on the row at ``0.5 L`` when ``L < 2w`` (the midline) and
   at ``α L`` otherwise, with ``w/L < α < (L − w)/L`` (default α = 0.5); the path is shortened at both ends
   (by half the probe width by default) to keep off the range's edge. :func:`drawn_line` is the alternative of
   a line the user draws on the colour image.
5. **Probe poses from triangle normals** (II-D, :func:`sweep_poses`): at each scan point three surface points
   around it (the cloud points within ``radius`` closest in azimuth to 0°, 120°, 240°) form a triangle whose
   normal ``n`` (oriented up) gives ``V_p = −n``, the beam direction into the tissue; ``V_e``, along the
   emission plane's midline (the array), is the path's normal in the robot's X–Y plane, made orthogonal to
   ``V_p`` — so the image plane stands across the sweep. In the suite's probe frame ``z = V_p``, ``x = V_e``.
   ``(U, V, W)`` of each pose by :func:`rus_gym.geometry.uvw_from_matrix` (the paper's Euler convention).

6. **The Sonix RP frame** (III-A): the L9-4/38 at 40 mm imaging depth gives B-scans of 488 × 356 pixels
   (:data:`SONIX_FRAME`, columns × rows) with Table I's scale factors ``s_x = 0.0121``, ``s_y = 0.0113`` per
   pixel. Read as mm these would make the image 5.9 mm × 4.0 mm, impossible for a 38 mm array imaging 40 mm
   deep; read as cm they give 59 mm × 40.2 mm — the 40 mm depth exactly, and a field wider than the array with
   dark margins — so :data:`SONIX_SPACING` takes them as cm. The array's centre is taken at the middle column
   (the paper's centre pixel "(1, 320)" does not fit a 488-column image). :func:`sonix_resample` puts a
   simulator frame (square pixels, probe frame) on that grid.

Units: metres (the paper's mm at the edges only). Choices where the paper is silent are named in each
function's docstring.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import as_transform, matrix_from_uvw, transform, uvw_from_matrix
from rus_gym.pipeline._checks import points3, positive

__all__ = [
    "KINECT_CENTRE",
    "KINECT_F",
    "SONIX_FRAME",
    "SONIX_SPACING",
    "TABLE_I",
    "HuangCalibration",
    "SweepLine",
    "SweepPoses",
    "drawn_line",
    "kinect_deproject",
    "kinect_to_robot",
    "skin_mask",
    "sonix_T_probe_image",
    "sonix_resample",
    "sweep_line",
    "sweep_poses",
    "tip_in_robot",
    "triangle_normal",
]

FloatArray = NDArray[np.float64]

SONIX_FRAME = (488, 356)
"""Columns × rows of the Sonix RP's scan-converted B-scan (III-A)."""
SONIX_SPACING = (0.0121e-2, 0.0113e-2)
"""``(s_x, s_y)``, m per pixel along the columns and the rows (Table I, read as cm: module docstring)."""

KINECT_F = 525.0
"""Focal length of the Kinect's infrared camera, px (Eq. 1)."""
KINECT_CENTRE = (320.0, 240.0)
"""The colour image's origin for Eq. 1, px (column, row)."""


def _pose6(x: float, y: float, z: float, a: float, b: float, c: float) -> FloatArray:
    """A pose ``(x, y, z, α, β, γ)`` of Table I: rotations about the fixed X, Y, Z axes by α, β, γ in that
    order (the paper's U, V, W convention with W = α, V = β, U = γ; the paper does not spell it out)."""
    return transform(matrix_from_uvw(c, b, a), [x, y, z])


@dataclass(frozen=True)
class HuangCalibration:
    """The calibration chain of Table I (lengths in m, angles in rad)."""

    cp_gripper: tuple[float, float, float] = (-0.05819, -0.00223, 0.04778)
    """``ᶜᴾV_G``: the centre point of the probe's emission plane in the gripper frame."""
    pixel_spacing: tuple[float, float] = (0.000121, 0.000113)
    """``s_x, s_y`` of the B-scan (Eq. 4), m/pixel. Table I prints 0.0121 and 0.0113 "mm/pixel"; the values are
    read as tenths of a millimetre, which makes the 356 image rows span the probe's 40 mm depth."""
    T_gripper_image: tuple[float, ...] = (-0.078196, -0.004207, 0.046417, -1.5030, -1.5074, -3.0899)
    """``ᴳT_p`` (first spatial calibration) as ``(x, y, z, α, β, γ)``."""
    scale: tuple[float, float, float] = (0.9896, 1.0015, -0.9929)
    """``r_x, r_y, r_z`` of Eq. 6."""
    T_robot_kinect: tuple[float, ...] = (-0.11531, 0.43711, -0.90194, 0.0113, 0.0, -0.0678)
    """``ᴿT_K`` (second spatial calibration) as ``(x, y, z, α, β, γ)``."""

    def T_R_K(self) -> FloatArray:
        return _pose6(*self.T_robot_kinect)

    def T_G_B(self) -> FloatArray:
        return _pose6(*self.T_gripper_image)


TABLE_I = HuangCalibration()
"""The paper's calibration (Table I)."""


def kinect_deproject(
    depth: ArrayLike,
    rgb: ArrayLike | None = None,
    f: float = KINECT_F,
    centre: tuple[float, float] = KINECT_CENTRE,
) -> tuple[FloatArray, NDArray[np.uint8] | None, NDArray[np.int64]]:
    """Eq. 1 for every pixel with a valid depth (finite, > 0): camera-frame points (N×3, the depth's unit),
    their colours (N×3 uint8, when ``rgb`` is given) and pixels (N×2, column and row)."""
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be a 2-D image, got shape {d.shape}")
    positive("f", f, unit="px")
    rows, cols = np.nonzero(np.isfinite(d) & (d > 0))
    if rows.size == 0:
        raise DegenerateInputError("depth has no valid pixel (all zero, negative or NaN); nothing to deproject")
    z = d[rows, cols]
    pts = np.stack([(cols - centre[0]) * z / f, (rows - centre[1]) * z / f, z], axis=1)
    colours = None
    if rgb is not None:
        c = np.asarray(rgb)
        if c.shape != (*d.shape, 3):
            raise ValueError(f"rgb must have shape {(*d.shape, 3)} (the depth image's, 3 channels), got {c.shape}")
        colours = np.ascontiguousarray(c[rows, cols], dtype=np.uint8)
    return pts, colours, np.stack([cols, rows], axis=1).astype(np.int64)


def kinect_to_robot(points_K: ArrayLike, T_R_K: ArrayLike | None = None,
                    scale: ArrayLike = TABLE_I.scale) -> FloatArray:
    """Eq. 6: camera points (N×3) to the robot base frame through ``ᴿT_K`` (default: Table I's) and the
    per-axis scale factors ``(r_x, r_y, r_z)``."""
    p = points3(points_K, "points_K")
    T = TABLE_I.T_R_K() if T_R_K is None else as_transform(T_R_K, "T_R_K")
    r = np.asarray(scale, dtype=np.float64).reshape(3)
    q = p * r
    return q @ T[:3, :3].T + T[:3, 3]


def tip_in_robot(gripper_position: ArrayLike, R_gripper: ArrayLike, tip_gripper: ArrayLike) -> FloatArray:
    """Eq. 5: ``ᵀV_R = gripperV_R + ᴿE_G · ᵀV_G`` — a tool point given in the gripper frame, in the robot frame."""
    g = np.asarray(gripper_position, dtype=np.float64).reshape(3)
    R = np.asarray(R_gripper, dtype=np.float64).reshape(3, 3)
    return g + R @ np.asarray(tip_gripper, dtype=np.float64).reshape(3)


def skin_mask(rgb: ArrayLike, depth: ArrayLike | None = None) -> NDArray[np.bool_]:
    """The scan range by the experience rule: pixels with Red > Green > Blue (and a valid depth, if given)."""
    c = np.asarray(rgb)
    if c.ndim != 3 or c.shape[2] != 3:
        raise ValueError(f"rgb must be an H×W×3 colour image, got shape {c.shape}")
    r, g, b = (c[..., k].astype(np.int32) for k in range(3))
    mask = (r > g) & (g > b)
    if depth is not None:
        d = np.asarray(depth, dtype=np.float64)
        if d.shape != mask.shape:
            raise ValueError(f"depth shape {d.shape} does not match the colour image's {mask.shape}")
        mask &= np.isfinite(d) & (d > 0)
    return mask


@dataclass(frozen=True)
class SweepLine:
    """A single-sweep scan path in the colour image."""

    pixels: NDArray[np.int64]
    """M×2 (column, row) pixels of the path, in scan order."""
    rule: str
    """``"midline"`` (L < 2w), ``"alpha"`` (L ≥ 2w) or ``"drawn"``."""
    row: float = float("nan")
    length_px: float = float("nan")
    """L, the scan range's extent along y."""


def sweep_line(mask: ArrayLike, probe_width_px: float, alpha: float = 0.5,
               shorten_px: float | None = None) -> SweepLine:
    """Huang II-C single-sweep rule on a scan-range mask (see the module docstring).

    ``shorten_px``: pixels dropped at each end of the path (default: half the probe width; the paper shortens
    "in two sides" without a number). The path follows the mask's longest run of pixels on the chosen row.
    Raises for an empty range, an α outside ``(w/L, (L − w)/L)`` and a path shorter than one pixel.
    """
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"mask must be a 2-D image, got shape {m.shape}")
    w = positive("probe_width_px", probe_width_px, unit="px")
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size == 0:
        raise DegenerateInputError("the scan range is empty: no pixel satisfies the mask (R > G > B)")
    y0, y1 = float(rows[0]), float(rows[-1])
    L = y1 - y0 + 1.0
    if 2 * w > L:
        rule, row = "midline", y0 + 0.5 * L
    else:
        lo, hi = w / L, (L - w) / L
        if not (lo < alpha < hi):
            raise ValueError(f"alpha={alpha!r} is out of range; allowed: {lo:.3f} < alpha < {hi:.3f} (w/L, (L-w)/L)")
        rule, row = "alpha", y0 + alpha * L
    r = int(np.clip(np.floor(row), y0, y1))  # the pixel row holding y0 + αL (pixel edges at integers)
    line = m[r]
    # the longest run of range pixels on that row
    edges = np.diff(np.concatenate([[0], line.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    if starts.size == 0:
        raise DegenerateInputError(f"row {r} of the scan range holds no pixel")
    k = int(np.argmax(ends - starts))
    cut = 0.5 * w if shorten_px is None else float(shorten_px)
    a, b = int(np.ceil(starts[k] + cut)), int(np.floor(ends[k] - 1 - cut))
    if b < a:
        raise DegenerateInputError(
            f"the sweep on row {r} is {ends[k] - starts[k]} px long; shortened by {cut:g} px at each end nothing is "
            "left (allowed: a range wider than the probe)"
        )
    cols = np.arange(a, b + 1)
    return SweepLine(np.stack([cols, np.full(cols.size, r)], axis=1).astype(np.int64), rule, float(r), L)


def drawn_line(start: ArrayLike, end: ArrayLike) -> SweepLine:
    """The user's alternative: the pixels of a straight line drawn on the colour image from ``start`` to ``end``
    (column, row), one per step along the longer axis."""
    p0 = np.asarray(start, dtype=np.float64).reshape(2)
    p1 = np.asarray(end, dtype=np.float64).reshape(2)
    if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(p1))):
        raise ValueError("start and end must be finite (column, row) pixels")
    n = int(np.ceil(np.abs(p1 - p0).max())) + 1
    if n < 2:
        raise DegenerateInputError("the drawn line has no length: start and end are the same pixel")
    t = np.linspace(0.0, 1.0, n)[:, None]
    every = np.rint(p0 + t * (p1 - p0)).astype(np.int64)
    _, first = np.unique(every, axis=0, return_index=True)
    return SweepLine(every[np.sort(first)], "drawn")


def triangle_normal(cloud: ArrayLike, point: ArrayLike, radius: float = 0.005, up: ArrayLike = (0, 0, 1),
                    tree: cKDTree | None = None) -> FloatArray:
    """The surface normal at ``point`` from three cloud points around it (II-D, Fig. 6b): among the points
    within ``radius`` (in the plane normal to ``up``), those closest in azimuth to 0°, 120° and 240° and at least
    half the radius away form the triangle; the normal is oriented towards ``up``."""
    c = points3(cloud, "cloud", 3)
    p = np.asarray(point, dtype=np.float64).reshape(3)
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    positive("radius", radius)
    t = tree if tree is not None else cKDTree(c)
    idx = t.query_ball_point(p, radius)
    if len(idx) < 3:
        raise DegenerateInputError(f"only {len(idx)} cloud points within {radius * 1e3:.1f} mm of the scan point "
                                   f"{np.round(p, 4).tolist()}; allowed: at least 3 (a larger radius)")
    q = c[idx] - p
    q_flat = q - np.outer(q @ u, u)
    r = np.linalg.norm(q_flat, axis=1)
    e1 = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    az = np.arctan2(q_flat @ e2, q_flat @ e1)
    far = r >= 0.5 * radius
    if far.sum() < 3:
        far = r > 0
    chosen: list[int] = []
    for target in (0.0, 2 * np.pi / 3, 4 * np.pi / 3):
        diff = np.abs(np.angle(np.exp(1j * (az - target))))
        diff[~far] = np.inf
        for k in chosen:
            diff[k] = np.inf
        chosen.append(int(np.argmin(diff)))
    a, b, cc = c[np.array(idx)[chosen]]
    n = np.cross(b - a, cc - a)
    nn = np.linalg.norm(n)
    if nn < 1e-12:
        raise DegenerateInputError(f"the three points around {np.round(p, 4).tolist()} are collinear; no normal")
    n /= nn
    return n if n @ u >= 0 else -n


@dataclass(frozen=True)
class SweepPoses:
    """Probe poses along a sweep."""

    T_ref_probe: FloatArray
    """N×4×4: probe frame (z = V_p along the beam, x = V_e along the array) at each scan point."""
    normals: FloatArray
    """N×3 surface normals (up)."""
    uvw: FloatArray = field(repr=False)
    """N×3 ``(U, V, W)`` angles of each pose (rad)."""


def sweep_poses(path: ArrayLike, cloud: ArrayLike, radius: float = 0.005, up: ArrayLike = (0, 0, 1)
                ) -> SweepPoses:
    """Poses at the scan points ``path`` (N×3, robot frame, in scan order) on the surface ``cloud`` (II-D)."""
    P = points3(path, "path", 2)
    c = points3(cloud, "cloud", 3)
    u = np.asarray(up, dtype=np.float64).reshape(3)
    u = u / np.linalg.norm(u)
    tree = cKDTree(c)
    tangent = np.gradient(P, axis=0)
    T = np.empty((len(P), 4, 4))
    normals = np.empty((len(P), 3))
    uvw = np.empty((len(P), 3))
    for k, p in enumerate(P):
        n = triangle_normal(c, p, radius, u, tree)
        z = -n  # V_p: into the tissue
        t = tangent[k] - (tangent[k] @ u) * u
        if np.linalg.norm(t) < 1e-12:
            raise DegenerateInputError(f"path points {k} and its neighbours coincide; no sweep direction")
        e = np.cross(u, t)  # the path's normal in the X-Y plane
        x = e - (e @ z) * z
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z], axis=1)
        T[k] = transform(R, p)
        normals[k] = n
        uvw[k] = uvw_from_matrix(R)
    return SweepPoses(T, normals, uvw)


def sonix_T_probe_image() -> FloatArray:
    """Pose of the Sonix frame's image frame in the probe frame (probe x along the array, z the beam): pixel
    ``(u, v)`` at ``x = (u − (W − 1)/2)·s_x``, ``z = (v + ½)·s_y`` (row 0 at the face), image z = −probe y."""
    sx, sy = SONIX_SPACING
    T = np.eye(4)
    T[:3, :3] = np.stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], axis=1)
    T[:3, 3] = [-0.5 * (SONIX_FRAME[0] - 1) * sx, 0.0, 0.5 * sy]
    return T


def sonix_resample(images: ArrayLike, x_left: float, z_top: float, pixel: float,
                   valid: ArrayLike | None = None) -> NDArray[np.float32]:
    """Frames (``N×H×W``, square ``pixel``; column ``c`` at probe ``x = x_left + (c + ½)·pixel``, row ``r`` at
    ``z = z_top + (r + ½)·pixel`` — :meth:`~rus_gym.ultrasound.probes.ProbeGeometry.image_extent`) resampled
    bilinearly onto the Sonix grid (``N × 356 × 488``, :func:`sonix_T_probe_image`), float32, NaN where there is
    no data: outside the source image and next to the source pixels that ``valid`` (``N×H×W`` or ``H×W`` bool)
    marks False (e.g. outside the field of view or on uncoupled scanlines)."""
    import cv2

    src = np.asarray(images)
    if src.ndim != 3:
        raise ValueError(f"images must be an N×H×W stack, got shape {src.shape}")
    positive("pixel", pixel, unit="m")
    w, h = SONIX_FRAME
    sx, sy = SONIX_SPACING
    u = (np.arange(w) - 0.5 * (w - 1)) * sx
    v = (np.arange(h) + 0.5) * sy
    map_x = np.broadcast_to(((u - x_left) / pixel - 0.5)[None, :], (h, w)).astype(np.float32)
    map_y = np.broadcast_to(((v - z_top) / pixel - 0.5)[:, None], (h, w)).astype(np.float32)
    ok = None if valid is None else np.broadcast_to(np.asarray(valid, dtype=bool), src.shape)
    out = np.empty((src.shape[0], h, w), np.float32)
    for k in range(src.shape[0]):
        img = src[k].astype(np.float32)
        if ok is not None:
            img = np.where(ok[k], img, np.float32(np.nan))
        out[k] = cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=float("nan"))
    return out
