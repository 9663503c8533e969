"""MORUSS scan-path planning (002_0b90136ebd219552.txt, section II-C-3 and Fig. 2b-c): the ROI of a target on
the skin and a boustrophedon path of probe poses over it, orthogonal to the skin.

Steps, on plain arrays (any frame; metres):

1. **Visible region** (Fig. 2b, cross-section A-A): the skin points from which the target is visible with
   ultrasound "considering the imaging depth Δ_depth" — a skin point belongs to it when its US window, the
   segment from the point ``Δ_depth`` along the inward normal, passes within ``hit_radius`` of a target
   point (:func:`visible_region`). The window is the beam axis under an orthogonal probe, the paper's
   assumption (II-B-2); ``hit_radius`` (default 6 mm, twice the atlas's 3 mm point spacing) closes the gaps
   between the target's points.
2. **ROI** (Fig. 2b): a bounding box aligned with the scan direction ``d_scan`` (in the plane normal to
   ``up``, i.e. the couch plane) fitted to the visible region; the ROI is every skin point inside it
   (:func:`target_roi`) on one connected piece of skin — the piece holding most of the visible region, the box
   refitted to its visible points (an arm lying beside the trunk is a separate piece, and a line that ran
   over it would dive into the gap between them).
3. **Boustrophedon path** (Fig. 2c): the ROI is cut into ``N = ⌈extent / Δ_scan⌉`` parallel slices of
   thickness ``Δ_scan`` across ``d_scan``, centred on the ROI; the skin points within ``±Δ_slice`` of each
   slice's midplane are fitted with a cubic B-spline (scipy ``make_lsq_spline``, clamped uniform knots about
   every 20 mm along ``d_scan``: the slice is a graph over that coordinate) — positions and normals alike —
   and sampled at equal arc length. Every second line runs backwards (boustrophedon order).

Choices where the paper is silent, written down:

* ``Δ_scan = w · (1 − overlap)`` with ``w`` the probe's width at the skin (45 mm chord of the convex array)
  and ``overlap = 0.2`` (:data:`OVERLAP`): neighbouring lines' images overlap by a fifth of the face (more at
  depth, where the convex sector widens). ``Δ_slice = 5 mm`` (:data:`SLICE_TOLERANCE`).
* The probe's array (probe x) lies across ``d_scan`` — along the slice spacing, which is why the spacing
  follows from the probe's width — so each frame is a new section of the target as the probe advances
  along ``d_scan`` (a sweep); probe z (the beam) is the inward skin normal (orthogonal placement).
* Skin points whose outward normal leans more than 60° from the couch normal are left out of the visible
  region and the ROI: an arm-mounted probe reaches the body from above, and the steep walls of the gaps
  between the arms and the trunk would otherwise turn the probe sideways (the paper's CT surfaces have arms
  too; its figures show paths on the anterior surface only).
* Between two lines the probe lifts ``lift`` (20 mm) along the couch normal, traverses (3 cm inside the
  outline, clearing the ROI's skin under the way by ``lift``) to ``lift`` before the next line's start and
  approaches it along the beam (``ScanPath.line == −1`` on these transition poses): the paper calls the
  boustrophedon one continuous trajectory but does not say how it turns; a lift keeps the turn off the skin and lets the
  probe's orientation change without dragging. Consumers should not treat lost contact there as a failure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import make_lsq_spline
from scipy.spatial import cKDTree

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import interpolate_transform
from rus_gym.pipeline._checks import points3, positive

__all__ = [
    "LIFT",
    "OVERLAP",
    "SLICE_TOLERANCE",
    "Roi",
    "ScanPath",
    "boustrophedon_path",
    "lift_transition",
    "line_spacing",
    "target_roi",
    "visible_region",
]

FloatArray = NDArray[np.float64]

OVERLAP = 0.2
"""Share of the probe width by which neighbouring lines overlap (Δ_scan = w · (1 − OVERLAP))."""
SLICE_TOLERANCE = 0.005
"""Δ_slice (m): skin points within ± this of a slice's midplane feed its B-spline."""
LIFT = 0.02
"""Lift (m) along the normal between two lines."""
MAX_NORMAL_ANGLE_DEG = 60.0
"""Skin points whose normal leans more than this from the couch normal are not scanned (deg)."""
KNOT_SPACING = 0.02
"""Spacing (m) of the B-spline's interior knots along d_scan."""


def line_spacing(probe_width: float, overlap: float = OVERLAP) -> float:
    """Δ_scan = ``probe_width · (1 − overlap)`` (m)."""
    w = positive("probe_width", probe_width)
    if not (0.0 <= overlap < 1.0):
        raise ValueError(f"overlap={overlap!r} is not allowed; allowed: a share in [0, 1)")
    return w * (1.0 - float(overlap))


def _unit(v: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    n = float(np.linalg.norm(a)) if a.shape == (3,) else 0.0
    if a.shape != (3,) or not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{name}={np.asarray(v).tolist()!r} is not allowed; allowed: a non-zero 3-vector")
    return a / n


def _normals(points: FloatArray, normals: ArrayLike | None, up: FloatArray) -> FloatArray:
    if normals is None:
        from rus_gym.pipeline.poses import surface_normals

        return surface_normals(points, points, points.mean(axis=0) + 10.0 * up, k=min(30, len(points)))
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != points.shape or not np.all(np.isfinite(n)):
        raise ValueError(f"skin_normals must be finite and of the skin points' shape {points.shape}, got {n.shape}")
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(ln < 1e-12):
        raise DegenerateInputError("skin_normals holds zero-length normals; allowed: outward unit normals")
    return n / ln


def visible_region(skin_points: ArrayLike, skin_normals: ArrayLike, target_points: ArrayLike, depth: float,
                   hit_radius: float = 0.006, step: float | None = None) -> NDArray[np.bool_]:
    """Mask of the skin points whose US window (the segment ``depth`` along the inward normal, sampled every
    ``step``, default ``hit_radius``) passes within ``hit_radius`` of a target point. ``skin_normals`` point out
    of the body."""
    p = points3(skin_points, "skin_points", 1)
    n = np.asarray(skin_normals, dtype=np.float64)
    if n.shape != p.shape:
        raise ValueError(f"skin_normals must have the skin points' shape {p.shape}, got {n.shape}")
    t = points3(target_points, "target_points", 1)
    d = positive("depth", depth)
    r = positive("hit_radius", hit_radius)
    h = r if step is None else positive("step", step)
    ts = np.arange(0.0, d + 1e-12, h)
    tree = cKDTree(t)
    # coarse cull: windows whose whole segment stays farther than depth + r from the target's bounding sphere
    c = t.mean(axis=0)
    rad = float(np.max(np.linalg.norm(t - c, axis=1)))
    near = np.linalg.norm(p - c, axis=1) <= rad + d + r
    hit = np.zeros(len(p), bool)
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return hit
    samples = p[idx, None, :] - ts[None, :, None] * n[idx, None, :]
    dist, _ = tree.query(samples.reshape(-1, 3), k=1, distance_upper_bound=r)
    hit[idx] = np.isfinite(dist).reshape(len(idx), len(ts)).any(axis=1)
    return hit


@dataclass(frozen=True)
class Roi:
    """The ROI of a target on the skin (Fig. 2b)."""

    points: FloatArray
    """Skin points inside the box (M×3)."""
    normals: FloatArray
    """Their outward unit normals (M×3)."""
    visible: NDArray[np.bool_]
    """Mask over the input skin points: the visible region (step 1)."""
    inside: NDArray[np.bool_]
    """Mask over the input skin points: the ROI (inside the box)."""
    d_scan: FloatArray
    """Unit scan direction in the plane normal to ``up``."""
    d_across: FloatArray
    """Unit direction across the lines (``up × d_scan``)."""
    up: FloatArray
    lo: FloatArray
    """Box minimum along (d_scan, d_across), m."""
    hi: FloatArray
    """Box maximum along (d_scan, d_across), m."""

    def corners(self) -> FloatArray:
        """The box's four corners (4×3) at the ROI's mean height along ``up``."""
        h = float(np.mean(self.points @ self.up))
        uv = [(self.lo[0], self.lo[1]), (self.hi[0], self.lo[1]), (self.hi[0], self.hi[1]), (self.lo[0], self.hi[1])]
        return np.array([u * self.d_scan + v * self.d_across + h * self.up for u, v in uv])

    def box_3d(self, depth: float) -> tuple[FloatArray, FloatArray]:
        """The ROI box extruded ``depth`` below its lowest skin point, as (lo, hi) in the box's axes (d_scan,
        d_across, up) — what the encompassment scaling factor compares with a target's box."""
        h = self.points @ self.up
        return (np.array([self.lo[0], self.lo[1], float(h.min()) - depth]),
                np.array([self.hi[0], self.hi[1], float(h.max())]))


def _main_piece(p: FloatArray, inside: NDArray[np.bool_], vis: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Mask of the connected piece (neighbours closer than 2.5 median point spacings) of ``p[inside]`` that holds
    the most visible points."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    idx = np.flatnonzero(inside)
    if idx.size < 3:
        return inside.copy()
    q = p[idx]
    tree = cKDTree(q)
    d, _ = tree.query(q, k=2)
    pairs = tree.query_pairs(2.5 * float(np.median(d[:, 1])), output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(q), len(q)))
    _, lab = connected_components(g, directed=False)
    best = int(np.argmax(np.bincount(lab, weights=vis[idx].astype(np.float64))))
    out = np.zeros(len(p), bool)
    out[idx[lab == best]] = True
    return out


def target_roi(skin_points: ArrayLike, target_points: ArrayLike, depth: float, *,
               skin_normals: ArrayLike | None = None, d_scan: ArrayLike = (1.0, 0.0, 0.0),
               up: ArrayLike = (0.0, 0.0, 1.0), hit_radius: float = 0.006,
               max_normal_angle: float = np.deg2rad(MAX_NORMAL_ANGLE_DEG)) -> Roi:
    """Steps 1-2 of the module docstring. ``skin_points`` (N×3) and their outward ``skin_normals`` (PCA normals
    if ``None``), the (estimated) target's points, the imaging depth Δ_depth; ``d_scan`` the scan direction
    (default the body's transversal x: the paper's transversal paths), ``up`` the couch normal. Skin points
    whose normal is more than ``max_normal_angle`` (rad) from ``up`` are left out (see the module docstring)."""
    p = points3(skin_points, "skin_points", 3)
    u = _unit(up, "up")
    ds = _unit(d_scan, "d_scan")
    ds = ds - (ds @ u) * u
    if np.linalg.norm(ds) < 1e-6:
        raise ValueError(f"d_scan={np.asarray(d_scan).tolist()} is parallel to up; allowed: a direction along "
                         "the couch")
    ds /= np.linalg.norm(ds)
    da = np.cross(u, ds)
    n = _normals(p, skin_normals, u)
    if not (0.0 < max_normal_angle <= np.pi):
        raise ValueError(f"max_normal_angle={max_normal_angle!r} is not allowed; allowed: an angle in (0, π] rad")
    facing = n @ u >= np.cos(max_normal_angle)
    if facing.sum() < 3:
        raise DegenerateInputError(f"{int(facing.sum())} skin points face up within "
                                   f"{np.degrees(max_normal_angle):.0f}°; allowed: a body surface seen from above")
    p, n = p[facing], n[facing]
    vis = visible_region(p, n, target_points, depth, hit_radius)
    if not vis.any():
        raise DegenerateInputError(
            f"no skin point sees the target within depth={depth * 1e3:.0f} mm (of {len(p)} skin points); "
            "allowed: a target under the skin and within the imaging depth")
    uv = np.stack([p @ ds, p @ da], axis=1)
    lo, hi = uv[vis].min(axis=0), uv[vis].max(axis=0)
    inside = np.all((uv >= lo - 1e-9) & (uv <= hi + 1e-9), axis=1)
    # one skin surface: the connected piece of the box's skin that holds most of the visible region (an arm
    # lying beside the trunk is another piece), and the box refitted to its visible points
    keep = _main_piece(p, inside, vis)
    lo, hi = uv[keep & vis].min(axis=0), uv[keep & vis].max(axis=0)
    inside = keep & np.all((uv >= lo - 1e-9) & (uv <= hi + 1e-9), axis=1)
    vis_all = np.zeros(len(facing), bool)
    vis_all[facing] = vis
    inside_all = np.zeros(len(facing), bool)
    inside_all[facing] = inside
    return Roi(points=p[inside], normals=n[inside], visible=vis_all, inside=inside_all, d_scan=ds, d_across=da,
               up=u, lo=lo, hi=hi)


@dataclass(frozen=True)
class ScanPath:
    """A boustrophedon scan path: probe poses (z into the body along the inward normal, x across the lines)."""

    poses: FloatArray
    """N×4×4 probe poses at equal arc length ``spacing``, lines and transitions in scanning order."""
    line: NDArray[np.int64]
    """Per pose: the line it belongs to (0 … n_lines − 1), or −1 on a lift between lines."""
    n_lines: int
    spacing: float
    """Δ_scan between neighbouring lines (m)."""

    def line_poses(self, k: int) -> FloatArray:
        """The poses of line ``k`` (M×4×4)."""
        if not 0 <= k < self.n_lines:
            raise ValueError(f"k={k!r} is not allowed; allowed: a line index in [0, {self.n_lines})")
        return self.poses[self.line == k]


def _fit_line(points: FloatArray, normals: FloatArray, ds: FloatArray, min_points: int
              ) -> tuple[FloatArray, FloatArray]:
    """Cubic least-squares B-splines of position and normal over the coordinate along ``ds``; returns a dense
    sampling (positions, unit normals) at 1 mm along that coordinate."""
    s = points @ ds
    order = np.argsort(s, kind="stable")
    s, P, N = s[order], points[order], normals[order]
    # merge equal abscissae (a regular grid's rows): the spline needs strictly increasing sites
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    if keep.sum() < min_points:
        raise DegenerateInputError(f"a slice holds {int(keep.sum())} distinct points along d_scan; allowed: at "
                                   f"least {min_points} (lower the spacing or give a denser skin cloud)")
    groups = np.cumsum(keep) - 1
    cnt = np.bincount(groups).astype(np.float64)
    su = np.bincount(groups, s) / cnt
    Pu = np.stack([np.bincount(groups, P[:, d]) / cnt for d in range(3)], axis=1)
    Nu = np.stack([np.bincount(groups, N[:, d]) / cnt for d in range(3)], axis=1)
    k = 3
    span = su[-1] - su[0]
    n_inner = int(max(0, min(np.floor(span / KNOT_SPACING) - 1, len(su) - k - 1)))
    inner = np.linspace(su[0], su[-1], n_inner + 2)[1:-1]
    t = np.concatenate([[su[0]] * (k + 1), inner, [su[-1]] * (k + 1)])
    Y = np.concatenate([Pu, Nu], axis=1)
    spl = make_lsq_spline(su, Y, t, k=k)
    grid = np.linspace(su[0], su[-1], max(int(np.ceil(span / 0.001)) + 1, 2))
    out = spl(grid)
    nrm = out[:, 3:] / np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
    return out[:, :3], nrm


def _equal_arc(pos: FloatArray, nrm: FloatArray, spacing: float) -> tuple[FloatArray, FloatArray]:
    seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, cum[-1] + 1e-12, spacing)
    if cum[-1] - t[-1] > 0.25 * spacing:
        t = np.append(t, cum[-1])
    P = np.stack([np.interp(t, cum, pos[:, d]) for d in range(3)], axis=1)
    N = np.stack([np.interp(t, cum, nrm[:, d]) for d in range(3)], axis=1)
    return P, N / np.linalg.norm(N, axis=1, keepdims=True)


def _frames(P: FloatArray, N: FloatArray, da: FloatArray) -> FloatArray:
    """Probe poses: z = −normal, x = d_across projected normal to z, y = z × x."""
    z = -N
    x = da[None, :] - (z @ da)[:, None] * z
    nx = np.linalg.norm(x, axis=1, keepdims=True)
    if np.any(nx < 1e-6):
        raise DegenerateInputError("a skin normal is parallel to the across-line direction; allowed: skin facing up")
    x /= nx
    y = np.cross(z, x)
    T = np.tile(np.eye(4), (len(P), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, P
    return T


def lift_transition(A: FloatArray, B: FloatArray, lift: float = LIFT, spacing: float = 0.001,
                    obstacles: ArrayLike | None = None, up: ArrayLike = (0.0, 0.0, 1.0),
                    corridor: float = 0.03, inset: float = 0.03) -> FloatArray:
    """Lift from pose ``A`` by ``lift`` along ``up``, traverse to ``lift`` before ``B`` along its beam, approach
    ``B`` along its beam (end poses excluded). With ``obstacles`` (skin points, K×3) the traverse also clears,
    by ``lift`` along ``up``, the highest of them within ``corridor`` of the straight line from A to B (a chord
    across a convex body would cut through it), and runs ``inset`` further inside, towards the obstacles'
    centre. Lifting along ``up`` rather than the skin normal keeps a probe on a flank over the body, not over
    the gap beside it."""
    u = _unit(up, "up")
    Au, Bu = A.copy(), B.copy()
    Au[:3, 3] += u * lift
    Bu[:3, 3] -= B[:3, 2] * lift
    if obstacles is not None and inset > 0:
        # the lifted way runs ``inset`` inside the skin's outline (towards the obstacles' centre, across the
        # couch plane): a line's end lies on a flank, and the skin beside it may be steeper than the flank
        c = np.asarray(obstacles, np.float64).reshape(-1, 3).mean(axis=0)
        for T in (Au, Bu):
            h = c - T[:3, 3]
            h -= (h @ u) * u
            dist = float(np.linalg.norm(h))
            if dist > 1e-9:
                T[:3, 3] += h / dist * min(inset, dist)
    if obstacles is not None:
        ob = np.asarray(obstacles, np.float64).reshape(-1, 3)
        a, b = A[:3, 3], B[:3, 3]
        ab = (b - a) - ((b - a) @ u) * u
        L2 = float(ab @ ab)
        rel = ob - a
        t = np.clip((rel @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(ob))
        d = rel - t[:, None] * ab
        d -= (d @ u)[:, None] * u
        near = np.linalg.norm(d, axis=1) < corridor
        if near.any():
            h = float(np.max(ob[near] @ u)) + lift
            for T in (Au, Bu):
                T[:3, 3] += max(0.0, h - float(T[:3, 3] @ u)) * u
    out = []
    for T0, T1 in ((A, Au), (Au, Bu), (Bu, B)):
        dist = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
        n = max(int(np.ceil(dist / spacing)), 1)
        out += [interpolate_transform(T0, T1, j / n) for j in range(1, n + 1)]
    return np.stack(out[:-1]) if len(out) > 1 else np.zeros((0, 4, 4))


def boustrophedon_path(roi: Roi, probe_width: float, *, overlap: float = OVERLAP,
                       slice_tolerance: float = SLICE_TOLERANCE, pose_spacing: float = 0.001, lift: float = LIFT,
                       min_points: int = 4) -> ScanPath:
    """Step 3 of the module docstring: the boustrophedon path over ``roi`` with lines ``Δ_scan =
    probe_width · (1 − overlap)`` apart, poses every ``pose_spacing`` of arc length."""
    dscan = line_spacing(probe_width, overlap)
    tol = positive("slice_tolerance", slice_tolerance)
    sp = positive("pose_spacing", pose_spacing)
    lf = positive("lift", lift, allow_zero=True)
    extent = float(roi.hi[1] - roi.lo[1])
    length = float(roi.hi[0] - roi.lo[0])
    if length < 2 * sp:
        raise DegenerateInputError(f"the ROI is {length * 1e3:.1f} mm long along d_scan; allowed: at least "
                                   f"{2 * sp * 1e3:.0f} mm")
    n_lines = max(int(np.ceil(extent / dscan - 1e-9)), 1)
    mid = 0.5 * (roi.lo[1] + roi.hi[1])
    centres = mid + (np.arange(n_lines) - 0.5 * (n_lines - 1)) * dscan
    across = roi.points @ roi.d_across
    pieces: list[FloatArray] = []
    labels: list[NDArray[np.int64]] = []
    for k, c in enumerate(centres):
        sel = np.abs(across - c) <= tol
        if sel.sum() < min_points:  # a line beyond the skin points (a narrow ROI edge): take the nearest slice
            sel = np.abs(across - across[np.argmin(np.abs(across - c))]) <= tol
        pos, nrm = _fit_line(roi.points[sel], roi.normals[sel], roi.d_scan, min_points)
        if k % 2 == 1:
            pos, nrm = pos[::-1], nrm[::-1]
        P, N = _equal_arc(pos, nrm, sp)
        T = _frames(P, N, roi.d_across)
        if pieces:
            tr = lift_transition(pieces[-1][-1], T[0], lf, sp, obstacles=roi.points, up=roi.up)
            pieces.append(tr)
            labels.append(np.full(len(tr), -1, np.int64))
        pieces.append(T)
        labels.append(np.full(len(T), k, np.int64))
    return ScanPath(poses=np.concatenate(pieces), line=np.concatenate(labels), n_lines=n_lines, spacing=dscan)
