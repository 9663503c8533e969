"""The subject's skin surface: the one bilinear kernel every part of the world reads it with.

The skin is the subject's heightmap ``h(x, y)`` above the couch (body frame) with its slopes precomputed by
central differences (``np.gradient``). :func:`surface_cell` interpolates height and slopes bilinearly in one
grid cell; everything that needs the skin goes through it — the contact proxies under the probe
(:mod:`rus_gym.world.contact`), the face gap that decides acoustic coupling (:meth:`SkinSurface.sample`), and
the RGB-D camera's ray march and normals (:mod:`rus_gym.world.camera`). Respiration scales the height above the
map's minimum, ``zmin + s·(h − zmin)`` (slopes scale by ``s``), see :func:`rus_gym.world.contact.respiration_scale`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.volume import HeightMap

__all__ = ["SkinSurface", "SurfaceArgs", "face_gaps", "skin_sample", "skin_samples", "surface_cell"]

FloatArray = NDArray[np.float64]


@numba.njit(cache=True)
def surface_cell(z: FloatArray, gx: FloatArray, gy: FloatArray, fi: float, fj: float) -> tuple[float, float, float]:
    """Bilinear height and slopes (∂h/∂x, ∂h/∂y) at fractional grid index ``(fi, fj)`` (cell index clamped)."""
    ny, nx = z.shape
    i0 = min(max(int(fi), 0), nx - 2)
    j0 = min(max(int(fj), 0), ny - 2)
    ti = fi - i0
    tj = fj - j0
    w00 = (1 - ti) * (1 - tj)
    w01 = ti * (1 - tj)
    w10 = (1 - ti) * tj
    w11 = ti * tj
    h = z[j0, i0] * w00 + z[j0, i0 + 1] * w01 + z[j0 + 1, i0] * w10 + z[j0 + 1, i0 + 1] * w11
    sx = gx[j0, i0] * w00 + gx[j0, i0 + 1] * w01 + gx[j0 + 1, i0] * w10 + gx[j0 + 1, i0 + 1] * w11
    sy = gy[j0, i0] * w00 + gy[j0, i0 + 1] * w01 + gy[j0 + 1, i0] * w10 + gy[j0 + 1, i0 + 1] * w11
    return h, sx, sy


SurfaceArgs = tuple[FloatArray, FloatArray, FloatArray, float, float, float, float, float]
"""``(z, gx, gy, x0, y0, dx, dy, zmin)``: a skin surface as the kernels take it (:attr:`SkinSurface.args`)."""


@numba.njit(cache=True)
def skin_sample(surf: SurfaceArgs, scale: float, bx: float, by: float) -> tuple[float, float, float]:
    """Skin height and slopes at body (bx, by) with respiration scale ``scale``; zeros off the map (couch top)."""
    z, gx, gy, x0, y0, dx, dy, zmin = surf
    ny, nx = z.shape
    fi = (bx - x0) / dx
    fj = (by - y0) / dy
    if not (fi >= 0.0 and fi <= nx - 1 and fj >= 0.0 and fj <= ny - 1):
        return 0.0, 0.0, 0.0
    h, sx, sy = surface_cell(z, gx, gy, fi, fj)
    return zmin + scale * (h - zmin), scale * sx, scale * sy


@numba.njit(cache=True)
def skin_samples(surf: SurfaceArgs, bx: FloatArray, by: FloatArray, out_h: FloatArray, out_sx: FloatArray,
                 out_sy: FloatArray) -> None:
    """:func:`surface_cell` at many body points (flat arrays), without respiration; zeros off the map."""
    z, gx, gy, x0, y0, dx, dy, _ = surf
    ny, nx = z.shape
    for k in range(bx.shape[0]):
        fi = (bx[k] - x0) / dx
        fj = (by[k] - y0) / dy
        if not (fi >= 0.0 and fi <= nx - 1 and fj >= 0.0 and fj <= ny - 1):
            out_h[k] = 0.0
            out_sx[k] = 0.0
            out_sy[k] = 0.0
        else:
            out_h[k], out_sx[k], out_sy[k] = surface_cell(z, gx, gy, fi, fj)


@dataclass(frozen=True)
class SkinSurface:
    """A heightmap with its precomputed slopes, for the kernels above."""

    hm: HeightMap
    gx: FloatArray
    gy: FloatArray
    zmin: float
    zmax: float

    @classmethod
    def of(cls, hm: HeightMap) -> SkinSurface:
        gy, gx = np.gradient(hm.z, hm.dy, hm.dx)
        return cls(hm, np.ascontiguousarray(gx), np.ascontiguousarray(gy), float(hm.z.min()), float(hm.z.max()))

    @property
    def z(self) -> FloatArray:
        return self.hm.z

    @property
    def args(self) -> SurfaceArgs:
        """The surface as the kernels take it: ``(z, gx, gy, x0, y0, dx, dy, zmin)``."""
        hm = self.hm
        return (hm.z, self.gx, self.gy, float(hm.x0), float(hm.y0), float(hm.dx), float(hm.dy), self.zmin)

    def sample(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Height and slopes at body points ``(x, y)`` (any matching shapes), without respiration."""
        xa, ya = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        shape = xa.shape
        bx = np.ascontiguousarray(xa.reshape(-1))
        by = np.ascontiguousarray(ya.reshape(-1))
        h, sx, sy = np.empty(bx.size), np.empty(bx.size), np.empty(bx.size)
        skin_samples(self.args, bx, by, h, sx, sy)
        return h.reshape(shape), sx.reshape(shape), sy.reshape(shape)


@numba.njit(cache=True)
def face_gaps(xpos: FloatArray, xmat: FloatArray, pts: FloatArray, T_bw: FloatArray, surf: SurfaceArgs,
              scale: float, breathing: bool, out: FloatArray) -> None:
    """Height above the skin along the body vertical (m, < 0 indenting) of the probe-frame points ``pts`` (n×3)
    of a probe at MuJoCo pose ``(xpos, xmat)`` (world), with ``T_bw`` the body-from-world transform; the skin
    with respiration ``scale`` when ``breathing`` (else its resting height). One pass for
    :meth:`rus_gym.world.scene.Scene.face_gap`, the per-scanline coupling read every control period."""
    z, gx, gy, x0, y0, dx, dy, zmin = surf
    ny, nx = z.shape
    for k in range(pts.shape[0]):
        wx = xmat[0] * pts[k, 0] + xmat[1] * pts[k, 1] + xmat[2] * pts[k, 2] + xpos[0]
        wy = xmat[3] * pts[k, 0] + xmat[4] * pts[k, 1] + xmat[5] * pts[k, 2] + xpos[1]
        wz = xmat[6] * pts[k, 0] + xmat[7] * pts[k, 1] + xmat[8] * pts[k, 2] + xpos[2]
        bx = T_bw[0, 0] * wx + T_bw[0, 1] * wy + T_bw[0, 2] * wz + T_bw[0, 3]
        by = T_bw[1, 0] * wx + T_bw[1, 1] * wy + T_bw[1, 2] * wz + T_bw[1, 3]
        bz = T_bw[2, 0] * wx + T_bw[2, 1] * wy + T_bw[2, 2] * wz + T_bw[2, 3]
        fi = (bx - x0) / dx
        fj = (by - y0) / dy
        h = 0.0
        if fi >= 0.0 and fi <= nx - 1 and fj >= 0.0 and fj <= ny - 1:
            h, _, _ = surface_cell(z, gx, gy, fi, fj)
            if breathing:
                h = zmin + scale * (h - zmin)
        elif breathing:
            h = zmin + scale * (0.0 - zmin)
        out[k] = bz - h
