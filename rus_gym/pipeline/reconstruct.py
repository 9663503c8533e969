"""3-D ultrasound reconstruction from tracked B-scans (Huang et al., 001_42faa4cbf2bf5233.txt, section II-B
and IV; the Bezier method of their ref. [39]).

Tracked frames: ``N`` B-mode images (``N×H×W``) and, per frame, the pose ``T_ref_image`` of its image plane in a
reference frame (robot base or world). A pixel at column ``u`` and row ``v`` lies at ``P_B = (s_x·u, s_y·v, 0)``
in its image frame (Huang Eq. 4: the image x axis along the columns, y along the rows, the beam along +y);
``P_ref = T_ref_image · P_B`` (Eq. 3, with ``T_ref_image = ᴿT_G · ᴳT_B``). The voxel grid (:class:`VoxelGrid`)
is axis-aligned in the reference frame (``ᶜT_R`` a translation), fitted to the frames by :meth:`VoxelGrid.around`.

Two methods, both numba-compiled loops over voxels or pixels, single-threaded:

* :func:`reconstruct_bezier` — the paper's method: the frames are ordered along the sweep; for a voxel ``x``
  the two frames whose planes bracket it, ``k`` and ``k+1`` (signed distances ``d_k ≥ 0 > d_{k+1}``, found by
  bisection over the frame order), and their neighbours ``k−1`` and ``k+2`` give four control values
  ``P₀…P₃`` (bilinear samples at ``x``'s projection onto each plane); the voxel gets the cubic Bezier curve
  ``B(t) = (1−t)³P₀ + 3(1−t)²t P₁ + 3(1−t)t² P₂ + t³P₃`` at ``t = (1 + s)/3`` with ``s = d_k / (d_k − d_{k+1})``
  — the curve spans the four frames, the voxel sits between the middle two. Choices where the paper is silent:
  control frames outside the sweep are clamped to its ends; a voxel whose projection leaves the image on
  ``P₁`` or ``P₂`` is empty; one whose outer control points leave it falls back to linear interpolation
  between ``P₁`` and ``P₂``; voxels beyond the first or last frame by more than ``max_gap`` are empty.
* :func:`reconstruct_pnn` — pixel nearest-neighbour (the fast reference method of 3-D US): every pixel is
  binned into the voxel it falls in (mean of the pixels per voxel), then ``fill_passes`` rounds of hole filling
  give each empty voxel the mean of its filled 26-neighbours (:func:`pnn_accumulate` bins a long sweep in
  chunks of frames, :func:`pnn_volume` finishes it).

NaN pixels carry no data in both methods (the env marks the scanlines of uncoupled elements so: a black
column of a real scanner is "no data", Huang's empty voxels of Fig. 12).

Empty voxels are NaN in the returned volume. Metrics of a reconstruction against ground truth (Huang's Fig. 12
and the issue's list): :func:`empty_fraction` inside the target, :func:`dice` of the thresholded target and
:func:`intensity_rmse` against a noise-free reference sweep.
:func:`reconstruct_bezier_numpy` is the same Bezier method in plain vectorised numpy, the reference the
benchmark measures the compiled one against.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import CorruptFileError, DegenerateInputError

__all__ = [
    "TrackedFrames",
    "VoxelGrid",
    "dice",
    "empty_fraction",
    "intensity_rmse",
    "pnn_accumulate",
    "pnn_volume",
    "reconstruct",
    "reconstruct_bezier",
    "reconstruct_bezier_numpy",
    "reconstruct_pnn",
    "save_nifti",
]

FloatArray = NDArray[np.float64]
METHODS = ("bezier", "pnn")


@dataclass(frozen=True)
class TrackedFrames:
    """B-scans with the poses of their image planes (see the module docstring for the conventions)."""

    images: NDArray[np.float32]
    """``N×H×W`` grey values (any scale; uint8 input is converted)."""
    T_ref_image: FloatArray
    """``N×4×4`` pose of each image frame in the reference frame."""
    spacing: tuple[float, float]
    """``(s_x, s_y)``: pixel size along the columns and the rows, m."""

    def __post_init__(self) -> None:
        img = np.asarray(self.images)
        T = np.asarray(self.T_ref_image, dtype=np.float64)
        if img.ndim != 3 or min(img.shape) < 1:
            raise ValueError(f"images must be an N×H×W stack of B-scans, got shape {img.shape}")
        if not np.issubdtype(img.dtype, np.number):
            raise ValueError(f"images must be numeric grey values, got dtype {img.dtype}")
        if T.shape != (img.shape[0], 4, 4):
            raise ValueError(
                f"T_ref_image must be N×4×4 with N = {img.shape[0]} (one pose per image), got shape {T.shape}"
            )
        if not np.all(np.isfinite(T)):
            bad = int(np.flatnonzero(~np.isfinite(T).all(axis=(1, 2)))[0])
            raise ValueError(f"T_ref_image[{bad}] is not finite; allowed: finite 4×4 poses")
        R = T[:, :3, :3]
        err = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max(axis=(1, 2))
        if np.any(err > 1e-5) or np.any(np.abs(T[:, 3] - [0, 0, 0, 1]).max(axis=1) > 1e-9):
            bad = int(np.flatnonzero((err > 1e-5) | (np.abs(T[:, 3] - [0, 0, 0, 1]).max(axis=1) > 1e-9))[0])
            raise ValueError(f"T_ref_image[{bad}] is not a rigid transform (rotation not orthonormal)")
        sx, sy = (float(v) for v in self.spacing)
        if not (sx > 0 and sy > 0 and np.isfinite(sx) and np.isfinite(sy)):
            raise ValueError(f"spacing={self.spacing!r}; allowed: two positive pixel sizes (s_x, s_y) in m")
        object.__setattr__(self, "images", np.ascontiguousarray(img, dtype=np.float32))
        object.__setattr__(self, "T_ref_image", np.ascontiguousarray(T))
        object.__setattr__(self, "spacing", (sx, sy))

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def corners(self) -> FloatArray:
        """Reference-frame corners of every image (N×4×3)."""
        n, h, w = self.images.shape
        sx, sy = self.spacing
        c = np.array([[0, 0, 0, 1], [(w - 1) * sx, 0, 0, 1], [0, (h - 1) * sy, 0, 1],
                      [(w - 1) * sx, (h - 1) * sy, 0, 1]], dtype=np.float64)
        return np.einsum("nij,kj->nki", self.T_ref_image, c)[..., :3]

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an ``.npz`` with ``images``, ``T_ref_image`` and ``spacing`` (what :meth:`load` reads)."""
        from rus_gym.files import write_atomic

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, images=self.images, T_ref_image=self.T_ref_image, spacing=np.array(self.spacing))

        return write_atomic(path, write)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TrackedFrames:
        """Read tracked frames from an ``.npz`` with ``images`` (N×H×W), ``T_ref_image`` (N×4×4, m) and
        ``spacing`` (s_x, s_y in m)."""
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"frames={str(p)!r}: no such file; allowed: an .npz of tracked frames")
        try:
            with np.load(p, allow_pickle=False) as z:
                missing = [k for k in ("images", "T_ref_image", "spacing") if k not in z.files]
                if missing:
                    raise CorruptFileError(
                        f"frames={str(p)!r} lacks {missing}; allowed: an .npz with images, T_ref_image, spacing"
                    )
                images, poses, spacing = z["images"], z["T_ref_image"], z["spacing"]
        except CorruptFileError:
            raise
        except Exception as exc:  # not a zip, truncated, pickled objects …
            raise CorruptFileError(f"frames={str(p)!r} cannot be read as .npz: {type(exc).__name__}: {exc}") from exc
        if np.asarray(spacing).shape != (2,):
            raise ValueError(f"frames={str(p)!r}: spacing has shape {np.asarray(spacing).shape}; allowed: (2,)")
        return cls(images, poses, (float(spacing[0]), float(spacing[1])))


@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned grid in the reference frame: voxel ``(i, j, k)`` centred at ``origin + voxel·(i, j, k)``."""

    origin: FloatArray
    voxel: float
    shape: tuple[int, int, int]

    def __post_init__(self) -> None:
        o = np.asarray(self.origin, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(o)):
            raise ValueError(f"origin={self.origin!r} is not finite")
        if not (np.isfinite(self.voxel) and self.voxel > 0):
            raise ValueError(f"voxel={self.voxel!r}; allowed: a positive edge length in m")
        shp = tuple(int(s) for s in self.shape)
        if len(shp) != 3 or min(shp) < 1:
            raise ValueError(f"shape={self.shape!r}; allowed: three positive voxel counts")
        if int(np.prod(shp)) > 500_000_000:
            raise ValueError(
                f"shape={shp} has {int(np.prod(shp))} voxels; allowed: at most 5e8 (choose a larger voxel)"
            )
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "shape", shp)

    @classmethod
    def around(cls, frames: TrackedFrames, voxel: float, margin: float = 0.0) -> VoxelGrid:
        """The smallest grid of ``voxel`` edge holding every image corner (plus ``margin``)."""
        c = frames.corners().reshape(-1, 3)
        lo, hi = c.min(axis=0) - margin, c.max(axis=0) + margin
        if not (np.isfinite(voxel) and voxel > 0):
            raise ValueError(f"voxel={voxel!r}; allowed: a positive edge length in m")
        shape = tuple(int(np.floor((h - l) / voxel)) + 1 for l, h in zip(lo, hi))
        return cls(lo, float(voxel), shape)  # type: ignore[arg-type]

    def affine(self) -> FloatArray:
        """The 4×4 voxel-index → reference-frame (mm) affine of a NIfTI file of this grid."""
        A = np.eye(4)
        A[:3, :3] *= self.voxel * 1e3
        A[:3, 3] = self.origin * 1e3
        return A


# --------------------------------------------------------------------------------------------- kernels


@numba.njit(cache=True)
def _bilinear(img: NDArray[np.float32], u: float, v: float) -> float:
    """Bilinear sample at column ``u``, row ``v``; NaN outside ``[0, W−1] × [0, H−1]``."""
    h, w = img.shape
    if not (u >= 0.0 and u <= w - 1 and v >= 0.0 and v <= h - 1):
        return np.nan
    i0 = min(int(u), w - 2) if w > 1 else 0
    j0 = min(int(v), h - 2) if h > 1 else 0
    tu = u - i0
    tv = v - j0
    i1 = min(i0 + 1, w - 1)
    j1 = min(j0 + 1, h - 1)
    return float((img[j0, i0] * (1 - tu) + img[j0, i1] * tu) * (1 - tv)
                 + (img[j1, i0] * (1 - tu) + img[j1, i1] * tu) * tv)


@numba.njit(cache=True, inline="always")
def _sample(images: NDArray[np.float32], R: FloatArray, o: FloatArray, f: int, x0: float, x1: float, x2: float,
            sx: float, sy: float) -> float:
    """Frame ``f``'s bilinear value at the projection of ``x`` onto its image plane (NaN outside the image)."""
    q0 = R[f, 0, 0] * (x0 - o[f, 0]) + R[f, 1, 0] * (x1 - o[f, 1]) + R[f, 2, 0] * (x2 - o[f, 2])
    q1 = R[f, 0, 1] * (x0 - o[f, 0]) + R[f, 1, 1] * (x1 - o[f, 1]) + R[f, 2, 1] * (x2 - o[f, 2])
    return _bilinear(images[f], q0 / sx, q1 / sy)


@numba.njit(cache=True)
def _bezier_kernel(images: NDArray[np.float32], R: FloatArray, o: FloatArray, sx: float, sy: float,
                   origin: FloatArray, voxel: float, nx: int, ny: int, nz: int, max_gap: float,
                   out: NDArray[np.float32]) -> None:
    n = images.shape[0]
    for i in range(nx):
        x0 = origin[0] + voxel * i
        for j in range(ny):
            x1 = origin[1] + voxel * j
            for k in range(nz):
                x2 = origin[2] + voxel * k
                out[i, j, k] = np.nan
                # signed distance to the first and last planes (normal = image z)
                d_first = R[0, 0, 2] * (x0 - o[0, 0]) + R[0, 1, 2] * (x1 - o[0, 1]) + R[0, 2, 2] * (x2 - o[0, 2])
                d_last = (R[n - 1, 0, 2] * (x0 - o[n - 1, 0]) + R[n - 1, 1, 2] * (x1 - o[n - 1, 1])
                          + R[n - 1, 2, 2] * (x2 - o[n - 1, 2]))
                # beyond the sweep: keep only voxels within max_gap of the nearer end plane
                if d_first * d_last > 0 and min(abs(d_first), abs(d_last)) > max_gap:
                    continue
                sign = 1.0 if d_first >= d_last else -1.0  # the sweep's direction along the normals
                # bisection for the bracket d_a >= 0 > d_b (in the sweep's direction)
                a = 0
                b = n - 1
                if sign * d_first < 0:
                    b = 0
                elif sign * d_last >= 0:
                    a = n - 1
                else:
                    while b - a > 1:
                        m = (a + b) // 2
                        dm = sign * (R[m, 0, 2] * (x0 - o[m, 0]) + R[m, 1, 2] * (x1 - o[m, 1])
                                     + R[m, 2, 2] * (x2 - o[m, 2]))
                        if dm >= 0:
                            a = m
                        else:
                            b = m
                da = sign * (R[a, 0, 2] * (x0 - o[a, 0]) + R[a, 1, 2] * (x1 - o[a, 1]) + R[a, 2, 2] * (x2 - o[a, 2]))
                db = sign * (R[b, 0, 2] * (x0 - o[b, 0]) + R[b, 1, 2] * (x1 - o[b, 1]) + R[b, 2, 2] * (x2 - o[b, 2]))
                s = 0.0 if a == b or da - db == 0 else min(max(da / (da - db), 0.0), 1.0)
                p1 = _sample(images, R, o, a, x0, x1, x2, sx, sy)
                p2 = _sample(images, R, o, b, x0, x1, x2, sx, sy)
                if np.isnan(p1) or np.isnan(p2):
                    continue
                p0 = _sample(images, R, o, max(a - 1, 0), x0, x1, x2, sx, sy)
                p3 = _sample(images, R, o, min(b + 1, n - 1), x0, x1, x2, sx, sy)
                if np.isnan(p0) or np.isnan(p3):
                    out[i, j, k] = (1 - s) * p1 + s * p2
                    continue
                t = (1.0 + s) / 3.0
                u = 1.0 - t
                out[i, j, k] = u * u * u * p0 + 3 * u * u * t * p1 + 3 * u * t * t * p2 + t * t * t * p3


@numba.njit(cache=True)
def _pnn_kernel(images: NDArray[np.float32], T: FloatArray, sx: float, sy: float, origin: FloatArray, voxel: float,
                acc: FloatArray, cnt: NDArray[np.int32]) -> None:
    n, h, w = images.shape
    nx, ny, nz = acc.shape
    for f in range(n):
        for v in range(h):
            for u in range(w):
                px, py = sx * u, sy * v
                i = int(np.floor((T[f, 0, 0] * px + T[f, 0, 1] * py + T[f, 0, 3] - origin[0]) / voxel + 0.5))
                j = int(np.floor((T[f, 1, 0] * px + T[f, 1, 1] * py + T[f, 1, 3] - origin[1]) / voxel + 0.5))
                k = int(np.floor((T[f, 2, 0] * px + T[f, 2, 1] * py + T[f, 2, 3] - origin[2]) / voxel + 0.5))
                val = images[f, v, u]
                if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz and not np.isnan(val):
                    acc[i, j, k] += val
                    cnt[i, j, k] += 1


@numba.njit(cache=True)
def _fill_holes(vol: NDArray[np.float32]) -> int:
    """One pass: each empty (NaN) voxel with filled 26-neighbours gets their mean; returns voxels filled."""
    nx, ny, nz = vol.shape
    src = vol.copy()
    filled = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if not np.isnan(src[i, j, k]):
                    continue
                total = 0.0
                m = 0
                for di in range(-1, 2):
                    for dj in range(-1, 2):
                        for dk in range(-1, 2):
                            a, b, c = i + di, j + dj, k + dk
                            if 0 <= a < nx and 0 <= b < ny and 0 <= c < nz and not np.isnan(src[a, b, c]):
                                total += src[a, b, c]
                                m += 1
                if m:
                    vol[i, j, k] = total / m
                    filled += 1
    return filled


# --------------------------------------------------------------------------------------------- API


def _check_frames(frames: TrackedFrames, method: str) -> None:
    if not isinstance(frames, TrackedFrames):
        raise TypeError(f"frames must be TrackedFrames, got {type(frames).__name__}")
    if method == "bezier" and len(frames) < 2:
        raise DegenerateInputError(f"the Bezier method needs at least 2 frames, got {len(frames)}")


def reconstruct_bezier(frames: TrackedFrames, grid: VoxelGrid, max_gap: float | None = None) -> NDArray[np.float32]:
    """The paper's Bezier reconstruction (see the module docstring); NaN marks empty voxels.

    ``max_gap``: how far beyond the first and last frame voxels are still filled (default: half a voxel).
    """
    _check_frames(frames, "bezier")
    out = np.empty(grid.shape, np.float32)
    gap = 0.5 * grid.voxel if max_gap is None else float(max_gap)
    R = np.ascontiguousarray(frames.T_ref_image[:, :3, :3])
    o = np.ascontiguousarray(frames.T_ref_image[:, :3, 3])
    _bezier_kernel(frames.images, R, o, frames.spacing[0], frames.spacing[1], grid.origin, grid.voxel,
                   *grid.shape, gap, out)
    return out


def reconstruct_bezier_numpy(frames: TrackedFrames, grid: VoxelGrid, max_gap: float | None = None,
                             chunk: int = 65_536) -> NDArray[np.float32]:
    """:func:`reconstruct_bezier` in plain vectorised numpy (the benchmark's reference; same results), over
    ``chunk`` voxels at a time (each needs its distance to every frame)."""
    _check_frames(frames, "bezier")
    gap = 0.5 * grid.voxel if max_gap is None else float(max_gap)
    ax = [grid.origin[d] + grid.voxel * np.arange(grid.shape[d]) for d in range(3)]
    X = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)
    out = np.empty(len(X), np.float32)
    for start in range(0, len(X), chunk):
        out[start:start + chunk] = _bezier_numpy_chunk(frames, X[start:start + chunk], gap)
    return out.reshape(grid.shape)


def _bezier_numpy_chunk(frames: TrackedFrames, X: FloatArray, gap: float) -> FloatArray:
    n = len(frames)
    R = frames.T_ref_image[:, :3, :3]
    o = frames.T_ref_image[:, :3, 3]
    d = np.einsum("nk,mnk->mn", R[:, :, 2], X[:, None, :] - o[None, :, :])  # (voxels, frames) signed distances
    sign = np.where(d[:, 0] >= d[:, -1], 1.0, -1.0)
    ds = d * sign[:, None]
    nonneg = ds >= 0
    a = np.where(nonneg[:, 0], n - 1 - np.argmax(nonneg[:, ::-1], axis=1), 0)  # last frame with ds >= 0
    a = np.where(nonneg.all(axis=1), n - 1, a)
    b = np.minimum(a + 1, n - 1)
    b = np.where(~nonneg[:, 0], 0, b)
    beyond = (d[:, 0] * d[:, -1] > 0) & (np.minimum(np.abs(d[:, 0]), np.abs(d[:, -1])) > gap)
    rows = np.arange(len(X))
    da, db = ds[rows, a], ds[rows, b]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where((a == b) | (da - db == 0), 0.0, np.clip(da / (da - db), 0.0, 1.0))
    vals = np.empty((len(X), 4))
    h, w = frames.images.shape[1:]
    img = frames.images.astype(np.float64)
    for c, f in enumerate((np.maximum(a - 1, 0), a, b, np.minimum(b + 1, n - 1))):  # P0..P3, as the kernel
        q = np.einsum("mki,mk->mi", R[f], X - o[f])
        u, v = q[:, 0] / frames.spacing[0], q[:, 1] / frames.spacing[1]
        inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        i0 = np.clip(np.floor(u).astype(np.int64), 0, max(w - 2, 0))
        j0 = np.clip(np.floor(v).astype(np.int64), 0, max(h - 2, 0))
        i1, j1 = np.minimum(i0 + 1, w - 1), np.minimum(j0 + 1, h - 1)
        tu, tv = u - i0, v - j0
        val = ((img[f, j0, i0] * (1 - tu) + img[f, j0, i1] * tu) * (1 - tv)
               + (img[f, j1, i0] * (1 - tu) + img[f, j1, i1] * tu) * tv)
        vals[:, c] = np.where(inside, val, np.nan)
    t = (1.0 + s) / 3.0
    u_ = 1.0 - t
    bez = u_**3 * vals[:, 0] + 3 * u_**2 * t * vals[:, 1] + 3 * u_ * t**2 * vals[:, 2] + t**3 * vals[:, 3]
    lin = (1 - s) * vals[:, 1] + s * vals[:, 2]
    res = np.where(np.isnan(vals[:, 0]) | np.isnan(vals[:, 3]), lin, bez)
    return np.where(np.isnan(vals[:, 1]) | np.isnan(vals[:, 2]) | beyond, np.nan, res)


def pnn_accumulate(frames: TrackedFrames, grid: VoxelGrid, acc: FloatArray | None = None,
                   cnt: NDArray[np.int32] | None = None) -> tuple[FloatArray, NDArray[np.int32]]:
    """Bin ``frames``' pixels into ``grid`` (sum and count per voxel), adding to ``acc``/``cnt`` when given — a
    long sweep can be binned in chunks of frames; :func:`pnn_volume` turns the sums into the volume."""
    _check_frames(frames, "pnn")
    if acc is None or cnt is None:
        acc, cnt = np.zeros(grid.shape, np.float64), np.zeros(grid.shape, np.int32)
    if acc.shape != grid.shape or cnt.shape != grid.shape:
        raise ValueError(f"acc {acc.shape} / cnt {cnt.shape}; allowed: the grid's shape {grid.shape}")
    _pnn_kernel(frames.images, frames.T_ref_image, frames.spacing[0], frames.spacing[1], grid.origin, grid.voxel,
                acc, cnt)
    return acc, cnt


def pnn_volume(acc: FloatArray, cnt: NDArray[np.int32], fill_passes: int = 2) -> NDArray[np.float32]:
    """The pixel nearest-neighbour volume of :func:`pnn_accumulate`'s sums: the mean per voxel (NaN where no
    pixel fell), then ``fill_passes`` rounds of 26-neighbour hole filling."""
    if not (isinstance(fill_passes, int) and fill_passes >= 0):
        raise ValueError(f"fill_passes={fill_passes!r}; allowed: an integer >= 0")
    with np.errstate(invalid="ignore", divide="ignore"):
        vol = np.where(cnt > 0, acc / np.maximum(cnt, 1), np.nan).astype(np.float32)
    for _ in range(fill_passes):
        if _fill_holes(vol) == 0:
            break
    return vol


def reconstruct_pnn(frames: TrackedFrames, grid: VoxelGrid, fill_passes: int = 2) -> NDArray[np.float32]:
    """Pixel nearest-neighbour binning with ``fill_passes`` rounds of 26-neighbour hole filling; NaN is empty.
    NaN pixels carry no data (e.g. the scanlines of an uncoupled element)."""
    if not (isinstance(fill_passes, int) and fill_passes >= 0):
        raise ValueError(f"fill_passes={fill_passes!r}; allowed: an integer >= 0")
    acc, cnt = pnn_accumulate(frames, grid)
    return pnn_volume(acc, cnt, fill_passes)


def reconstruct(frames: TrackedFrames, voxel: float, method: str = "bezier", margin: float = 0.0
                ) -> tuple[NDArray[np.float32], VoxelGrid]:
    """Reconstruct ``frames`` into the grid of ``voxel`` edge around them with ``method`` (``bezier``/``pnn``)."""
    from rus_gym.errors import check_choice

    check_choice("method", method, METHODS)
    grid = VoxelGrid.around(frames, voxel, margin)
    vol = reconstruct_bezier(frames, grid) if method == "bezier" else reconstruct_pnn(frames, grid)
    return vol, grid


def empty_fraction(volume: ArrayLike, mask: ArrayLike | None = None) -> float:
    """Fraction of empty (NaN) voxels, inside ``mask`` when given (e.g. the target's labels); NaN for an empty
    mask."""
    v = np.asarray(volume)
    m = np.ones(v.shape, bool) if mask is None else np.asarray(mask, dtype=bool)
    if m.shape != v.shape:
        raise ValueError(f"mask shape {m.shape} does not match the volume's {v.shape}")
    n = int(m.sum())
    return float(np.isnan(v[m]).sum() / n) if n else float("nan")


def dice(a: ArrayLike, b: ArrayLike) -> float:
    """Dice overlap ``2|A ∩ B| / (|A| + |B|)`` of two masks of the same shape (1 for two empty masks)."""
    x, y = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if x.shape != y.shape:
        raise ValueError(f"masks of shapes {x.shape} and {y.shape}; allowed: the same shape")
    total = int(x.sum()) + int(y.sum())
    return 1.0 if total == 0 else float(2 * np.logical_and(x, y).sum() / total)


def intensity_rmse(volume: ArrayLike, reference: ArrayLike, mask: ArrayLike | None = None) -> float:
    """RMS grey-value difference of a reconstruction from a reference (e.g. a noise-free sweep's), over the
    voxels both filled (and inside ``mask``); NaN when there are none."""
    v, r = np.asarray(volume, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    if v.shape != r.shape:
        raise ValueError(f"volume {v.shape} and reference {r.shape}; allowed: the same shape")
    ok = ~np.isnan(v) & ~np.isnan(r)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != v.shape:
            raise ValueError(f"mask shape {m.shape} does not match the volume's {v.shape}")
        ok &= m
    return float(np.sqrt(np.mean((v[ok] - r[ok]) ** 2))) if ok.any() else float("nan")


def save_nifti(path: str | os.PathLike[str], volume: ArrayLike, grid: VoxelGrid) -> Path:
    """Write ``volume`` as NIfTI-1 (float32, empty voxels 0, mm affine from the grid: spacing and origin),
    atomically."""
    import nibabel as nib

    from rus_gym.files import write_atomic

    v = np.nan_to_num(np.asarray(volume, dtype=np.float32), nan=0.0)
    if v.shape != grid.shape:
        raise ValueError(f"volume shape {v.shape} does not match the grid's {grid.shape}")
    img = nib.Nifti1Image(v, grid.affine())
    img.header.set_xyzt_units("mm")
    if not Path(path).name.endswith((".nii", ".nii.gz")):
        raise ValueError(f"out={str(path)!r}; allowed: a .nii or .nii.gz path")
    # the temporary name ends with the target's, so nibabel compresses a .nii.gz as the target asks
    return write_atomic(path, lambda tmp: nib.save(img, str(tmp)))
