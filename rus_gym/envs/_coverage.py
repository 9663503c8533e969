"""Compiled kernel of the envs' per-frame target coverage (RusSweep3D-v0, RusForensic-v0): the target voxels a
frame's pixels fall in, marked once per episode. One pass over the frame, no per-pixel point arrays: the numpy
form (``np.nonzero`` → points → ``ravel_multi_index`` → ``np.unique``) took a quarter of a RusSweep3D-v0 step."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["mark_frame", "mark_voxels"]


@numba.njit(cache=True, inline="always")
def _voxel_of(u: int, v: int, T: NDArray[np.float64], px: float, origin: NDArray[np.float64], voxel: float
              ) -> tuple[int, int, int]:
    """Grid voxel of pixel (row ``v``, column ``u``): ``floor((T · (px·u, px·v, 0, 1) − origin) / voxel + ½)``."""
    cu = u * px
    cv = v * px
    i = int(np.floor(((T[0, 0] * cu + T[0, 1] * cv) + T[0, 3] - origin[0]) / voxel + 0.5))
    j = int(np.floor(((T[1, 0] * cu + T[1, 1] * cv) + T[1, 3] - origin[1]) / voxel + 0.5))
    k = int(np.floor(((T[2, 0] * cu + T[2, 1] * cv) + T[2, 3] - origin[2]) / voxel + 0.5))
    return i, j, k


@numba.njit(cache=True)
def mark_voxels(pixels: NDArray[np.bool_], T: NDArray[np.float64], px: float, origin: NDArray[np.float64],
                voxel: float, target: NDArray[np.bool_], filled: NDArray[np.bool_]) -> int:
    """Mark in ``filled`` the ``target`` voxels under the true ``pixels`` (H×W) of one frame; returns how many
    were not marked before. Pixel ``(row v, column u)`` lies at ``T · (px·u, px·v, 0, 1)`` (``T`` the image's
    4×4 pose in the grid's frame); its voxel is ``floor((p − origin) / voxel + 0.5)`` per axis, pixels outside
    the grid are skipped."""
    h, w = pixels.shape
    nx, ny, nz = target.shape
    n_new = 0
    for v in range(h):
        for u in range(w):
            if not pixels[v, u]:
                continue
            i, j, k = _voxel_of(u, v, T, px, origin, voxel)
            if 0 <= i < nx and 0 <= j < ny and 0 <= k < nz and target[i, j, k] and not filled[i, j, k]:
                filled[i, j, k] = True
                n_new += 1
    return n_new


@numba.njit(cache=True)
def mark_frame(labels: NDArray[np.uint8], lut: NDArray[np.bool_], visible: NDArray[np.bool_],
               lines: NDArray[np.int64], coupling: NDArray[np.float64], T: NDArray[np.float64], px: float,
               origin: NDArray[np.float64], voxel: float, target: NDArray[np.bool_], filled: NDArray[np.bool_],
               filled_fov: NDArray[np.bool_]) -> tuple[int, int, int, int]:
    """RusForensic-v0's two coverages of one frame in one pass: the target pixels (``lut[labels]``) that are
    ``visible`` mark ``filled``, those whose scanline ``lines[v, u]`` couples (``coupling > 0``; −1 = outside
    the sector) mark ``filled_fov`` — each voxel as in :func:`mark_voxels`. Returns ``(new visible voxels,
    new field-of-view voxels, visible target pixels, visible pixels)``."""
    h, w = labels.shape
    nx, ny, nz = target.shape
    n_new = 0
    n_new_fov = 0
    n_seen = 0
    n_visible = 0
    for v in range(h):
        for u in range(w):
            vis = visible[v, u]
            if vis:
                n_visible += 1
            if not lut[labels[v, u]]:
                continue
            ln = lines[v, u]
            in_fov = ln >= 0 and coupling[ln] > 0.0
            if vis:
                n_seen += 1
            elif not in_fov:
                continue
            i, j, k = _voxel_of(u, v, T, px, origin, voxel)
            if not (0 <= i < nx and 0 <= j < ny and 0 <= k < nz and target[i, j, k]):
                continue
            if in_fov and not filled_fov[i, j, k]:
                filled_fov[i, j, k] = True
                n_new_fov += 1
            if vis and not filled[i, j, k]:
                filled[i, j, k] = True
                n_new += 1
    return n_new, n_new_fov, n_seen, n_visible
