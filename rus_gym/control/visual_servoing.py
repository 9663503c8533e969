"""ARUS local and global visual servoing (003_5c615332ef8e7054.txt, section II-G; Table I's configurations).

Plain arrays in and out, no MuJoCo: a user can run both on a real scan's segmented frames and point clouds.

**Local VS** (:class:`LocalVisualServo`). Frame ``I_k`` is judged once ``I_{k+1}`` has arrived: per segmented
class, Eq. 9 forms the pixel-wise union of the neighbours ``I_{k,union} = I_{k−1} ∪ I_{k+1}``
(:func:`frame_union`) and the average surface distance between ``I_{k,union}`` and ``I_k``
(:func:`average_surface_distance`) must stay below ``asd_tolerance``; second, the force must lie in the
tolerance ``f_dz ± 2 N = [1, 5] N``. A frame failing either is *re-queued*: its pose is scanned again once the
original trajectory is completed (:func:`rescan_intervals` turns the re-queued arc lengths into the intervals
of the re-scan), and it is left out of the reconstruction ("every acceptable frame is finally converted to point
cloud", Fig. 9).

Choices where the paper is silent, written down:

* ``asd_tolerance`` = 2 mm (about four pixels of the 12 MHz, 6 cm image): the paper labels a class
  "acceptable or not based on how low the distance is" without a number;
* a class present in ``I_k`` or its union but not in the other has an infinite distance (rejected) when the side
  holding it has at least ``min_area`` pixels (20: 4.4 mm² of the 12 MHz image); smaller classes — thin
  slivers at the edge of detection, such as a bone's top echo, which come and go from frame to frame — and
  classes in neither image are not judged; the first frame's union is ``I_{k+1}`` alone and the last frame's
  ``I_{k−1}`` alone;
* an optional ``min_confidence``: the mean segmentation confidence of the frame's segmented pixels must reach
  it (off by default — the paper's criteria are the distance and the force);
* frames of a re-scan are judged and dropped from the reconstruction like any other but not re-queued again
  (one re-scan pass, as the paper describes).

**Global VS** (:func:`reconstruction_gaps`, :func:`project_to_surface`, :func:`gap_targets`). After the
trajectory each class's point cloud is turned into a continuous surface and the two are compared: "areas with
low point densities are detected as holes". The paper meshes the cloud; we take the closed volume such a mesh
bounds — the cloud's 1 mm occupancy grid closed morphologically by a ball of ``closing_radius`` (6 mm: gaps up
to about 12 mm are bridged, wider concavities kept) — and call the voxels inside it farther than
``gap_distance`` (2 mm) from every point of the cloud the gap points. (An open3d alpha shape was tried first:
on the lattice-aligned points of B-scan pixels its Delaunay step degenerates and it takes 1.5 s per class.) The
gap points are projected along the body vertical onto the skin surface (Fig. 8's dots on the phantom surface)
and grouped into targets along the trajectory (:func:`gap_targets`), from which the env plans the new scan
segments.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.control.hybrid_force import VS_FORCE_TOLERANCE_N
from rus_gym.errors import DegenerateInputError, check_range

__all__ = [
    "ASD_TOLERANCE",
    "GAP_CLOSING_RADIUS",
    "GAP_DISTANCE",
    "VS_FORCE_TOLERANCE",
    "FrameCheck",
    "LocalVisualServo",
    "average_surface_distance",
    "class_masks",
    "frame_union",
    "gap_targets",
    "project_to_surface",
    "reconstruction_gaps",
    "rescan_intervals",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

VS_FORCE_TOLERANCE: tuple[float, float] = VS_FORCE_TOLERANCE_N
"""ARUS II-G: the force must lie in f_dz ± 2 N = [1, 5] N (the one constant of :mod:`.hybrid_force`)."""
ASD_TOLERANCE = 0.002
"""Largest acceptable average surface distance between I_k and I_{k−1} ∪ I_{k+1} (m; our choice)."""
GAP_CLOSING_RADIUS = 0.006
"""Radius of the ball that closes a class's cloud into its continuous surface (m; our choice: bridges gaps up to
about 12 mm)."""
GAP_DISTANCE = 0.002
"""A mesh sample farther than this from every cloud point is a gap point (m; our choice)."""


def frame_union(previous: ArrayLike | None, following: ArrayLike | None) -> BoolArray:
    """Eq. 9: ``I_{k,union} = I_{k−1} ∪ I_{k+1}`` of two boolean masks (either may be ``None`` at a sequence end)."""
    if previous is None and following is None:
        raise ValueError("previous=None and following=None; allowed: at least one neighbouring frame's mask")
    if previous is None:
        return np.asarray(following, dtype=bool).copy()
    if following is None:
        return np.asarray(previous, dtype=bool).copy()
    a, b = np.asarray(previous, dtype=bool), np.asarray(following, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"previous has shape {a.shape} and following {b.shape}; allowed: masks of one shape")
    return a | b


def _boundary(mask: BoolArray) -> BoolArray:
    """Pixels of ``mask`` with a 4-neighbour outside it (the image border counts as outside)."""
    m = np.pad(mask, 1, constant_values=False)
    interior = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return mask & ~interior


def average_surface_distance(a: ArrayLike, b: ArrayLike, pixel: float = 1.0) -> float:
    """Symmetric average surface distance between the boundaries of masks ``a`` and ``b`` (in units of ``pixel``).

    ``ASD = (Σ_{p∈∂a} d(p, ∂b) + Σ_{q∈∂b} d(q, ∂a)) / (|∂a| + |∂b|)`` with Euclidean pixel distances (OpenCV's
    exact distance transform). Both empty: 0; one empty: ``inf``.
    """
    import cv2

    ma, mb = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if ma.shape != mb.shape or ma.ndim != 2:
        raise ValueError(f"a has shape {ma.shape} and b {mb.shape}; allowed: two 2-D masks of one shape")
    if not (np.isfinite(pixel) and pixel > 0):
        raise ValueError(f"pixel={pixel!r}; allowed: a positive pixel size")
    ea, eb = ma.any(), mb.any()
    if not ea and not eb:
        return 0.0
    if not (ea and eb):
        return float("inf")
    ba, bb = _boundary(ma), _boundary(mb)
    # distance of every pixel to the nearest boundary pixel of the other mask
    da = cv2.distanceTransform((~ba).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    db = cv2.distanceTransform((~bb).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    total = float(db[ba].sum() + da[bb].sum())
    return pixel * total / float(ba.sum() + bb.sum())


def class_masks(labels: ArrayLike, n_classes: int) -> BoolArray:
    """``(n_classes − 1, H, W)`` masks of the foreground classes ``1 … n_classes − 1`` of a class-index image."""
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise ValueError(f"labels has shape {lab.shape}; allowed: a 2-D class-index image")
    if int(n_classes) != n_classes or n_classes < 2:
        raise ValueError(f"n_classes={n_classes!r}; allowed: an integer >= 2 (index 0 is the background)")
    return lab[None] == np.arange(1, int(n_classes))[:, None, None]


@dataclass(frozen=True)
class FrameCheck:
    """The local servo's verdict on one frame."""

    index: int
    """The frame's index as it was pushed."""
    accepted: bool
    asd: FloatArray
    """Per foreground class, the distance to the neighbours' union (m; NaN: not judged, the class is under
    ``min_area`` pixels in the frame and in the union)."""
    force: float
    segmentation_ok: bool
    force_ok: bool
    confidence_ok: bool = True


@dataclass
class LocalVisualServo:
    """Local VS of ARUS II-G, streaming: :meth:`push` each frame's class-index image and force; each push
    returns the verdict on the *previous* frame (it needs ``I_{k+1}``), :meth:`flush` the last one.

    ``pixel``: image pixel size (m). Rejected frames' indices accumulate in :attr:`queue` unless pushed with
    ``requeue=False`` (re-scan frames)."""

    n_classes: int
    pixel: float
    asd_tolerance: float = ASD_TOLERANCE
    force_tolerance: tuple[float, float] = VS_FORCE_TOLERANCE
    min_confidence: float | None = None
    min_area: int = 20
    queue: list[int] = field(default_factory=list)
    _frames: list[tuple[int, BoolArray, float, float, bool]] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        if int(self.n_classes) != self.n_classes or self.n_classes < 2:
            raise ValueError(f"n_classes={self.n_classes!r}; allowed: an integer >= 2 (index 0 is the background)")
        check_range("pixel", self.pixel, 1e-7, 1.0, "m")
        check_range("asd_tolerance", self.asd_tolerance, 0.0, 1.0, "m")
        lo, hi = (float(v) for v in self.force_tolerance)
        if not (0 <= lo < hi and np.isfinite(hi)):
            raise ValueError(f"force_tolerance={self.force_tolerance!r}; allowed: (low, high) N with 0 <= low < high")
        if self.min_confidence is not None:
            check_range("min_confidence", self.min_confidence, 0.0, 1.0)
        if int(self.min_area) != self.min_area or self.min_area < 1:
            raise ValueError(f"min_area={self.min_area!r}; allowed: an integer number of pixels >= 1")

    def reset(self) -> None:
        self.queue.clear()
        self._frames.clear()

    def push(self, index: int, labels: ArrayLike, force: float, confidence: float = 1.0,
             requeue: bool = True) -> FrameCheck | None:
        """Add frame ``index`` (class-index image ``labels``, contact force ``force`` in N, mean segmentation
        ``confidence``); returns the verdict on the frame pushed before it, or ``None`` for the first."""
        if not np.isfinite(force):
            raise ValueError(f"force={force!r}; allowed: a finite force in N")
        masks = class_masks(labels, self.n_classes)
        self._frames.append((int(index), masks, float(force), float(confidence), bool(requeue)))
        if len(self._frames) < 2:
            return None
        if len(self._frames) > 3:
            self._frames.pop(0)
        k = len(self._frames) - 2
        prev = self._frames[k - 1][1] if k >= 1 else None
        return self._judge(self._frames[k], prev, self._frames[k + 1][1])

    def flush(self) -> FrameCheck | None:
        """The verdict on the last frame pushed (against its predecessor alone); ``None`` if there is none."""
        if not self._frames:
            return None
        last = self._frames[-1]
        prev = self._frames[-2][1] if len(self._frames) >= 2 else None
        self._frames.clear()
        if prev is None:  # a single frame has no neighbour to compare with: judged on the force alone
            return self._verdict(last, np.full(self.n_classes - 1, np.nan))
        return self._judge(last, prev, None)

    def _judge(self, frame: tuple[int, BoolArray, float, float, bool], prev: BoolArray | None,
               following: BoolArray | None) -> FrameCheck:
        masks = frame[1]
        asd = np.full(self.n_classes - 1, np.nan)
        for c in range(self.n_classes - 1):
            union = frame_union(None if prev is None else prev[c], None if following is None else following[c])
            if max(int(union.sum()), int(masks[c].sum())) >= self.min_area:
                asd[c] = average_surface_distance(masks[c], union, self.pixel)
        return self._verdict(frame, asd)

    def _verdict(self, frame: tuple[int, BoolArray, float, float, bool], asd: FloatArray) -> FrameCheck:
        index, _, force, conf, requeue = frame
        judged = asd[~np.isnan(asd)]
        seg_ok = bool(np.all(judged <= self.asd_tolerance))
        lo, hi = self.force_tolerance
        force_ok = bool(lo <= force <= hi)
        conf_ok = self.min_confidence is None or conf >= self.min_confidence
        ok = seg_ok and force_ok and conf_ok
        if not ok and requeue:
            self.queue.append(index)
        return FrameCheck(index, ok, asd, force, seg_ok, force_ok, conf_ok)


def rescan_intervals(s_queued: ArrayLike, margin: float = 0.002, merge: float = 0.004,
                     length: float | None = None) -> FloatArray:
    """Arc-length intervals ``(K, 2)`` (m, sorted) to scan again: each re-queued frame's arc length ± ``margin``,
    intervals closer than ``merge`` joined, clipped to ``[0, length]`` when given. Empty input: ``(0, 2)``."""
    s = np.sort(np.asarray(s_queued, dtype=np.float64).ravel())
    if s.size and not np.all(np.isfinite(s)):
        raise ValueError("s_queued contains NaN or infinite arc lengths; allowed: finite values in m")
    check_range("margin", margin, 0.0, 1.0, "m")
    check_range("merge", merge, 0.0, 1.0, "m")
    if s.size == 0:
        return np.zeros((0, 2))
    lo, hi = s - margin, s + margin
    out = [[lo[0], hi[0]]]
    for a, b in zip(lo[1:], hi[1:]):
        if a - out[-1][1] <= merge:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    iv = np.array(out)
    if length is not None:
        iv = np.clip(iv, 0.0, float(length))
        iv = iv[iv[:, 1] > iv[:, 0]]
    return iv


def reconstruction_gaps(points: ArrayLike, *, closing_radius: float = GAP_CLOSING_RADIUS, voxel: float = 0.001,
                        gap_distance: float = GAP_DISTANCE, max_voxels: int = 4_000_000) -> FloatArray:
    """Gap points (M×3, the centres of gap voxels) of one class's reconstructed point cloud (section II-G, global
    VS; see the module docstring): the cloud's occupancy grid at ``voxel``, its continuous surface as the
    morphological closing by a ball of ``closing_radius``, and the voxels inside that surface farther than
    ``gap_distance`` from every occupied voxel. Empty cloud: ``(0, 3)``."""
    from scipy import ndimage

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points has shape {p.shape}; allowed: (N, 3)")
    if p.size and not np.all(np.isfinite(p)):
        raise ValueError("points contains NaN or infinite coordinates; allowed: finite points in m")
    for name, v in (("closing_radius", closing_radius), ("voxel", voxel), ("gap_distance", gap_distance)):
        check_range(name, v, 1e-5, 1.0, "m")
    if len(p) == 0:
        return np.zeros((0, 3))
    r = max(int(np.ceil(closing_radius / voxel)), 1)
    pad = r + 1
    lo = p.min(axis=0) - pad * voxel
    idx = np.floor((p - lo) / voxel).astype(np.int64)
    shape = tuple(int(v) for v in idx.max(axis=0) + pad + 1)
    if int(np.prod(shape)) > max_voxels:
        raise DegenerateInputError(
            f"points span {np.ptp(p, axis=0).round(3).tolist()} m: {int(np.prod(shape))} voxels of {voxel} m; "
            f"allowed: at most max_voxels={max_voxels} (a coarser voxel)")
    occ = np.zeros(shape, bool)
    occ[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    g = np.arange(-r, r + 1)
    ball = (g[:, None, None] ** 2 + g[None, :, None] ** 2 + g[None, None, :] ** 2) <= r * r
    closed = ndimage.binary_closing(occ, structure=ball)
    dist = ndimage.distance_transform_edt(~occ) * voxel
    gap = closed & ~occ & (dist > gap_distance)
    return np.argwhere(gap) * voxel + lo + 0.5 * voxel


SurfaceFn = Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray]]
"""``surface(x, y) -> (points (…×3), unit normals (…×3))`` of the skin in the body frame, z up."""


def project_to_surface(points_body: ArrayLike, surface: SurfaceFn) -> tuple[FloatArray, FloatArray]:
    """Body-frame points projected along the body vertical onto the skin: ``(surface points, normals)``."""
    p = np.asarray(points_body, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    sp, n = surface(p[:, 0], p[:, 1])
    return np.asarray(sp, dtype=np.float64).reshape(-1, 3), np.asarray(n, dtype=np.float64).reshape(-1, 3)


def gap_targets(gap_points_body: ArrayLike, trajectory_body: ArrayLike, *, min_points: int = 10,
                bin_size: float = 0.005, lateral_limit: float | None = None) -> FloatArray:
    """The arc-length intervals and lateral offsets ``(K, 3)`` — ``(s0, s1, lateral)`` in m — of the new scan
    segments aimed at ``gap_points_body`` (the gap points of every class, body frame).

    Each gap point is located along the trajectory (``trajectory_body``: its N×3 positions) by its nearest
    trajectory point in the horizontal plane (arc length ``s``) and its signed horizontal offset across it
    (``lateral``, positive to the left of the direction of travel). Gap points are binned along ``s`` in
    ``bin_size`` bins; bins holding at least ``min_points`` form targets, neighbouring bins are merged, and each
    target is scanned over its bins' extent with the probe shifted by the targets' median lateral offset
    (clipped to ±``lateral_limit``)."""
    g = np.asarray(gap_points_body, dtype=np.float64).reshape(-1, 3)
    P = np.asarray(trajectory_body, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2:
        raise DegenerateInputError(f"trajectory_body has shape {P.shape}; allowed: (N >= 2, 3) positions")
    check_range("bin_size", bin_size, 1e-4, 1.0, "m")
    if len(g) == 0:
        return np.zeros((0, 3))
    from scipy.spatial import cKDTree

    seg = np.linalg.norm(np.diff(P[:, :2], axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    _, idx = cKDTree(P[:, :2]).query(g[:, :2])
    j = np.clip(idx, 0, len(P) - 2)
    t = P[j + 1, :2] - P[j, :2]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    d = g[:, :2] - P[idx, :2]
    s = cum[idx] + np.sum(d * t, axis=1)
    lateral = t[:, 0] * d[:, 1] - t[:, 1] * d[:, 0]
    b = np.floor(s / bin_size).astype(np.int64)
    bins, counts = np.unique(b, return_counts=True)
    kept = bins[counts >= min_points]
    if kept.size == 0:
        return np.zeros((0, 3))
    groups: list[list[int]] = [[int(kept[0])]]
    for k in kept[1:]:
        if k - groups[-1][-1] <= 1:
            groups[-1].append(int(k))
        else:
            groups.append([int(k)])
    out = []
    for grp in groups:
        sel = np.isin(b, grp)
        lat = float(np.median(lateral[sel]))
        if lateral_limit is not None:
            lat = float(np.clip(lat, -lateral_limit, lateral_limit))
        out.append((grp[0] * bin_size, (grp[-1] + 1) * bin_size, lat))
    return np.clip(np.array(out), [0.0, 0.0, -np.inf], [cum[-1], cum[-1], np.inf])
