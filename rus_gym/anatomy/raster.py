"""Column rasteriser of implicit convex shapes into uint8 label volumes (numba).

Every shape is convex, so a vertical line ``p(t) = (x, y, 0) + t e_z`` of the body frame meets it in one
interval ``[t0, t1]`` of heights. The rasteriser computes that interval per voxel column (analytically
for ellipsoids, capsules and the trunk; by convex minimisation and bisection for superellipsoids) and
fills the voxels of the column between ``t0`` and ``t1``. Cost grows with the number of *columns* in a
shape's bounding box, not voxels, which is what keeps a 0.5 mm window fast.

Painter's rule with ranks: each shape carries a bit mask of the *ranks* it may overwrite; a voxel is
written only where ``mask >> rank[current label] & 1``. Ranks (see :data:`RANK_OF`): air 0, skin 1,
fat 2, muscle 3, body filler (soft tissue, phantom matrix) 4, organs and inclusions 5, bone 6. So
skin/fat/muscle layers of overlapping limbs union correctly ("deepen"), organs stay inside the body and
bones cut through organs.

Shapes (local frame ``p_local = Rᵀ (p − c)``), one row of :data:`ROW` float64 values each:

* ``ELLIPSOID``: Σ (pᵢ/aᵢ)² ≤ 1;
* ``CAPSULE``: distance to the segment from (0, −h, 0) to (0, h, 0) ≤ r;
* ``SUPERELLIPSOID``: |x/a|^p + |y/b|^q + |z/c|^r ≤ 1 (convex for exponents ≥ 1, so f is convex
  along any line);
* ``TRUNK``: a generalised cylinder along local y whose cross-section at height y is an anterior
  half-ellipse (half-width a(y), half-depth bt(y)) over a posterior one (a(y), bb(y)), centred at
  z = bb(y) so the back rests on the couch; the profile is piecewise linear in y and each layer shrinks
  all three semi-axes by its inset ``fixed + fat · fat_factor(y)`` (subcutaneous fat is thicker over
  the abdomen than over the chest). A layer with a medial width ``w`` (row 22) thins the fat term of
  its anterior half towards the midline, ``× (1 − d(y) exp(−(x/w)²))`` with d(y) the profile's sixth
  row (the presternal fat is thinner than the pectoral, see :mod:`rus_gym.anatomy.model`).
"""

from __future__ import annotations

from typing import Final

import numba as nb
import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.tissues import tissue_table

__all__ = [
    "CAPSULE",
    "ELLIPSOID",
    "RANK_OF",
    "ROW",
    "SUPERELLIPSOID",
    "TRUNK",
    "column_tops",
    "rank_table",
    "rasterise",
]

ELLIPSOID: Final = 0
CAPSULE: Final = 1
SUPERELLIPSOID: Final = 2
TRUNK: Final = 3
ROW: Final = 32
# row layout: 0 type, 1 label, 2 mask, 3:6 centre, 6:15 R (row-major, local→body), 15:18 size,
# 18:21 exponents (TRUNK: 18 fat), 21 surface flag, 22 TRUNK medial width, 23 spare, 24:27 bbox low, 27:30 bbox high

RANK_OF: Final[dict[str, int]] = {
    "air": 0,
    "skin": 1,
    "fat": 2,
    "muscle": 3,
    "soft_tissue": 4,
    "gelatine": 4,
    "water": 4,
    "bone": 6,
    "cartilage": 6,
    "pla": 6,
}
"""Rank of a tissue for the painter's rule; tissues not listed have rank 5 (organs, inclusions)."""


def rank_table() -> NDArray[np.uint8]:
    """Dense rank per label (length 256)."""
    tab = tissue_table()
    r = np.full(256, 5, dtype=np.uint8)
    for name, rank in RANK_OF.items():
        r[tab.label(name)] = rank
    return r


@nb.njit(cache=True, inline="always")
def _quad(A: float, B: float, C: float) -> tuple[float, float]:
    if A < 1e-300:
        return 1.0, -1.0
    disc = B * B - 4.0 * A * C
    if disc < 0.0:
        return 1.0, -1.0
    s = np.sqrt(disc)
    return (-B - s) / (2.0 * A), (-B + s) / (2.0 * A)


@nb.njit(cache=True, inline="always")
def _pw(u: float, p: float) -> tuple[float, float]:
    """|u|^p and its derivative d/du."""
    au = abs(u)
    if au == 0.0:
        return 0.0, 0.0
    if p == 2.0:
        return au * au, 2.0 * u
    v = au ** (p - 1.0)
    return v * au, p * v * (1.0 if u > 0.0 else -1.0)


@nb.njit(cache=True)
def _sq_fd(
    P0: float,
    P1: float,
    P2: float,
    D0: float,
    D1: float,
    D2: float,
    t: float,
    a: float,
    b: float,
    c: float,
    p: float,
    q: float,
    r: float,
) -> tuple[float, float]:
    """f(t) = |x/a|^p + |y/b|^q + |z/c|^r along the line, and df/dt."""
    fu, gu = _pw((P0 + t * D0) / a, p)
    fv, gv = _pw((P1 + t * D1) / b, q)
    fw, gw = _pw((P2 + t * D2) / c, r)
    return fu + fv + fw, gu * D0 / a + gv * D1 / b + gw * D2 / c


@nb.njit(cache=True)
def _sq_newton(
    P0: float,
    P1: float,
    P2: float,
    D0: float,
    D1: float,
    D2: float,
    t: float,
    sgn: float,
    a: float,
    b: float,
    c: float,
    p: float,
    q: float,
    r: float,
) -> float:
    """Newton on f − 1 from outside (f(t) > 1) towards the root on the side ``sgn`` (−1 lower, +1 upper).

    f is convex along the line, so the iterates approach the root monotonically without overshooting;
    if the slope turns the wrong way first, the minimum of f exceeds 1 and the line misses (NaN).
    """
    for _ in range(200):
        f, d = _sq_fd(P0, P1, P2, D0, D1, D2, t, a, b, c, p, q, r)
        if f <= 1.0 + 1e-9:
            return t
        # inwards is +t for the lower root (sgn = −1), −t for the upper: f must fall that way
        if d * sgn <= 0.0:
            return np.nan
        step = (f - 1.0) / d
        t -= step
        if abs(step) < 1e-9:
            return t
    return t


@nb.njit(cache=True)
def _sq_root(
    P0: float,
    P1: float,
    P2: float,
    D0: float,
    D1: float,
    D2: float,
    t: float,
    sgn: float,
    a: float,
    b: float,
    c: float,
    p: float,
    q: float,
    r: float,
) -> float:
    """Root of f = 1 on side ``sgn`` starting outside at ``t`` (NaN if the line misses).

    Far from the shape f ≈ |u|^m grows like a high power and plain Newton crawls, so the first phase
    takes Newton steps on g = f^(1/m) (nearly linear there). A step that lands inside brackets the root
    and the convex, monotone Newton on f finishes from the last outside point; so does a step that
    lands outside with the slope reversed (it jumped over the minimum).
    """
    m = max(p, max(q, r))
    for _ in range(60):
        f, d = _sq_fd(P0, P1, P2, D0, D1, D2, t, a, b, c, p, q, r)
        if f <= 1.0:
            return t
        if d * sgn <= 0.0:
            return np.nan
        g = f ** (1.0 / m)
        dg = g / (m * f) * d
        step = (g - 1.0) / dg
        tn = t - step
        fn, dn = _sq_fd(P0, P1, P2, D0, D1, D2, tn, a, b, c, p, q, r)
        if fn <= 1.0:
            return _sq_newton(P0, P1, P2, D0, D1, D2, t, sgn, a, b, c, p, q, r)
        if dn * sgn <= 0.0:
            # jumped over the minimum: the convex Newton from t decides (root or miss) safely
            return _sq_newton(P0, P1, P2, D0, D1, D2, t, sgn, a, b, c, p, q, r)
        t = tn
        if abs(step) < 1e-9:
            return t
    return _sq_newton(P0, P1, P2, D0, D1, D2, t, sgn, a, b, c, p, q, r)


@nb.njit(cache=True)
def _sq_interval(
    row: NDArray[np.float64],
    P0: float,
    P1: float,
    P2: float,
    D0: float,
    D1: float,
    D2: float,
    h0: float,
    h1: float,
) -> tuple[float, float]:
    a, b, c = row[15], row[16], row[17]
    p, q, r = row[18], row[19], row[20]
    # The shape lies inside the ellipsoid with semi-axes k·(a, b, c), k = 3^max(0, 1/2 − 1/m) (power
    # means: Σ|uᵢ|^pᵢ ≤ 1 implies Σuᵢ² ≤ 3^(1 − 2/m) for m = max pᵢ ≥ 2, and Σuᵢ² ≤ 1 for m ≤ 2): a line
    # missing it misses the shape, and where it hits, its interval brackets the shape's.
    m = max(p, max(q, r))
    k2 = 3.0 ** max(0.0, 1.0 - 2.0 / m)
    ia = 1.0 / (a * a * k2)
    ib = 1.0 / (b * b * k2)
    ic = 1.0 / (c * c * k2)
    e0, e1 = _quad(
        D0 * D0 * ia + D1 * D1 * ib + D2 * D2 * ic,
        2.0 * (P0 * D0 * ia + P1 * D1 * ib + P2 * D2 * ic),
        P0 * P0 * ia + P1 * P1 * ib + P2 * P2 * ic - 1.0,
    )
    if e0 > e1:
        return 1.0, -1.0
    t_lo = max(row[26], e0)
    t_hi = min(row[29], e1)
    if t_lo >= t_hi:
        return 1.0, -1.0
    # lower root: start outside, near the neighbour's root when that start is outside too
    t = t_lo
    if h0 <= h1:
        s = h0 - 0.002
        if s > t_lo and _sq_fd(P0, P1, P2, D0, D1, D2, s, a, b, c, p, q, r)[0] > 1.0:
            t = s
    warm = t > t_lo
    if _sq_fd(P0, P1, P2, D0, D1, D2, t, a, b, c, p, q, r)[0] <= 1.0:
        t0 = t
    elif warm:  # close to the root already: the monotone Newton converges quadratically
        t0 = _sq_newton(P0, P1, P2, D0, D1, D2, t, -1.0, a, b, c, p, q, r)
    else:
        t0 = _sq_root(P0, P1, P2, D0, D1, D2, t, -1.0, a, b, c, p, q, r)
        if np.isnan(t0):
            return 1.0, -1.0
    t = t_hi
    if h0 <= h1:
        s = h1 + 0.002
        if s < t_hi and _sq_fd(P0, P1, P2, D0, D1, D2, s, a, b, c, p, q, r)[0] > 1.0:
            t = s
    warm = t < t_hi
    if _sq_fd(P0, P1, P2, D0, D1, D2, t, a, b, c, p, q, r)[0] <= 1.0:
        t1 = t
    elif warm:
        t1 = _sq_newton(P0, P1, P2, D0, D1, D2, t, 1.0, a, b, c, p, q, r)
    else:
        t1 = _sq_root(P0, P1, P2, D0, D1, D2, t, 1.0, a, b, c, p, q, r)
        if np.isnan(t1):
            return 1.0, -1.0
    return t0, t1


@nb.njit(cache=True)
def _interp(xs: NDArray[np.float64], ys: NDArray[np.float64], x: float) -> float:
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    k = 0
    while xs[k + 1] < x:
        k += 1
    f = (x - xs[k]) / (xs[k + 1] - xs[k])
    return ys[k] * (1.0 - f) + ys[k + 1] * f


@nb.njit(cache=True)
def _interval(
    row: NDArray[np.float64], x: float, y: float, prof: NDArray[np.float64], h0: float = 1.0, h1: float = -1.0
) -> tuple[float, float]:
    """Heights [t0, t1] where the vertical line through (x, y) is inside the shape (t0 > t1: empty).

    ``h0 ≤ h1`` is an optional hint (the interval of a neighbouring column) that warm-starts the
    superellipsoid root search; it never changes the result beyond the solver tolerance.
    """
    kind = int(row[0])
    dx = x - row[3]
    dy = y - row[4]
    dz = -row[5]
    # P = Rᵀ (p0 − c), D = Rᵀ e_z (the third row of R)
    P0 = row[6] * dx + row[9] * dy + row[12] * dz
    P1 = row[7] * dx + row[10] * dy + row[13] * dz
    P2 = row[8] * dx + row[11] * dy + row[14] * dz
    D0 = row[12]
    D1 = row[13]
    D2 = row[14]
    if kind == 0:
        ia = 1.0 / (row[15] * row[15])
        ib = 1.0 / (row[16] * row[16])
        ic = 1.0 / (row[17] * row[17])
        A = D0 * D0 * ia + D1 * D1 * ib + D2 * D2 * ic
        B = 2.0 * (P0 * D0 * ia + P1 * D1 * ib + P2 * D2 * ic)
        C = P0 * P0 * ia + P1 * P1 * ib + P2 * P2 * ic - 1.0
        return _quad(A, B, C)
    if kind == 1:
        h = row[15]
        rr = row[16] * row[16]
        lo = 1e30
        hi = -1e30
        # cylinder part
        A = D0 * D0 + D2 * D2
        if A < 1e-12:
            if rr >= P0 * P0 + P2 * P2:
                c0, c1 = -1e30, 1e30
            else:
                c0, c1 = 1.0, -1.0
        else:
            c0, c1 = _quad(A, 2.0 * (P0 * D0 + P2 * D2), P0 * P0 + P2 * P2 - rr)
        if c0 <= c1:
            if abs(D1) > 1e-12:
                s0 = (-h - P1) / D1
                s1 = (h - P1) / D1
                if s0 > s1:
                    s0, s1 = s1, s0
            elif abs(P1) <= h:
                s0, s1 = -1e30, 1e30
            else:
                s0, s1 = 1.0, -1.0
            c0 = max(c0, s0)
            c1 = min(c1, s1)
            if c0 <= c1:
                lo = min(lo, c0)
                hi = max(hi, c1)
        for sgn in (-1.0, 1.0):
            Q1 = P1 - sgn * h
            e0, e1 = _quad(1.0, 2.0 * (P0 * D0 + Q1 * D1 + P2 * D2), P0 * P0 + Q1 * Q1 + P2 * P2 - rr)
            if e0 <= e1:
                lo = min(lo, e0)
                hi = max(hi, e1)
        if lo > hi:
            return 1.0, -1.0
        return lo, hi
    if kind == 2:
        return _sq_interval(row, P0, P1, P2, D0, D1, D2, h0, h1)
    # TRUNK: the line keeps local y (the posture rotation is about y, then z)
    if row[16] > P1 or row[17] < P1:
        return 1.0, -1.0
    ys = prof[0]
    ffy = _interp(ys, prof[4], P1)
    inset = row[15] + row[18] * ffy
    a0 = _interp(ys, prof[1], P1)
    bt0 = _interp(ys, prof[2], P1)
    a = a0 - inset
    bt = bt0 - inset
    zc = _interp(ys, prof[3], P1)
    bb = zc - inset
    if a <= 0.0 or bt <= 0.0 or bb <= 0.0:
        return 1.0, -1.0
    ia = 1.0 / (a * a)
    lo = 1e30
    hi = -1e30
    Pz = P2 - zc
    A0 = D0 * D0 * ia
    B0 = 2.0 * P0 * D0 * ia
    C0 = P0 * P0 * ia
    # upper half: z_local ≥ zc
    ib = 1.0 / (bt * bt)
    u0, u1 = _quad(A0 + D2 * D2 * ib, B0 + 2.0 * Pz * D2 * ib, C0 + Pz * Pz * ib - 1.0)
    ts = -Pz / D2 if abs(D2) > 1e-12 else -1e30
    w = row[22]
    if w > 0.0 and row[18] > 0.0 and u0 <= u1 and prof.shape[0] > 5:
        # medial thinning of the anterior fat: the inset's fat term times 1 − d(y) exp(−(x/w)²), x the
        # local x where the line leaves the upper half; two fixed-point passes (x moves little)
        dm = _interp(ys, prof[5], P1)
        if dm > 0.0:
            for _ in range(2):
                xl = P0 + u1 * D0
                ins = row[15] + row[18] * ffy * (1.0 - dm * np.exp(-(xl / w) ** 2))
                au = a0 - ins
                bu = bt0 - ins
                if au <= 0.0 or bu <= 0.0:
                    break
                iau = 1.0 / (au * au)
                ibu = 1.0 / (bu * bu)
                v0, v1 = _quad(
                    D0 * D0 * iau + D2 * D2 * ibu,
                    2.0 * P0 * D0 * iau + 2.0 * Pz * D2 * ibu,
                    P0 * P0 * iau + Pz * Pz * ibu - 1.0,
                )
                if v0 > v1:
                    break
                u0, u1 = v0, v1
    if u0 <= u1:
        u0 = max(u0, ts)
        if u0 <= u1:
            lo = min(lo, u0)
            hi = max(hi, u1)
    ib = 1.0 / (bb * bb)
    v0, v1 = _quad(A0 + D2 * D2 * ib, B0 + 2.0 * Pz * D2 * ib, C0 + Pz * Pz * ib - 1.0)
    if v0 <= v1:
        v1 = min(v1, ts)
        if v0 <= v1:
            lo = min(lo, v0)
            hi = max(hi, v1)
    if lo > hi:
        return 1.0, -1.0
    return lo, hi


@nb.njit(cache=True)
def _trunk_layers(
    labels: NDArray[np.uint8],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    rows: NDArray[np.float64],
    prof: NDArray[np.float64],
) -> None:
    """Nested trunk layers on an all-air volume: per column, each layer overwrites its interval."""
    nx, ny, nz = labels.shape
    lo = rows[0, 24:27].copy()
    hi = rows[0, 27:30].copy()
    for m in range(1, rows.shape[0]):
        for a in range(3):
            lo[a] = min(lo[a], rows[m, 24 + a])
            hi[a] = max(hi[a], rows[m, 27 + a])
    i0 = max(0, int(np.ceil((lo[0] - origin[0]) / spacing[0])))
    i1 = min(nx - 1, int(np.floor((hi[0] - origin[0]) / spacing[0])))
    j0 = max(0, int(np.ceil((lo[1] - origin[1]) / spacing[1])))
    j1 = min(ny - 1, int(np.floor((hi[1] - origin[1]) / spacing[1])))
    for i in range(i0, i1 + 1):
        x = origin[0] + i * spacing[0]
        for j in range(j0, j1 + 1):
            y = origin[1] + j * spacing[1]
            for m in range(rows.shape[0]):
                t0, t1 = _interval(rows[m], x, y, prof)
                if t0 > t1:
                    continue
                if t0 < 0.0:
                    t0 = 0.0
                k0 = max(0, int(np.ceil((t0 - origin[2]) / spacing[2])))
                k1 = min(nz - 1, int(np.floor((t1 - origin[2]) / spacing[2])))
                if k1 >= k0:
                    labels[i, j, k0 : k1 + 1] = np.uint8(rows[m, 1])


@nb.njit(cache=True)
def rasterise(
    labels: NDArray[np.uint8],
    origin: NDArray[np.float64],
    spacing: NDArray[np.float64],
    prims: NDArray[np.float64],
    rank: NDArray[np.uint8],
    prof: NDArray[np.float64],
    fresh: bool = False,
) -> None:
    """Paint ``prims`` in order into ``labels`` (nx, ny, nz) by the painter's rule; z < 0 is the couch.

    ``fresh=True`` promises that ``labels`` is all air: the leading nested trunk layers (skin, fat, …)
    are then filled in one pass over each column without the per-voxel rank test — the same result,
    since on air every deeper layer may overwrite the ones before it.
    """
    nx, ny, nz = labels.shape
    start = 0
    if fresh:
        while start < prims.shape[0] and prims[start, 0] == 3.0:
            start += 1
        if start > 0:
            _trunk_layers(labels, origin, spacing, prims[:start], prof)
    for n in range(start, prims.shape[0]):
        row = prims[n]
        lab = np.uint8(row[1])
        mask = np.int64(row[2])
        i0 = max(0, int(np.ceil((row[24] - origin[0]) / spacing[0])))
        i1 = min(nx - 1, int(np.floor((row[27] - origin[0]) / spacing[0])))
        j0 = max(0, int(np.ceil((row[25] - origin[1]) / spacing[1])))
        j1 = min(ny - 1, int(np.floor((row[28] - origin[1]) / spacing[1])))
        for i in range(i0, i1 + 1):
            x = origin[0] + i * spacing[0]
            h0 = 1.0
            h1 = -1.0
            for j in range(j0, j1 + 1):
                y = origin[1] + j * spacing[1]
                t0, t1 = _interval(row, x, y, prof, h0, h1)
                h0 = t0
                h1 = t1
                if t0 > t1:
                    continue
                if t0 < 0.0:
                    t0 = 0.0
                k0 = max(0, int(np.ceil((t0 - origin[2]) / spacing[2])))
                k1 = min(nz - 1, int(np.floor((t1 - origin[2]) / spacing[2])))
                for k in range(k0, k1 + 1):
                    if (mask >> rank[labels[i, j, k]]) & 1:
                        labels[i, j, k] = lab


@nb.njit(cache=True)
def column_tops(
    xs: NDArray[np.float64], ys: NDArray[np.float64], prims: NDArray[np.float64], prof: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Highest point (≥ 0) of the shapes flagged as surface over the grid ``ys × xs`` → (ny, nx)."""
    out = np.zeros((ys.shape[0], xs.shape[0]))
    for n in range(prims.shape[0]):
        row = prims[n]
        if row[21] == 0.0:
            continue
        for j in range(ys.shape[0]):
            y = ys[j]
            if y < row[25] or y > row[28]:
                continue
            for i in range(xs.shape[0]):
                x = xs[i]
                if x < row[24] or x > row[27]:
                    continue
                t0, t1 = _interval(row, x, y, prof)
                if t0 <= t1 and t1 > out[j, i]:
                    out[j, i] = t1
    return out
