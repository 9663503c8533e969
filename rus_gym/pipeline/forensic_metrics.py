"""The evaluation measures of MORUSS (002_0b90136ebd219552.txt, sections III-A, III-B and IV), on plain arrays.

* :func:`esf` — the Encompassment Scaling Factor (III-A): "the uniform scaling required for the ROI bounding
  box to fully enclose the bounding box of O_CT,i"; ESF ≤ 1 means the ROI encloses the target. The scaling is
  about the ROI box's centre, in the ROI box's axes; by default over the axes of the couch plane (the ROI is a
  box on the skin, Fig. 2b; Fig. 4 draws the target's planar xy projection), optionally in 3-D.
* :func:`imaged_volume` and :func:`coverage` — the target coverage C_i of a scan (III-A): a US image at each
  discrete probe pose, the imaged regions of consecutive poses linearly interpolated ("to approximate
  continuous scanning"), C_i the volumetric overlap of that volume with the reference segmentation over the
  segmentation's volume. Interpolation: between poses ``k`` and ``k+1`` the image plane moves linearly
  (position) and by slerp (rotation) in sub-steps no coarser than half a voxel at the image's far corners; an
  intermediate plane carries the imaged region of the nearer of the two frames (the paper is silent on the
  rule).
* :func:`consensus`, :func:`dice`, :func:`assd`, :func:`hd95` — segmentations of repeated scans against their
  voxel-wise majority-vote consensus (III-B), on boolean volumes of one grid (surface distances from
  Euclidean distance transforms, surface = the mask's voxels with a 6-neighbour outside it); :func:`icp_align`
  moves one segmentation onto the consensus with ICP (open3d, point-to-point on voxel centres) for the
  "after registration" rows of Table 4.
* :func:`snr` and :func:`cnr` — image quality (III-B; the paper does not define them): SNR = 20 log₁₀(μ_s/σ_s)
  dB over the target region (the speckle signal-to-noise ratio of ultrasound), CNR = |μ_s − μ_b| /
  √(σ_s² + σ_b²) between the target region and a background region.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import interpolate_transform
from rus_gym.pipeline._checks import points3, positive
from rus_gym.pipeline.reconstruct import VoxelGrid

__all__ = ["assd", "cnr", "consensus", "coverage", "dice", "esf", "hd95", "icp_align", "imaged_volume", "snr",
           "surface_distances"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def esf(roi_lo: ArrayLike, roi_hi: ArrayLike, target_lo: ArrayLike, target_hi: ArrayLike) -> float:
    """Encompassment scaling factor: the smallest ``s`` such that the ROI box scaled by ``s`` about its centre
    holds the target box (both given as per-axis minima and maxima in the same axes, any dimension)."""
    lo, hi = np.asarray(roi_lo, np.float64).ravel(), np.asarray(roi_hi, np.float64).ravel()
    tlo, thi = np.asarray(target_lo, np.float64).ravel(), np.asarray(target_hi, np.float64).ravel()
    if not (lo.shape == hi.shape == tlo.shape == thi.shape) or lo.size == 0:
        raise ValueError(f"box bounds must share one shape; got {lo.shape}, {hi.shape}, {tlo.shape}, {thi.shape}")
    if not np.all(np.isfinite(np.concatenate([lo, hi, tlo, thi]))):
        raise ValueError("box bounds must be finite")
    half = 0.5 * (hi - lo)
    if np.any(half <= 0) or np.any(thi < tlo):
        raise DegenerateInputError(f"the ROI box has a zero or negative extent ({(2 * half).tolist()} m) or the "
                                   "target box is inverted; allowed: boxes with positive extents")
    c = 0.5 * (lo + hi)
    need = np.maximum(np.abs(thi - c), np.abs(tlo - c))
    return float(np.max(need / half))


def _grid_index(points: FloatArray, grid: VoxelGrid) -> tuple[NDArray[np.int64], BoolArray]:
    idx = np.floor((points - grid.origin) / grid.voxel + 0.5).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(grid.shape)), axis=1)
    return idx, ok


def imaged_volume(masks: ArrayLike, T_ref_image: ArrayLike, spacing: tuple[float, float], grid: VoxelGrid,
                  interpolate: bool = True) -> BoolArray:
    """The voxels of ``grid`` imaged by a scan: ``masks`` (N×H×W bool, the imaged pixels of each frame: coupled,
    unshadowed), each frame's image-plane pose ``T_ref_image`` (N×4×4, pixel (r, c) at ``(c·s_x, r·s_y, 0)``
    as :class:`~rus_gym.pipeline.reconstruct.TrackedFrames`) and the pixel ``spacing``; with ``interpolate``
    the planes between consecutive poses too (see the module docstring)."""
    m = np.asarray(masks, dtype=bool)
    T = np.asarray(T_ref_image, dtype=np.float64)
    if m.ndim != 3 or T.shape != (m.shape[0], 4, 4) or m.shape[0] < 1:
        raise ValueError(f"masks must be N×H×W and T_ref_image N×4×4 with the same N ≥ 1; got {m.shape}, {T.shape}")
    sx, sy = positive("spacing[0]", spacing[0]), positive("spacing[1]", spacing[1])
    out = np.zeros(grid.shape, bool)
    flat = out.reshape(-1)
    n, h, w = m.shape
    far = np.array([[0.0, 0.0, 0.0, 1.0], [(w - 1) * sx, 0, 0, 1], [0, (h - 1) * sy, 0, 1],
                    [(w - 1) * sx, (h - 1) * sy, 0, 1]])
    pix = [np.nonzero(m[k]) for k in range(n)]

    def mark(Tk: FloatArray, rc: tuple[NDArray[np.intp], ...]) -> None:
        r, c = rc
        if r.size == 0:
            return
        p = Tk[:3, 0] * (c * sx)[:, None] + Tk[:3, 1] * (r * sy)[:, None] + Tk[:3, 3]
        idx, ok = _grid_index(p, grid)
        if ok.any():
            flat[np.ravel_multi_index(tuple(idx[ok].T), grid.shape)] = True

    for k in range(n):
        mark(T[k], pix[k])
        if not interpolate or k + 1 == n:
            continue
        move = float(np.max(np.linalg.norm((T[k + 1] @ far.T - T[k] @ far.T)[:3], axis=0)))
        steps = int(np.ceil(move / (0.5 * grid.voxel)))
        for j in range(1, steps):
            u = j / steps
            mark(interpolate_transform(T[k], T[k + 1], u), pix[k] if u < 0.5 else pix[k + 1])
    return out


def coverage(imaged: ArrayLike, target: ArrayLike) -> float:
    """C_i = |imaged ∩ target| / |target| on one grid (boolean volumes)."""
    a, t = np.asarray(imaged, bool), np.asarray(target, bool)
    if a.shape != t.shape:
        raise ValueError(f"imaged and target must share one grid; got shapes {a.shape} and {t.shape}")
    n = int(t.sum())
    if n == 0:
        raise DegenerateInputError("the target mask is empty; allowed: a target with at least one voxel")
    return float(np.count_nonzero(a & t) / n)


def consensus(masks: Sequence[ArrayLike]) -> BoolArray:
    """Voxel-wise majority vote of repeated segmentations (a voxel is in when more than half hold it)."""
    if len(masks) == 0:
        raise ValueError("masks=[] is empty; allowed: at least one segmentation")
    stack = np.stack([np.asarray(x, bool) for x in masks])
    return np.asarray(stack.sum(axis=0) * 2 > len(masks))


def dice(a: ArrayLike, b: ArrayLike) -> float:
    """Dice score 2|A∩B| / (|A| + |B|) of two boolean volumes."""
    x, y = np.asarray(a, bool), np.asarray(b, bool)
    if x.shape != y.shape:
        raise ValueError(f"a and b must share one grid; got shapes {x.shape} and {y.shape}")
    s = int(x.sum() + y.sum())
    if s == 0:
        raise DegenerateInputError("both masks are empty; Dice is undefined")
    return float(2 * np.count_nonzero(x & y) / s)


def _surface(mask: BoolArray) -> BoolArray:
    return np.asarray(mask & ~ndimage.binary_erosion(mask, border_value=0))


def surface_distances(a: ArrayLike, b: ArrayLike, voxel: float) -> tuple[FloatArray, FloatArray]:
    """Distances (m) from each surface voxel of ``a`` to the surface of ``b`` and back (boolean volumes of one
    grid with cubic voxels of edge ``voxel``)."""
    x, y = np.asarray(a, bool), np.asarray(b, bool)
    if x.shape != y.shape:
        raise ValueError(f"a and b must share one grid; got shapes {x.shape} and {y.shape}")
    v = positive("voxel", voxel)
    if not x.any() or not y.any():
        raise DegenerateInputError("a mask is empty; surface distances are undefined")
    sa, sb = _surface(x), _surface(y)
    da = ndimage.distance_transform_edt(~sb, sampling=v)
    db = ndimage.distance_transform_edt(~sa, sampling=v)
    return np.asarray(da[sa], np.float64), np.asarray(db[sb], np.float64)


def assd(a: ArrayLike, b: ArrayLike, voxel: float) -> float:
    """Average symmetric surface distance (m) of two boolean volumes."""
    d1, d2 = surface_distances(a, b, voxel)
    return float((d1.sum() + d2.sum()) / (d1.size + d2.size))


def hd95(a: ArrayLike, b: ArrayLike, voxel: float) -> float:
    """95th-percentile symmetric Hausdorff distance (m): the larger of the two directed 95th percentiles."""
    d1, d2 = surface_distances(a, b, voxel)
    return float(max(np.percentile(d1, 95), np.percentile(d2, 95)))


def icp_align(mask: ArrayLike, reference: ArrayLike, voxel: float, max_distance: float = 0.01) -> BoolArray:
    """``mask`` moved onto ``reference`` by point-to-point ICP (open3d) of their voxel centres, resampled onto the
    same grid (nearest voxel): the "after registration" segmentation of Table 4."""
    import open3d as o3d

    x, y = np.asarray(mask, bool), np.asarray(reference, bool)
    if x.shape != y.shape:
        raise ValueError(f"mask and reference must share one grid; got shapes {x.shape} and {y.shape}")
    v = positive("voxel", voxel)
    px = points3(np.argwhere(x) * v, "mask voxels", 3)
    py = points3(np.argwhere(y) * v, "reference voxels", 3)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(px))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(py))
    T0 = np.eye(4)
    T0[:3, 3] = py.mean(axis=0) - px.mean(axis=0)
    reg = o3d.pipelines.registration.registration_icp(
        src, dst, positive("max_distance", max_distance), T0,
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=50))
    T = np.asarray(reg.transformation)
    moved = px @ T[:3, :3].T + T[:3, 3]
    idx = np.rint(moved / v).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < np.array(x.shape)), axis=1)
    out = np.zeros(x.shape, bool)
    out[tuple(idx[ok].T)] = True
    # a rotated voxel set leaves pinholes on the grid; close them without growing the outline
    return np.asarray(ndimage.binary_closing(out, iterations=1) | out)


def _region(image: FloatArray, region: ArrayLike, name: str) -> FloatArray:
    r = np.asarray(region, bool)
    if r.shape != image.shape:
        raise ValueError(f"{name} must have the image's shape {image.shape}, got {r.shape}")
    vals = image[r]
    if vals.size < 2:
        raise DegenerateInputError(f"{name} holds {vals.size} pixels; allowed: at least 2")
    return vals


def snr(image: ArrayLike, signal: ArrayLike) -> float:
    """SNR (dB) = 20 log₁₀(μ_s / σ_s) of the grey values in the ``signal`` region (boolean mask)."""
    img = np.asarray(image, np.float64)
    s = _region(img, signal, "signal")
    sd = float(s.std())
    if sd == 0:
        raise DegenerateInputError("the signal region is uniform (σ = 0); SNR is unbounded")
    return float(20.0 * np.log10(max(float(s.mean()), 1e-12) / sd))


def cnr(image: ArrayLike, signal: ArrayLike, background: ArrayLike) -> float:
    """CNR = |μ_s − μ_b| / √(σ_s² + σ_b²) between the ``signal`` and ``background`` regions (boolean masks)."""
    img = np.asarray(image, np.float64)
    s = _region(img, signal, "signal")
    b = _region(img, background, "background")
    den = float(np.sqrt(s.var() + b.var()))
    if den == 0:
        raise DegenerateInputError("both regions are uniform (σ = 0); CNR is unbounded")
    return float(abs(s.mean() - b.mean()) / den)
