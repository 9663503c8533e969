"""Label volumes and height maps in the body frame — the data contract between anatomy, ultrasound and world.

Body frame (``shared/DESIGN.md``, MORUSS II-C-1): origin on the couch (table) top surface, on the body's
midline, at the level of the sternal notch; x transversal towards the subject's **left**, y longitudinal
towards the **head**, z sagittal **up** (anterior for a supine subject). Right-handed. Metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["HeightMap", "LabelVolume"]


@dataclass(frozen=True, eq=False)
class LabelVolume:
    """A uint8 label volume on a regular grid in the body frame.

    Voxel ``labels[i, j, k]`` is centred at ``origin + (i, j, k) * spacing`` (x, y, z order). Labels are
    those of :mod:`rus_gym.anatomy.tissues`.
    """

    labels: NDArray[np.uint8]  # (nx, ny, nz)
    spacing: NDArray[np.float64]  # (3,) m
    origin: NDArray[np.float64]  # (3,) m, centre of voxel (0, 0, 0)
    name: str = ""

    def __post_init__(self) -> None:
        lab = self.labels
        if not isinstance(lab, np.ndarray) or lab.ndim != 3 or lab.dtype != np.uint8:
            raise ValueError(
                f"labels must be a 3-D uint8 array, got {type(lab).__name__} "
                f"{getattr(lab, 'shape', None)} {getattr(lab, 'dtype', None)}"
            )
        sp = np.asarray(self.spacing, dtype=np.float64)
        org = np.asarray(self.origin, dtype=np.float64)
        if sp.shape != (3,) or not np.all(np.isfinite(sp)) or np.any(sp <= 0):
            raise ValueError(f"spacing must be 3 positive finite numbers in metres, got {sp.tolist()}")
        if org.shape != (3,) or not np.all(np.isfinite(org)):
            raise ValueError(f"origin must be 3 finite numbers in metres, got {org.tolist()}")
        object.__setattr__(self, "spacing", sp)
        object.__setattr__(self, "origin", org)

    @property
    def shape(self) -> tuple[int, int, int]:
        s = self.labels.shape
        return (s[0], s[1], s[2])

    @property
    def extent(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(lower, upper) corners of the voxel centres, metres."""
        return self.origin, self.origin + (np.array(self.shape) - 1) * self.spacing

    def index_of(self, points: ArrayLike) -> NDArray[np.int64]:
        """Nearest voxel indices of body-frame points (N×3), clipped to the volume."""
        p = np.asarray(points, dtype=np.float64)
        idx = np.rint((p - self.origin) / self.spacing).astype(np.int64)
        return np.clip(idx, 0, np.array(self.shape) - 1)

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether body-frame points (N×3) fall inside the volume's voxel grid."""
        p = np.asarray(points, dtype=np.float64)
        f = (p - self.origin) / self.spacing
        return np.all((f >= -0.5) & (f <= np.array(self.shape) - 0.5), axis=-1)

    def sample(self, points: ArrayLike, outside: int = 0) -> NDArray[np.uint8]:
        """Nearest-neighbour labels at body-frame points (…×3); ``outside`` where a point is off the grid."""
        p = np.asarray(points, dtype=np.float64)
        flat = p.reshape(-1, 3)
        idx = self.index_of(flat)
        out = self.labels[idx[:, 0], idx[:, 1], idx[:, 2]]
        out = np.where(self.contains(flat), out, np.uint8(outside)).astype(np.uint8)
        return out.reshape(p.shape[:-1])


@dataclass(frozen=True, eq=False)
class HeightMap:
    """Skin height above the couch, ``z[j, i]`` at ``x = x0 + i*dx``, ``y = y0 + j*dy`` (row = y).

    Zero where no body lies on the couch. This is what MuJoCo's heightfield and the depth camera see.
    """

    z: NDArray[np.float64]  # (ny, nx), metres above the couch top
    x0: float
    y0: float
    dx: float
    dy: float

    def __post_init__(self) -> None:
        z = np.asarray(self.z, dtype=np.float64)
        if z.ndim != 2 or min(z.shape) < 2 or not np.all(np.isfinite(z)):
            raise ValueError(f"z must be a finite 2-D array of at least 2×2, got shape {z.shape}")
        if not (self.dx > 0 and self.dy > 0):
            raise ValueError(f"dx, dy must be positive, got {self.dx}, {self.dy}")
        object.__setattr__(self, "z", z)

    @property
    def shape(self) -> tuple[int, int]:
        return (self.z.shape[0], self.z.shape[1])

    @property
    def size_xy(self) -> tuple[float, float]:
        """Extent (x, y) in metres from the first to the last sample."""
        return ((self.z.shape[1] - 1) * self.dx, (self.z.shape[0] - 1) * self.dy)

    def height_at(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Bilinear skin height at body-frame (x, y); 0 outside the map."""
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        fi = (xa - self.x0) / self.dx
        fj = (ya - self.y0) / self.dy
        ny, nx = self.z.shape
        inside = (fi >= 0) & (fi <= nx - 1) & (fj >= 0) & (fj <= ny - 1)
        i0 = np.clip(np.floor(fi).astype(np.int64), 0, nx - 2)
        j0 = np.clip(np.floor(fj).astype(np.int64), 0, ny - 2)
        ti = np.clip(fi - i0, 0.0, 1.0)
        tj = np.clip(fj - j0, 0.0, 1.0)
        z = self.z
        h = (z[j0, i0] * (1 - ti) * (1 - tj) + z[j0, i0 + 1] * ti * (1 - tj)
             + z[j0 + 1, i0] * (1 - ti) * tj + z[j0 + 1, i0 + 1] * ti * tj)
        return np.where(inside, h, 0.0)

    def normal_at(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Upward unit surface normals (…×3) from central differences of the bilinear height."""
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        gx = (self.height_at(xa + self.dx, ya) - self.height_at(xa - self.dx, ya)) / (2 * self.dx)
        gy = (self.height_at(xa, ya + self.dy) - self.height_at(xa, ya - self.dy)) / (2 * self.dy)
        n = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)
