"""MORUSS scan-path planning (002_0b90136ebd219552.txt, section II-C-3 and Fig. 2b-c): the ROI of a target on
the skin and a boustrophedon path of probe poses over it, orthogonal to the skin.

Steps, on plain arrays (any frame; metres):

1. **Visible region** (Fig. 2b, cross-section A-A): the skin points from which the target is visible with
   ultrasound "considering the imaging depth Δ_depth" under an orthogonal probe (the paper's assumption,
   II-B-2; :func:`visible_region`): by default a skin point belongs to it when its beam axis, the segment
   ``Δ_depth`` along the inward normal, passes within ``hit_radius`` (6 mm, twice the atlas's 3 mm point
   spacing) of a target point; with ``half_angle`` the window is a convex probe's sector swept about the beam
   (the CSA's window), and a target point inside it suffices.
2. **ROI** (Fig. 2b): a bounding box aligned with the scan direction ``d_scan`` (in the plane normal to
   ``up``, i.e. the couch plane) fitted to the visible region; the ROI is every skin point inside it
   (:func:`target_roi`) on one connected piece of skin — the piece holding most of the visible region, the box
   refitted to its visible points (an arm lying beside the trunk is a separate piece, and a line that ran
   over it would dive into the gap between them).
3. **Boustrophedon path** (Fig. 2c): the ROI is cut into ``N = ⌈extent / Δ_scan⌉`` parallel slices of
   thickness ``Δ_scan`` across ``d_scan``, centred on the ROI; the skin points within ``±Δ_slice`` of each
   slice's midplane are fitted with a cubic B-spline (scipy ``make_lsq_spline``, clamped, one knot per ~20 mm
   along ``d_scan``: the slice is a graph over that coordinate) — positions and normals alike —
   and sampled at equal arc length. Every second line runs backwards (boustrophedon order). A slice that
   breaks along d_scan (a gap of more than 12 mm between its points: an arm beside the trunk) keeps the
   stretch holding most of the visible region. The interior knots
   sit at the slice points' quantiles (a span without points would make the fit singular).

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
* Between two lines the probe lifts ``lift`` (20 mm) straight up (along the couch normal), moves over — 3 cm
  inside the skin's outline, clearing the ROI's skin under the way by ``lift`` — and comes straight down onto
  the next line's start (``ScanPath.line == −1`` on these transition poses): the paper calls the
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
    "ARM_RADIUS",
    "LIFT",
    "OVERLAP",
    "SLICE_TOLERANCE",
    "Roi",
    "ScanPath",
    "boustrophedon_path",
    "lift_transition",
    "line_spacing",
    "off_arms",
    "outward_normals",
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

        n = surface_normals(points, points, points.mean(axis=0) + 10.0 * up, k=min(30, len(points)))
        # outward: away from a point 15 cm below the cloud's centre (inside or under the body), so that a flank's
        # nearly horizontal normals point away from the body rather than to an arbitrary side
        inner = points.mean(axis=0) - 0.15 * up
        flip = np.einsum("ij,ij->i", n, points - inner) < 0
        n[flip] *= -1.0
        return n
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != points.shape or not np.all(np.isfinite(n)):
        raise ValueError(f"skin_normals must be finite and of the skin points' shape {points.shape}, got {n.shape}")
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(ln < 1e-12):
        raise DegenerateInputError("skin_normals holds zero-length normals; allowed: outward unit normals")
    return n / ln


def outward_normals(points: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """Outward unit normals of a body's skin cloud (N×3) seen from above along ``up``: the PCA normals
    :func:`target_roi` estimates when it is given none."""
    return _normals(points3(points, "points", 3), None, _unit(up, "up"))


def visible_region(skin_points: ArrayLike, skin_normals: ArrayLike, target_points: ArrayLike, depth: float,
                   hit_radius: float = 0.006, step: float | None = None, half_angle: float = 0.0,
                   face_radius: float = 0.0) -> NDArray[np.bool_]:
    """Mask of the skin points from which the target is visible. ``skin_normals`` point out of the body.

    ``half_angle = 0`` (default): the US window is the beam axis, the segment ``depth`` along the inward normal
    (sampled every ``step``, default ``hit_radius``); a skin point sees the target when the segment passes
    within ``hit_radius`` of a target point. ``half_angle > 0``: the window of an orthogonal convex probe swept
    about its beam — the spherical sector shell with apex at the face's centre of curvature ``s +
    face_radius · n``, axis ``−n``, that half-angle, ranges ``[face_radius, face_radius + depth]`` from the apex
    (the CSA's window, :mod:`rus_gym.pipeline.csa`); a skin point sees the target when a target point lies in
    it."""
    p = points3(skin_points, "skin_points", 1)
    n = np.asarray(skin_normals, dtype=np.float64)
    if n.shape != p.shape:
        raise ValueError(f"skin_normals must have the skin points' shape {p.shape}, got {n.shape}")
    t = points3(target_points, "target_points", 1)
    d = positive("depth", depth)
    r = positive("hit_radius", hit_radius)
    if not (0.0 <= half_angle < np.pi / 2):
        raise ValueError(f"half_angle={half_angle!r} is not allowed; allowed: an angle in [0, π/2) rad")
    R = positive("face_radius", face_radius, allow_zero=True)
    c = t.mean(axis=0)
    rad = float(np.max(np.linalg.norm(t - c, axis=1)))
    near = np.linalg.norm(p - c, axis=1) <= rad + d + r + R
    hit = np.zeros(len(p), bool)
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return hit
    if half_angle > 0:
        cos_h = float(np.cos(half_angle))
        chunk = max(1, int(2e6 // len(t)))
        for k in range(0, idx.size, chunk):
            ii = idx[k:k + chunk]
            apex = p[ii] + R * n[ii]
            v = t[None, :, :] - apex[:, None, :]
            dist = np.linalg.norm(v, axis=2)
            cos_a = -np.einsum("mkd,md->mk", v, n[ii]) / np.maximum(dist, 1e-12)
            hit[ii] = ((dist >= R) & (dist <= R + d) & (cos_a >= cos_h)).any(axis=1)
        return hit
    h = r if step is None else positive("step", step)
    ts = np.arange(0.0, d + 1e-12, h)
    tree = cKDTree(t)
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


ARM_RADIUS = 0.055
"""Radius (m) about the arm's keypoint axis within which :func:`off_arms` takes skin to be the arm's: an adult
upper arm's radius (4–5 cm) and a margin for the keypoints' error."""


def off_arms(skin_points: ArrayLike, keypoints: ArrayLike, radius: float = ARM_RADIUS,
             from_shoulder: float = 0.4) -> NDArray[np.bool_]:
    """Mask of the skin points that are not on an arm: farther than ``radius`` from both arms' axes, the COCO-17
    ``keypoints`` (17×3, same frame; NaN rows: that arm is skipped) from ``from_shoulder`` of the way from the
    shoulder (5, 6) to the elbow (7, 8), on to the wrist (9, 10) — the shoulder joint lies inside the trunk, so
    the axis starts at the armpit. An arm lying beside the trunk touches it; sound entering the arm meets the
    humerus, and a window there "sees" the liver only geometrically (train subjects 2 and 5: paths on the arm,
    liver coverage 0)."""
    p = points3(skin_points, "skin_points", 1)
    k = np.asarray(keypoints, np.float64)
    if k.shape != (17, 3):
        raise ValueError(f"keypoints must be the 17×3 COCO-17 keypoints, got shape {k.shape}")
    r = positive("radius", radius)
    keep = np.ones(len(p), bool)
    for s_, e_, w_ in ((5, 7, 9), (6, 8, 10)):
        S, E, W = k[s_], k[e_], k[w_]
        if not np.all(np.isfinite(np.concatenate([S, E]))):
            continue
        segs = [(S + from_shoulder * (E - S), E)] + ([(E, W)] if np.all(np.isfinite(W)) else [])
        for a, b in segs:
            ab = b - a
            t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            keep &= np.linalg.norm(p - (a + t[:, None] * ab), axis=1) > r
    return keep


def _main_piece(p: FloatArray, inside: NDArray[np.bool_], vis: NDArray[np.bool_], cell: float = 0.005
                ) -> NDArray[np.bool_]:
    """Mask of the connected piece of ``p[inside]`` (points in 26-connected occupied ``cell`` voxels) that holds
    the most visible points."""
    from scipy import ndimage

    idx = np.flatnonzero(inside)
    if idx.size < 3:
        return inside.copy()
    ijk = np.floor((p[idx] - p[idx].min(axis=0)) / cell).astype(np.int64)
    shape = tuple(int(v) + 1 for v in ijk.max(axis=0))
    if int(np.prod(shape)) > 50_000_000:
        raise DegenerateInputError(f"the ROI box spans {shape} voxels of {cell * 1e3:.0f} mm; allowed: a box "
                                   "under 50 M voxels (a body-sized ROI)")
    occ = np.zeros(shape, bool)
    occ[tuple(ijk.T)] = True
    lab, _ = ndimage.label(occ, structure=np.ones((3, 3, 3), bool))
    pl = lab[tuple(ijk.T)]
    best = int(np.argmax(np.bincount(pl, weights=vis[idx].astype(np.float64))))
    out = np.zeros(len(p), bool)
    out[idx[pl == best]] = True
    return out


def target_roi(skin_points: ArrayLike, target_points: ArrayLike, depth: float, *,
               skin_normals: ArrayLike | None = None, d_scan: ArrayLike = (1.0, 0.0, 0.0),
               up: ArrayLike = (0.0, 0.0, 1.0), hit_radius: float = 0.006,
               max_normal_angle: float = np.deg2rad(MAX_NORMAL_ANGLE_DEG), half_angle: float = 0.0,
               face_radius: float = 0.0) -> Roi:
    """Steps 1-2 of the module docstring. ``skin_points`` (N×3) and their outward ``skin_normals`` (PCA normals
    if ``None``), the (estimated) target's points, the imaging depth Δ_depth; ``d_scan`` the scan direction
    (default the body's transversal x: the paper's transversal paths), ``up`` the couch normal. Skin points
    whose normal is more than ``max_normal_angle`` (rad) from ``up`` are left out (see the module docstring);
    ``half_angle`` and ``face_radius`` choose the window of :func:`visible_region`."""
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
    vis = visible_region(p, n, target_points, depth, hit_radius, half_angle=half_angle, face_radius=face_radius)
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
    # interior knots at the sites' quantiles: every knot span holds data (Schoenberg-Whitney), also where the
    # slice has a gap
    inner = np.quantile(su, np.linspace(0.0, 1.0, n_inner + 2)[1:-1]) if n_inner else np.zeros(0)
    inner = inner[(inner > su[0]) & (inner < su[-1])]
    inner = inner[np.concatenate([[True], np.diff(inner) > 1e-6])] if inner.size else inner
    t = np.concatenate([[su[0]] * (k + 1), inner, [su[-1]] * (k + 1)])
    Y = np.concatenate([Pu, Nu], axis=1)
    spl = make_lsq_spline(su, Y, t, k=k)
    grid = np.linspace(su[0], su[-1], max(int(np.ceil(span / 0.001)) + 1, 2))
    out = spl(grid)
    if not np.all(np.isfinite(out)):
        raise DegenerateInputError("a slice's B-spline fit is singular; allowed: slices with points spread along "
                                   "d_scan")
    ln = np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
    if np.any(ln < 1e-3):
        raise DegenerateInputError("a slice's normals cancel out (inconsistently oriented skin normals); allowed: "
                                   "outward normals")
    nrm = out[:, 3:] / ln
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
                    corridor: float = 0.03, inset: float = 0.03, retreat: float = 0.0) -> FloatArray:
    """From pose ``A`` to pose ``B`` off the skin (end poses excluded): straight up by ``lift`` along ``up``, over
    to above ``B`` and straight down onto it, the orientation turning on the way over. With ``obstacles`` (skin
    points, K×3) the way over also runs ``inset`` inside the skin's outline (towards the obstacles' centre, in
    the plane normal to ``up``) and clears, by ``lift``, the highest of them within ``corridor`` of it (a
    chord across a convex body would cut through it). Vertical lifts keep the probe over the skin it left or
    goes to: a probe on a flank lifted along its beam would hang over the gap beside the body.

    ``retreat`` (m) first backs the probe off along its beam before it rises, and it lands along ``B``'s beam
    at the end: on a steep flank a purely vertical move slides the face along the skin and, where the flank
    bulges out above it, presses it in (a vertical lift off a subject's flank reached the 15 N abort)."""
    if not (np.isfinite(retreat) and retreat >= 0):
        raise ValueError(f"retreat={retreat!r}; allowed: a finite distance >= 0 (m)")
    u = _unit(up, "up")
    Ar, Br = A.copy(), B.copy()
    Ar[:3, 3] -= A[:3, 2] * retreat
    Br[:3, 3] -= B[:3, 2] * retreat
    Au, Bu = Ar.copy(), Br.copy()
    Au[:3, 3] += u * lift
    Bu[:3, 3] += u * lift
    Ai, Bi = Au.copy(), Bu.copy()
    if obstacles is not None:
        ob = np.asarray(obstacles, np.float64).reshape(-1, 3)
        if inset > 0:
            c = ob.mean(axis=0)
            for T in (Ai, Bi):
                h = c - T[:3, 3]
                h -= (h @ u) * u
                dist = float(np.linalg.norm(h))
                if dist > 1e-9:
                    T[:3, 3] += h / dist * min(inset, dist)
        a, b = Ai[:3, 3], Bi[:3, 3]
        ab = (b - a) - ((b - a) @ u) * u
        L2 = float(ab @ ab)
        rel = ob - a
        t = np.clip((rel @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(ob))
        d = rel - t[:, None] * ab
        d -= (d @ u)[:, None] * u
        near = np.linalg.norm(d, axis=1) < corridor
        if near.any():
            h = float(np.max(ob[near] @ u)) + lift
            for T in (Au, Bu, Ai, Bi):
                T[:3, 3] += max(0.0, h - float(T[:3, 3] @ u)) * u
    Ai[:3, :3], Bi[:3, :3] = A[:3, :3], B[:3, :3]
    out = []
    legs = ((A, Ar), (Ar, Au), (Au, Ai), (Ai, Bi), (Bi, Bu), (Bu, Br), (Br, B)) if retreat > 0 else (
        (A, Au), (Au, Ai), (Ai, Bi), (Bi, Bu), (Bu, B))
    for T0, T1 in legs:
        dist = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
        if dist < 1e-9 and T0 is not A:
            continue
        n = max(int(np.ceil(dist / spacing)), 1)
        out += [interpolate_transform(T0, T1, j / n) for j in range(1, n + 1)]
    return np.stack(out[:-1]) if len(out) > 1 else np.zeros((0, 4, 4))


def _one_piece(sel: NDArray[np.bool_], along: FloatArray, seen: NDArray[np.bool_], max_gap: float
               ) -> NDArray[np.bool_]:
    """``sel`` reduced to one stretch along d_scan: split where neighbouring points lie more than ``max_gap``
    apart, keep the stretch with the most visible points (then the longest)."""
    idx = np.flatnonzero(sel)
    if idx.size < 2:
        return sel
    order = idx[np.argsort(along[idx], kind="stable")]
    cuts = np.flatnonzero(np.diff(along[order]) > max_gap) + 1
    pieces = np.split(order, cuts)
    best = max(pieces, key=lambda q: (int(seen[q].sum()), len(q)))
    out = np.zeros_like(sel)
    out[best] = True
    return out


def boustrophedon_path(roi: Roi, probe_width: float, *, overlap: float = OVERLAP,
                       slice_tolerance: float = SLICE_TOLERANCE, pose_spacing: float = 0.001, lift: float = LIFT,
                       min_points: int = 4, max_gap: float = 0.012) -> ScanPath:
    """Step 3 of the module docstring: the boustrophedon path over ``roi`` with lines ``Δ_scan =
    probe_width · (1 − overlap)`` apart, poses every ``pose_spacing`` of arc length. A slice whose skin points
    break by more than ``max_gap`` along d_scan (the gap between an arm and the trunk) keeps the stretch with
    the most of the visible region; a slice left with fewer than ``min_points`` distinct skin points along
    d_scan (an ROI corner: test subject 1125's liver) gets no line, the kept lines numbered 0 … n_lines − 1."""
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
    seen = roi.visible[roi.inside]
    along = roi.points @ roi.d_scan
    k = 0  # the next kept line's index
    for c in centres:
        sel = np.abs(across - c) <= tol
        if sel.sum() < min_points:  # a line beyond the skin points (a narrow ROI edge): take the nearest slice
            sel = np.abs(across - across[np.argmin(np.abs(across - c))]) <= tol
        sel = _one_piece(sel, along, seen, max_gap)
        if np.unique(np.round(along[sel] / 1e-9)).size < min_points:
            continue  # a corner of the ROI where the slice's skin piece is a few points: no line there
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
        k += 1
    if not pieces:
        raise DegenerateInputError(f"no slice of the ROI holds {min_points} distinct skin points along d_scan; "
                                   "allowed: a denser skin cloud or a larger ROI")
    return ScanPath(poses=np.concatenate(pieces), line=np.concatenate(labels), n_lines=k, spacing=dscan)
