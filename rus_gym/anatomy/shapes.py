"""A scene of implicit shapes (the input of :mod:`rus_gym.anatomy.raster`) and helpers to build one.

Shapes are added in painting order in an *anatomical* frame, then :meth:`Scene.finalise` applies a rigid
posture transform (roll about +y, yaw about +z; see :class:`~rus_gym.anatomy.params.SubjectParams`) and
computes each shape's body-frame bounding box.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.raster import CAPSULE, ELLIPSOID, ROW, SUPERELLIPSOID, TRUNK, rank_table
from rus_gym.anatomy.tissues import tissue_table

__all__ = ["Scene", "frame_from_axis", "masks"]

FloatArray = NDArray[np.float64]


def masks(*ranks: int) -> int:
    """Bit mask of the ranks a shape may overwrite."""
    m = 0
    for r in ranks:
        m |= 1 << r
    return m


def frame_from_axis(axis: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """Rotation whose local +y is ``axis`` and whose local +z is as close to ``up`` as possible."""
    y = np.asarray(axis, dtype=np.float64)
    y = y / np.linalg.norm(y)
    u = np.asarray(up, dtype=np.float64)
    z = u - (u @ y) * y
    if np.linalg.norm(z) < 1e-9:
        z = np.array([1.0, 0.0, 0.0]) - y[0] * y
    z = z / np.linalg.norm(z)
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


class Scene:
    """Ordered shapes with labels and overwrite masks, plus the trunk profile they may refer to."""

    def __init__(self) -> None:
        self.rows: list[FloatArray] = []
        self.names: list[str] = []
        self.profile: FloatArray = np.zeros((6, 2))
        self.profile[0] = (0.0, 1.0)
        self.profile[4] = 1.0
        self._final: FloatArray | None = None

    def _add(
        self,
        kind: int,
        tissue: str,
        mask: int,
        centre: ArrayLike,
        R: ArrayLike | None,
        size: Sequence[float],
        expo: Sequence[float] = (2.0, 2.0, 2.0),
        surface: bool = False,
        name: str = "",
    ) -> int:
        positive = size[:2] if kind == CAPSULE else (() if kind == TRUNK else size)
        if any(not s > 0 for s in positive):
            raise ValueError(f"shape {name or tissue!r} has a non-positive size {list(size)}")
        row = np.zeros(ROW)
        row[0] = kind
        row[1] = tissue_table().label(tissue)
        row[2] = mask
        row[3:6] = np.asarray(centre, dtype=np.float64)
        row[6:15] = (np.eye(3) if R is None else np.asarray(R, dtype=np.float64)).reshape(9)
        row[15:18] = size
        row[18:21] = expo
        row[21] = 1.0 if surface else 0.0
        self.rows.append(row)
        self.names.append(name or tissue)
        self._final = None
        return len(self.rows) - 1

    def ellipsoid(
        self,
        tissue: str,
        mask: int,
        centre: ArrayLike,
        semi: Sequence[float],
        R: ArrayLike | None = None,
        surface: bool = False,
        name: str = "",
    ) -> int:
        """Σ (pᵢ/aᵢ)² ≤ 1 in the local frame (R maps local to anatomical)."""
        return self._add(ELLIPSOID, tissue, mask, centre, R, semi, surface=surface, name=name)

    def superellipsoid(
        self,
        tissue: str,
        mask: int,
        centre: ArrayLike,
        semi: Sequence[float],
        expo: Sequence[float],
        R: ArrayLike | None = None,
        surface: bool = False,
        name: str = "",
    ) -> int:
        """|x/a|^p + |y/b|^q + |z/c|^r ≤ 1 (exponents ≥ 1 keep it convex)."""
        if min(expo) < 1.0:
            raise ValueError(f"superellipsoid exponents must be ≥ 1 (convex), got {list(expo)}")
        return self._add(SUPERELLIPSOID, tissue, mask, centre, R, semi, expo, surface=surface, name=name)

    def capsule(
        self,
        tissue: str,
        mask: int,
        p0: ArrayLike,
        p1: ArrayLike,
        radius: float,
        surface: bool = False,
        name: str = "",
    ) -> int:
        """Points within ``radius`` of the segment p0–p1."""
        a = np.asarray(p0, dtype=np.float64)
        b = np.asarray(p1, dtype=np.float64)
        L = float(np.linalg.norm(b - a))
        R = frame_from_axis(b - a) if L > 1e-9 else np.eye(3)
        return self._add(
            CAPSULE,
            tissue,
            mask,
            0.5 * (a + b),
            R,
            (max(L / 2, 1e-9), radius, 0.0),
            surface=surface,
            name=name,
        )

    def polyline(
        self, tissue: str, mask: int, points: Iterable[ArrayLike], radius: float, name: str = ""
    ) -> list[int]:
        """A tube along a polyline as consecutive capsules."""
        pts = [np.asarray(p, dtype=np.float64) for p in points]
        return [
            self.capsule(tissue, mask, pts[k], pts[k + 1], radius, name=name) for k in range(len(pts) - 1)
        ]

    def set_profile(
        self,
        y: ArrayLike,
        a: ArrayLike,
        bt: ArrayLike,
        bb: ArrayLike,
        fat_factor: ArrayLike | None = None,
        medial_fat: ArrayLike | None = None,
    ) -> None:
        """Trunk profile: stations y (increasing), half-width a, anterior / posterior half-depths, the
        local multiplier of the subcutaneous fat thickness (default 1) and the fraction d of the anterior
        fat missing at the midline in layers with a medial width (default 0; see :meth:`trunk`)."""
        ys = np.asarray(y, dtype=np.float64)
        if np.any(np.diff(ys) <= 0):
            raise ValueError("trunk profile stations y must increase strictly")
        ff = np.ones_like(ys) if fat_factor is None else np.asarray(fat_factor, dtype=np.float64)
        md = np.zeros_like(ys) if medial_fat is None else np.asarray(medial_fat, dtype=np.float64)
        if np.any((md < 0) | (md >= 1)):
            raise ValueError(f"medial_fat must lie in [0, 1), got {md.tolist()}")
        self.profile = np.stack([ys, np.asarray(a, float), np.asarray(bt, float), np.asarray(bb, float), ff, md])

    def fat_factor(self, y: float) -> float:
        """Multiplier of the subcutaneous fat thickness at station y."""
        return float(np.interp(y, self.profile[0], self.profile[4]))

    def medial_fat(self, x: float, y: float, width: float) -> float:
        """Multiplier ``1 − d(y) exp(−(x/width)²)`` of the anterior fat at (x, y) in a medial layer."""
        d = float(np.interp(y, self.profile[0], self.profile[5]))
        return 1.0 - d * float(np.exp(-((x / width) ** 2))) if width > 0 else 1.0

    def trunk(
        self,
        tissue: str,
        mask: int,
        inset: float,
        y_lo: float,
        y_hi: float,
        fat: float = 0.0,
        surface: bool = False,
        name: str = "",
        medial_width: float = 0.0,
    ) -> int:
        """The trunk layer ``inset + fat · fat_factor(y)`` metres under the skin, between y_lo and y_hi;
        with ``medial_width`` w > 0 the fat term of its anterior half is thinned towards the midline by
        :meth:`medial_fat` (the profile's d(y))."""
        i = self._add(
            TRUNK,
            tissue,
            mask,
            (0.0, 0.0, 0.0),
            None,
            (max(inset, 0.0), y_lo, y_hi),
            surface=surface,
            name=name,
        )
        self.rows[i][18] = fat
        self.rows[i][22] = max(medial_width, 0.0)
        return i

    # ---------------------------------------------------------------------------------------------------

    def trunk_section(self, y: float, inset: float = 0.0) -> tuple[float, float, float]:
        """(a, bt, zc) of the trunk at station y (anatomical frame), semi-axes shrunk by ``inset``."""
        p = self.profile
        a = float(np.interp(y, p[0], p[1])) - inset
        bt = float(np.interp(y, p[0], p[2])) - inset
        zc = float(np.interp(y, p[0], p[3]))
        return a, bt, zc

    def finalise(self, R_posture: ArrayLike | None = None) -> FloatArray:
        """Apply the posture rotation and compute bounding boxes; returns the (n, ROW) array."""
        Rp = np.eye(3) if R_posture is None else np.asarray(R_posture, dtype=np.float64)
        out = np.array(self.rows) if self.rows else np.zeros((0, ROW))
        for row in out:
            R = Rp @ row[6:15].reshape(3, 3)
            c = Rp @ row[3:6]
            row[3:6] = c
            row[6:15] = R.reshape(9)
            kind = int(row[0])
            if kind == ELLIPSOID:
                e = np.sqrt(((R * row[15:18]) ** 2).sum(axis=1))
                lo, hi = c - e, c + e
            elif kind == CAPSULE:
                h, r = row[15], row[16]
                a, b = c - R[:, 1] * h, c + R[:, 1] * h
                lo, hi = np.minimum(a, b) - r, np.maximum(a, b) + r
            else:
                if kind == SUPERELLIPSOID:
                    ext = row[15:18]
                    cen = np.zeros(3)
                else:
                    p = self.profile
                    y_lo, y_hi = row[16], row[17]
                    ext = np.array([p[1].max(), 0.5 * (y_hi - y_lo), (p[3] + p[2]).max()])
                    cen = np.array([0.0, 0.5 * (y_lo + y_hi), 0.0])
                corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
                if kind == TRUNK:
                    corners = corners * np.array([ext[0], ext[1], 0.5 * ext[2]]) + np.array(
                        [0, 0, 0.5 * ext[2]]
                    )
                    pts = (corners + cen) @ R.T + c
                else:
                    pts = (corners * ext + cen) @ R.T + c
                lo, hi = pts.min(axis=0) - 1e-6, pts.max(axis=0) + 1e-6
            row[24:27] = lo
            row[27:30] = hi
        self._final = out
        return out

    @property
    def prims(self) -> FloatArray:
        if self._final is None:
            self.finalise()
        assert self._final is not None
        return self._final

    def bounds(self, surface_only: bool = True) -> tuple[FloatArray, FloatArray]:
        """Body-frame bounding box of the (surface) shapes."""
        P = self.prims
        sel = P[:, 21] > 0 if surface_only else np.ones(len(P), bool)
        return P[sel, 24:27].min(axis=0), P[sel, 27:30].max(axis=0)

    def regions(self) -> dict[str, FloatArray]:
        """Body-frame boxes (2, 3) of the shapes by name."""
        P = self.prims
        names = np.array(self.names)
        out: dict[str, FloatArray] = {}
        for nm in dict.fromkeys(self.names):
            sel = names == nm
            out[nm] = np.stack([P[sel, 24:27].min(axis=0), P[sel, 27:30].max(axis=0)])
        return out

    def subset(self, keep: Iterable[bool]) -> Scene:
        """A new scene with the rows selected by ``keep`` (same profile), not yet finalised."""
        out = Scene()
        out.profile = self.profile.copy()
        for row, name, k in zip(self.rows, self.names, keep):
            if k:
                out.rows.append(row.copy())
                out.names.append(name)
        return out

    def relabel(self, index: int, tissue: str, mask: int | None = None) -> None:
        """Change the tissue (and optionally the mask) of row ``index``."""
        self.rows[index][1] = tissue_table().label(tissue)
        if mask is not None:
            self.rows[index][2] = mask
        self._final = None

    @staticmethod
    def ranks() -> NDArray[np.uint8]:
        return rank_table()
