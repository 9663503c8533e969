"""Input validation shared by the pipeline modules (internal)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import DegenerateInputError


def points3(points: ArrayLike, name: str, min_count: int = 1) -> NDArray[np.float64]:
    """Return ``points`` as a finite float64 N×3 array with at least ``min_count`` rows."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"{name} must be an N×3 array of points in metres, got shape {p.shape}")
    if p.shape[0] < min_count:
        raise DegenerateInputError(f"{name} has {p.shape[0]} points; allowed: at least {min_count}")
    bad = ~np.all(np.isfinite(p), axis=1)
    if bad.any():
        raise ValueError(
            f"{name} contains {int(bad.sum())} non-finite (NaN/inf) points, first at row "
            f"{int(np.flatnonzero(bad)[0])}; allowed: finite coordinates (drop invalid depth pixels first)"
        )
    return p


def positive(name: str, value: float, allow_zero: bool = False, unit: str = "m") -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}={value!r} is not allowed; allowed: a finite number {rel} ({unit})")
    return v
