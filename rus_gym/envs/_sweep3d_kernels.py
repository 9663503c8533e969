"""Compiled kernel of RusSweep3D-v0's end-of-episode volume metrics (:func:`rus_gym.envs.sweep3d.SweepEnv.
volume_metrics`): one pass over the episode's frames bins the B-mode pixels with data and the noise-free
reference's pixels into the coverage grid (pixel nearest-neighbour, as
:func:`rus_gym.pipeline.reconstruct.pnn_accumulate`, without materialising float images)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

__all__ = ["bin_episode"]


@numba.njit(cache=True)
def bin_episode(frames: NDArray[np.uint8], labels: NDArray[np.uint8], visible: NDArray[np.bool_],
                coupled: NDArray[np.bool_], col_line: NDArray[np.int64], fov: NDArray[np.bool_],
                ref: NDArray[np.float32], T: NDArray[np.float64], px: float, origin: NDArray[np.float64],
                voxel: float, acc: NDArray[np.float64], cnt: NDArray[np.int32], racc: NDArray[np.float64],
                rcnt: NDArray[np.int32]) -> None:
    """Pixel ``(u, v)`` of frame ``f`` lies at ``T[f] · (px·u, px·v, 0)``. Every field-of-view pixel adds its
    reference grey ``clip(ref[label, visible, 0] + ref[label, visible, 1]·v, 0, 255)`` to ``racc``/``rcnt``;
    those on a coupled scanline (``coupled[f, col_line[u]]``) add their B-mode grey to ``acc``/``cnt``."""
    n, h, w = frames.shape
    nx, ny, nz = acc.shape
    inv = 1.0 / voxel
    for f in range(n):
        a00, a01, a03 = T[f, 0, 0] * px, T[f, 0, 1] * px, (T[f, 0, 3] - origin[0]) * inv
        a10, a11, a13 = T[f, 1, 0] * px, T[f, 1, 1] * px, (T[f, 1, 3] - origin[1]) * inv
        a20, a21, a23 = T[f, 2, 0] * px, T[f, 2, 1] * px, (T[f, 2, 3] - origin[2]) * inv
        for v in range(h):
            for u in range(w):
                if not fov[v, u]:
                    continue
                i = int(np.floor((a00 * u + a01 * v) * inv + a03 + 0.5))
                j = int(np.floor((a10 * u + a11 * v) * inv + a13 + 0.5))
                k = int(np.floor((a20 * u + a21 * v) * inv + a23 + 0.5))
                if not (0 <= i < nx and 0 <= j < ny and 0 <= k < nz):
                    continue
                lab = labels[f, v, u]
                vis = 1 if visible[f, v, u] else 0
                g = ref[lab, vis, 0] + ref[lab, vis, 1] * v
                racc[i, j, k] += min(max(g, 0.0), 255.0)
                rcnt[i, j, k] += 1
                line = col_line[u]
                if line >= 0 and coupled[f, line]:
                    acc[i, j, k] += frames[f, v, u]
                    cnt[i, j, k] += 1
