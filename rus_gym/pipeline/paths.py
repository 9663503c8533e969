"""Scan paths of Tang et al. 2024, section 2.3.1 (Fig. 7A, B, E; Eq. 6–8) and the fit errors of 3.2.

Path planes are vertical planes (containing the camera Z axis) parallel to the ROI's longer edge,
spaced evenly along its shorter edge no further apart than ``d − c`` (probe width d, overlap c); the first
passes through G1 and the last through the opposite edge (so G1 starts and G4 ends the scan, Tang 2.2.3 i).
Each slice holds the cloud points within ``±c/2`` of its plane (0.8 mm wide slices in section 3.2) between
the ROI's two long-edge ends. A third-order NURBS with 20 control points and unit weights (Eq. 6 with
``w_i = 1``, i.e. a cubic B-spline) is fitted to each slice by least squares (Eq. 7). Paths run in
boustrophedon order (Fig. 7E): every second path is reversed. Path points are taken at equal arc length
(Fig. 7B).

Choices where the paper is silent: the curve parameter ``t ∈ [0, 1]`` of a slice point is its normalised
position along the path direction (a slice is a graph over that coordinate), the knot vector is clamped and
uniform (Eq. 8 is the uniform cubic basis), and a small second-difference penalty on the control points
(``λ = 0.01`` relative to the mean diagonal of the normal matrix) is added to Eq. 7. It keeps the system
regular and the curve smooth where a knot span holds few points: with ~35 points per 0.8 mm slice (two
150k-point views) the bare least squares swung 45 mm off the skin between points, λ = 0.01 keeps it within
2.2 mm of the true surface at 1 mm depth noise while raising the fit RMSE by < 0.1 mm.
:meth:`NurbsPath.to_geomdl` gives the same curve as a geomdl NURBS object.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import BSpline
from scipy.spatial import cKDTree

from rus_gym.errors import DegenerateInputError
from rus_gym.pipeline._checks import points3, positive

__all__ = [
    "DEGREE",
    "N_CONTROL_POINTS",
    "FitErrors",
    "NurbsPath",
    "PathSlice",
    "equal_arc_points",
    "fit_errors",
    "fit_nurbs_path",
    "path_slices",
]

DEGREE = 3
"""Third-order (cubic) NURBS, Eq. 6 and 8."""
N_CONTROL_POINTS = 20
"""Tang 3.2: 20 control points per path, all weights 1."""


@dataclass(frozen=True)
class PathSlice:
    """The points of one path slice and its plane (camera frame)."""

    points: NDArray[np.float64]
    """Slice points (N×3), sorted along ``direction``."""
    origin: NDArray[np.float64]
    """Start of the path line in XOY (2,), on the ROI edge through G1 (or its parallel)."""
    direction: NDArray[np.float64]
    """Unit path direction in XOY (2,), G1 → G2 for the first path."""
    length: float
    """Path length in XOY between the ROI edges (m)."""
    half_width: float
    """Half width of the slice actually used (m): ``c/2`` unless widened (see :func:`path_slices`)."""


@dataclass(frozen=True)
class NurbsPath:
    """A fitted path: cubic NURBS with unit weights (Eq. 6) over ``t ∈ [0, 1]``."""

    control_points: NDArray[np.float64]
    """P_i (n×3)."""
    knots: NDArray[np.float64]
    """Clamped uniform knot vector (n + 4,)."""
    degree: int = DEGREE

    @property
    def weights(self) -> NDArray[np.float64]:
        """w_i = 1 (Tang 3.2)."""
        return np.ones(len(self.control_points))

    def evaluate(self, t: ArrayLike) -> NDArray[np.float64]:
        """P(t) of Eq. 6 (…×3)."""
        tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
        return BSpline(self.knots, self.control_points, self.degree, extrapolate=False)(tt)

    def derivative(self, t: ArrayLike) -> NDArray[np.float64]:
        """dP/dt (…×3)."""
        tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
        return BSpline(self.knots, self.control_points, self.degree).derivative()(tt)

    def reversed(self) -> NurbsPath:
        """The same curve traversed from ``t = 1`` to ``t = 0`` (boustrophedon return leg)."""
        return NurbsPath(self.control_points[::-1].copy(), (1.0 - self.knots[::-1]).copy(), self.degree)

    def to_geomdl(self) -> Any:
        """The curve as a ``geomdl.NURBS.Curve`` (Tang implemented the fit with geomdl)."""
        from geomdl import NURBS

        c = NURBS.Curve()
        c.degree = self.degree
        c.ctrlpts = self.control_points.tolist()
        c.weights = [1.0] * len(self.control_points)
        c.knotvector = self.knots.tolist()
        return c


def _clamped_knots(n_ctrl: int, degree: int) -> NDArray[np.float64]:
    inner = np.linspace(0.0, 1.0, n_ctrl - degree + 1)
    return np.concatenate([np.zeros(degree), inner, np.ones(degree)])


def fit_nurbs_path(
    points: ArrayLike,
    direction: ArrayLike | None = None,
    n_control_points: int = N_CONTROL_POINTS,
    smoothing: float = 1e-2,
) -> NurbsPath:
    """Eq. 7: least-squares cubic NURBS (unit weights) through slice points (N×3).

    ``direction`` (2,) or (3,): the path direction whose normalised coordinate is the parameter t; if
    omitted, the principal axis of the points. Needs at least ``n_control_points`` points.
    """
    p = points3(points, "points", 1)
    if not (isinstance(n_control_points, int) and n_control_points > DEGREE):
        raise ValueError(
            f"n_control_points={n_control_points!r} is not allowed; allowed: an integer > {DEGREE}"
        )
    if p.shape[0] < n_control_points:
        raise DegenerateInputError(
            f"the slice has {p.shape[0]} points, fewer than n_control_points={n_control_points}; "
            "use a denser cloud or a wider slice"
        )
    c = p.mean(axis=0)
    if direction is None:
        dvec = np.linalg.svd(p - c, full_matrices=False)[2][0]
    else:
        dv = np.asarray(direction, dtype=np.float64).ravel()
        dvec = np.append(dv, 0.0) if dv.size == 2 else dv
    dvec = dvec / np.linalg.norm(dvec)
    s = (p - c) @ dvec
    span = s.max() - s.min()
    if span < 1e-6:
        raise DegenerateInputError("slice points do not extend along the path direction")
    t = (s - s.min()) / span
    knots = _clamped_knots(n_control_points, DEGREE)
    N = BSpline.design_matrix(t, knots, DEGREE).toarray()
    NtN = N.T @ N
    D2 = np.diff(np.eye(n_control_points), n=2, axis=0)
    lam = smoothing * np.trace(NtN) / n_control_points
    ctrl = np.linalg.solve(NtN + lam * (D2.T @ D2), N.T @ p)
    return NurbsPath(ctrl, knots)


@dataclass(frozen=True)
class FitErrors:
    """Section 3.2: errors of slice points to their nearest curve smoothing points (metres, m² for MSE)."""

    mse: float
    rmse: float
    max: float


def fit_errors(points: ArrayLike, path: NurbsPath, n_samples: int = 4000) -> FitErrors:
    """Euclidean distance of every slice point to the nearest of ``n_samples`` curve points (Tang 3.2)."""
    p = points3(points, "points", 1)
    curve = path.evaluate(np.linspace(0.0, 1.0, int(n_samples)))
    d, _ = cKDTree(curve).query(p)
    mse = float(np.mean(d**2))
    return FitErrors(mse=mse, rmse=float(np.sqrt(mse)), max=float(d.max()))


def path_slices(
    points_camera: ArrayLike,
    corners: ArrayLike,
    probe_width: float = 0.020,
    overlap: float = 0.0008,
    n_paths: int | None = None,
    min_points: int = 0,
) -> list[PathSlice]:
    """Tang 2.3.1 / Fig. 7A: the slices of the ROI (corners G1…G4, 4×2) in boustrophedon order.

    Spacing ``≤ probe_width − overlap`` (d − c) across the short edge; slice half width ``overlap / 2``
    (c/2). ``n_paths`` overrides the count (section 3.2 uses 8). Points outside the ROI along the path are
    dropped; each slice is sorted along its direction of travel.

    ``min_points`` (our addition, 0 = off): a slice holding fewer points is widened in steps of ``c/4`` up
    to half the path spacing, so a sparse or grid-aligned cloud (an RGB-D pixel grid whose rows fall
    between the planes of a 0.8 mm slice) still yields a curve; :attr:`PathSlice.half_width` reports it.
    """
    p = points3(points_camera, "points_camera", 1)
    g = np.asarray(corners, dtype=np.float64)
    if g.shape != (4, 2):
        raise ValueError(f"corners must be the 4×2 array G1, G2, G3, G4, got shape {g.shape}")
    d = positive("probe_width", probe_width)
    c = positive("overlap", overlap)
    if c >= d:
        raise ValueError(f"overlap={overlap!r} must be smaller than probe_width={probe_width!r} (d − c > 0)")
    e12, e13 = g[1] - g[0], g[2] - g[0]
    if np.linalg.norm(e12) >= np.linalg.norm(e13):
        long_edge, short_edge, start = e12, e13, g[0]
    else:
        long_edge, short_edge, start = e13, e12, g[0]
    u = long_edge / np.linalg.norm(long_edge)
    nrm = np.array([-u[1], u[0]])
    extent = float(short_edge @ nrm)
    if extent < 0:
        nrm, extent = -nrm, -extent
    if n_paths is None:
        n = int(np.ceil(extent / (d - c) - 1e-9)) + 1
    else:
        if not (isinstance(n_paths, int) and n_paths >= 1):
            raise ValueError(f"n_paths={n_paths!r} is not allowed; allowed: an integer >= 1")
        n = n_paths
    offsets = np.linspace(0.0, extent, n) if n > 1 else np.array([0.5 * extent])
    # along-path coordinate of the ROI edges at each offset (the ROI may be a parallelogram)
    shear = float(short_edge @ u) / extent if extent > 0 else 0.0
    length = float(np.linalg.norm(long_edge))
    rel = p[:, :2] - start
    across = rel @ nrm
    along = rel @ u
    out: list[PathSlice] = []
    spacing = extent / (n - 1) if n > 1 else extent
    hw_max = max(c / 2, spacing / 2)
    for k, off in enumerate(offsets):
        s0 = shear * off
        inside = (along >= s0) & (along <= s0 + length)
        hw = c / 2
        while True:
            idx = np.flatnonzero(inside & (np.abs(across - off) <= hw))
            if idx.size >= min_points or hw >= hw_max:
                break
            hw = min(hw + c / 4, hw_max)
        origin = start + off * nrm + s0 * u
        direction = u.copy()
        key = along[idx]
        if k % 2 == 1:  # boustrophedon: every second path runs back
            origin = origin + length * u
            direction = -u
            key = -key
        order = idx[np.argsort(key, kind="stable")]
        out.append(
            PathSlice(points=p[order], origin=origin, direction=direction, length=length, half_width=hw)
        )
    return out


def equal_arc_points(
    path: NurbsPath, spacing: float = 0.005, n_samples: int = 2000
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Fig. 7B: path points at equal arc length ``spacing`` (m) along the curve, with unit tangents.

    The last point is the curve's end; the arc length is integrated on ``n_samples`` samples.
    """
    h = positive("spacing", spacing)
    t = np.linspace(0.0, 1.0, int(n_samples))
    xyz = path.evaluate(t)
    seg = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(s[-1])
    if total < 1e-9:
        raise DegenerateInputError("the path has zero length")
    n = max(2, int(np.floor(total / h + 1e-9)) + 1)
    targets = np.minimum(np.arange(n) * h, total)
    if targets[-1] < total - 1e-9:
        targets = np.append(targets, total)
    tq = np.interp(targets, s, t)
    pts = path.evaluate(tq)
    tan = path.derivative(tq)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    return pts, tan
