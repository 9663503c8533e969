"""MORUSS planning (Grube et al. 2026, 002_0b90136ebd219552.txt): exploration, atlas registration, ASSD, and
the configuration-space analysis re-exported from :mod:`rus_gym.pipeline.csa`.

**Exploration (§II-C-1).** :func:`explore_body` captures RGB-D views of the body on the couch with the robot's
camera (the Azure Kinect preset, NFOV 2×2 binned) and fuses them in the world frame; :func:`segment_body`
does the rest on any N×3 cloud with z up (a user's own scan too):

1. voxel grid (5 mm);
2. the couch as a ground-parallel plane by RANSAC (open3d ``segment_plane``, threshold d = 1 cm, on a 2 cm copy,
   then refitted by least squares to the 5 mm points within d): planes are peeled off one after another (a
   horizontal one together with everything within 3 d of it, so a noisy floor goes in one peel, not as a stack of
   1 cm slices); those within 10° of horizontal whose inliers span at least 0.3 m in both in-plane directions
   (table-sized), that lie **flat** (:data:`FLATNESS`: the medians of their residuals in 5 cm cells — larger ones
   in a sparse cloud — have an RMS < 0.25 d: the sensor noise averages out in a cell, a surface's shape does not)
   and that **support** (:data:`SUPPORT_RATIO`: under the plane's inliers — in the 5 cm cells they occupy — the
   layer d – 3 d below holds less than 0.5 × the points of the layer 0 – d below) are candidates, and the couch
   is the highest candidate with points above it (the floor is lower; a cloud without the floor works too). On
   the simulated Azure Kinect captures of test subjects 1100–1119 the couch gives 0.11 – 0.14 (flatness) and 0.16
   – 0.24 (support), the floor 0.13 – 0.16 and 0.20 – 0.25; each RANSAC slab cut through the curved body fails
   one test (0.31 – 0.38, or 0.21 – 0.24 and support 1.5 – 1.9: the body goes on below it). A plane with Gaussian
   noise σ gives a support ratio of 0.27 at σ = 0.8 d, 0.46 at σ = d; only the side below is used because the
   body on the couch fills the side above, so neither test depends on how much of the couch the body covers. (The
   earlier flatness test — the inliers' RMS distance < 0.4 d — sat on the sensor noise: the couch's inliers have
   an RMS of 0.39 – 0.41 d on these captures, so subjects passed or failed by chance: 6 of test subjects
   1100–1119, 1101 among them, had no couch.);
3. body = points 1 cm – 0.6 m above the couch plane inside its footprint (inlier bounding box + 5 cm), DBSCAN
   (eps 3 cm on a 1 cm copy) and the largest cluster;
4. body frame (the paper's anatomical axes): z = couch normal (up); y = the first principal axis of the body
   points projected on the couch, pointing to the head — the end of the body that holds more of its volume
   (the height-weighted footprint centroid lies on the torso's side of the body's middle); x = y × z (the
   body's left, as in ``rus_gym.anatomy``); origin = the middle of the body's extent along x and y, on the
   couch plane.

The paper explores from several arm poses at one base pose; the simulated exploration takes ``n_views``
captures from base poses around the couch with the camera raised to ``camera_height`` above the floor
looking at the couch (the couch's place in the room is read from the scene, as the paper's room map gives
it). Pixels on the robot or the probe are dropped, as a robot's self-filter (ROS ``robot_self_filter``) does.

**Atlas registration (§II-C-2).** :func:`register_atlas`: the atlas skin is put into the subject's body frame
by the same frame rule, scaled uniformly by the ratio of the body lengths (extent along the body y, 1st–99th
percentile; height is what organ positions follow best), then aligned by robust point-to-plane ICP (open3d;
10 cm, 4 cm, 1.5 cm correspondence distance, Tukey loss k = 2 cm). The robust loss matters for bodies
unlike the atlas: on an obese test subject (1102, BMI 33) least-squares ICP gives a left-femur ASSD of 36 mm,
the Tukey ICP 9 mm; over test subjects 1100–1104 the mean ASSD of the five targets is 10.4 mm for the scaled
frame alignment alone, 8.3 mm with least-squares ICP and 7.6 mm with the Tukey ICP. (Adding the couch around
the body to the ICP, to pin height and roll, made it worse: 15.3 mm. These comparisons used the 4000-point
atlas and unclosed 6 mm shells; with full-resolution structures and :func:`surface_shell` the Tukey ICP gives
liver 7.7, kidneys 10.2 / 10.3, femurs 5.8 / 5.8 mm — Table 2 of the paper: 19.5, 12.9 / 15.2, 24.6 / 24.3.)
``T_world_atlas = T_icp · T_world_body · S(s) · T_body_atlas`` is a similarity: its 3×3 block is ``s·R``.
The atlas structures map to the world as ``world O_i = T_world_atlas · atlas O_i`` (§II-C-2).

**ASSD (Table 2).** :func:`assd`: the average symmetric surface distance ``(Σ_a d(a, B) + Σ_b d(b, A)) /
(|A| + |B|)`` between two point sets; with ``surface_spacing`` each volumetric set is first reduced to its
boundary (:func:`surface_shell`: voxels at that spacing, closed and hole-filled, with an empty 6-neighbour).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Final

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from rus_gym.anatomy.atlas import Atlas
from rus_gym.errors import DegenerateInputError, check_choice, check_range
from rus_gym.geometry import as_transform
from rus_gym.pipeline._checks import points3, positive
from rus_gym.pipeline.csa import (
    BASE_HALF_EXTENTS,
    CapabilityMap,
    CsaResult,
    UsWindow,
    base_pose_in_world,
    capability_map,
    csa,
    csa_lut,
    ik_agreement,
    load_lut,
    save_lut,
    skin_samples,
    window_membership,
)

if TYPE_CHECKING:
    from rus_gym.world.camera import RGBDCamera
    from rus_gym.world.scene import Scene

__all__ = [
    "BASE_HALF_EXTENTS",
    "AtlasRegistration",
    "CapabilityMap",
    "CsaResult",
    "Exploration",
    "Registration",
    "UsWindow",
    "assd",
    "base_pose_in_world",
    "body_frame",
    "capability_map",
    "csa",
    "csa_lut",
    "explore_body",
    "ik_agreement",
    "load_lut",
    "register_atlas",
    "save_lut",
    "segment_body",
    "skin_samples",
    "surface_shell",
    "window_membership",
]

FloatArray = NDArray[np.float64]

HORIZONTAL_TOLERANCE: Final = np.deg2rad(10.0)
MIN_PLANE_EXTENT: Final = 0.3
BODY_HEIGHT_RANGE: Final = (0.01, 0.6)
SUPPORT_RATIO: Final = 0.5
"""A candidate plane supports (module docstring, step 2) when the points ``d`` – ``3 d`` below it number less
than this times the points ``0`` – ``d`` below it, in the cells its inliers occupy."""
SUPPORT_CELL: Final = 0.05
"""Cell size (m) of the support test's footprint."""
FLATNESS: Final = 0.25
"""A candidate plane lies flat (module docstring, step 2) when its cells' median residuals have an RMS below this
times the RANSAC threshold."""
PEEL_BAND: Final = 3.0
"""A horizontal plane is peeled off with the points within this many RANSAC thresholds of it."""


# --------------------------------------------------------------------------------------------------------
# exploration
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Exploration:
    """The exploration's outcome (world frame): the fused ``points``, the ``couch_plane`` ``(a, b, c, d)`` with
    ``a x + b y + c z + d = 0``, unit normal pointing up, the ``body_points`` above it and ``T_world_body``
    (the body frame of the module docstring)."""

    points: FloatArray
    couch_plane: FloatArray
    body_points: FloatArray
    T_world_body: FloatArray

    @property
    def body_length(self) -> float:
        """Extent of the body along its y axis (1st–99th percentile), m."""
        return _extent(self.body_points, self.T_world_body, 1)


def _extent(points: FloatArray, T_world_body: FloatArray, axis: int) -> float:
    local = (points - T_world_body[:3, 3]) @ T_world_body[:3, axis]
    lo, hi = np.percentile(local, [1.0, 99.0])
    return float(hi - lo)


def body_frame(body_points: ArrayLike, couch_plane: ArrayLike) -> FloatArray:
    """``T_frame_body`` of body points (N×3) lying on the couch plane ``(a, b, c, d)`` (normal up), by the rule
    of the module docstring (step 4)."""
    p = points3(body_points, "body_points", 10)
    pl = np.asarray(couch_plane, dtype=np.float64)
    if pl.shape != (4,) or not np.all(np.isfinite(pl)) or np.linalg.norm(pl[:3]) < 1e-9:
        raise ValueError(f"couch_plane={pl.tolist()}; allowed: 4 finite numbers (a, b, c, d), normal ≠ 0")
    nrm = np.linalg.norm(pl[:3])
    z = pl[:3] / nrm
    d = pl[3] / nrm
    h = p @ z + d  # height above the couch
    flat = p - np.outer(h, z)
    c0 = flat.mean(axis=0)
    q = flat - c0
    # in-plane basis, then PCA of the footprint
    e1 = np.cross(z, [1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.cross(z, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(z, e1)
    uv = np.stack([q @ e1, q @ e2], axis=1)
    cov = uv.T @ uv / len(uv)
    evals, evecs = np.linalg.eigh(cov)
    if evals[1] <= 1e-10:
        raise DegenerateInputError("body_points are collinear or a single point; allowed: a body-sized cloud")
    main = evecs[:, 1]
    y = main[0] * e1 + main[1] * e2
    s = q @ y
    lo, hi = np.percentile(s, [0.5, 99.5])
    mid = 0.5 * (lo + hi)
    # head = the end holding more of the body's volume: height-weighted centroid of a 2 cm footprint grid
    cell = 0.02
    t = q @ np.cross(z, y)
    key = np.stack([np.floor(s / cell), np.floor(t / cell)], axis=1).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    hmax = np.zeros(inv.max() + 1)
    np.maximum.at(hmax, inv, np.maximum(h, 0.0))
    s_cell = np.zeros(inv.max() + 1)
    s_cell[inv] = s
    if float((hmax * (s_cell - mid)).sum()) < 0:
        y = -y
        s = -s
        lo, hi = -hi, -lo
        mid = -mid
    x = np.cross(y, z)
    tx = q @ x
    xlo, xhi = np.percentile(tx, [0.5, 99.5])
    origin = c0 + mid * y + 0.5 * (xlo + xhi) * x
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = origin
    return T


def _cell_key(p: FloatArray, e: FloatArray, cell: float = SUPPORT_CELL) -> NDArray[np.int64]:
    k = np.floor(p @ e / cell).astype(np.int64) + (1 << 20)  # cells of a ±50 km plane at 5 cm
    return np.asarray(k[:, 0] << 21 | k[:, 1], dtype=np.int64)


def _support_ratio(fine: FloatArray, plane: FloatArray, inliers: FloatArray, distance: float,
                   e: FloatArray) -> float:
    """Points ``distance``–``3 distance`` below ``plane`` over points ``0``–``distance`` below it, counted in the
    :data:`SUPPORT_CELL` cells (in-plane basis ``e``, 3×2) that its ``inliers`` occupy."""
    r = fine @ plane[:3] + plane[3]
    near = (r < 0.0) & (r >= -3.0 * distance)
    rn = r[near][np.isin(_cell_key(fine[near], e), _cell_key(inliers, e))]
    upper = int((rn >= -distance).sum())
    return float((rn < -distance).sum()) / max(upper, 1)


def _cell_flatness(plane: FloatArray, inliers: FloatArray, distance: float, e: FloatArray) -> float:
    """RMS over the cells holding ≥ 10 ``inliers`` (weighted by their counts) of the cells' median distances to
    ``plane``, over ``distance``: the noise averages out in a cell, the surface's shape does not. Cells of
    :data:`SUPPORT_CELL`, doubled (up to 4×) until at least half the inliers lie in such cells (a sparse
    cloud)."""
    r = inliers @ plane[:3] + plane[3]
    for f in (1, 2, 4):
        key = _cell_key(inliers, e, SUPPORT_CELL * f)
        order = np.lexsort((r, key))
        k, rs = key[order], r[order]
        starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
        counts = np.diff(np.r_[starts, len(k)])
        ok = counts >= 10
        if counts[ok].sum() >= 0.5 * len(r):
            break
    if not ok.any():
        return float("inf")
    med = 0.5 * (rs[starts + (counts - 1) // 2] + rs[starts + counts // 2])
    return float(np.sqrt(np.sum(counts[ok] * med[ok] ** 2) / counts[ok].sum()) / distance)


def _plane_candidates(
    fine: FloatArray, up: FloatArray, distance: float, max_planes: int, min_points: int, search_voxel: float
) -> list[tuple[FloatArray, FloatArray]]:
    """Horizontal, table-sized planes that support (module docstring, step 2), peeled off by RANSAC on a
    ``search_voxel`` copy, refitted to the ``fine`` points within ``distance``: (plane (4,), fine inliers)."""
    out: list[tuple[FloatArray, FloatArray]] = []
    rest = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(fine)).voxel_down_sample(search_voxel)
    min_coarse = max(3, int(min_points * len(rest.points) / max(1, len(fine))))
    for _ in range(max_planes):
        if len(rest.points) < max(3, min_coarse):
            break
        plane, inl = rest.segment_plane(distance_threshold=distance, ransac_n=3, num_iterations=1000)
        if len(inl) < min_coarse:
            break
        pl = np.asarray(plane, dtype=np.float64)
        pl /= np.linalg.norm(pl[:3])
        if pl[:3] @ up < 0:
            pl = -pl
        peel: list[int] | NDArray[np.int64] = inl
        if float(np.arccos(np.clip(pl[:3] @ up, -1.0, 1.0))) <= HORIZONTAL_TOLERANCE:
            pts = fine[np.abs(fine @ pl[:3] + pl[3]) <= distance]
            if len(pts) >= min_points:
                c = pts.mean(axis=0)
                nrm = np.linalg.svd(pts - c, full_matrices=False)[2][2]
                nrm = nrm if nrm @ up > 0 else -nrm
                pl = np.array([*nrm, -float(nrm @ c)])
                pts = fine[np.abs(fine @ pl[:3] + pl[3]) <= distance]
                cen = pts - pts.mean(axis=0)
                flat = cen - np.outer(cen @ pl[:3], pl[:3])
                ev = np.linalg.eigh(flat.T @ flat / len(flat))[1][:, 1:]
                span = np.percentile(flat @ ev, 99, axis=0) - np.percentile(flat @ ev, 1, axis=0)
                if (span.min() >= MIN_PLANE_EXTENT and _cell_flatness(pl, pts, distance, ev) < FLATNESS
                        and _support_ratio(fine, pl, pts, distance, ev) < SUPPORT_RATIO):
                    out.append((pl, pts))
            # the whole noisy layer goes at once (a far floor's noise exceeds the RANSAC threshold)
            coarse = np.asarray(rest.points)
            peel = np.flatnonzero(np.abs(coarse @ pl[:3] + pl[3]) <= PEEL_BAND * distance)
        rest = rest.select_by_index(np.asarray(peel, dtype=np.int64).tolist(), invert=True)
    return out


def segment_body(
    points: ArrayLike,
    *,
    up: ArrayLike = (0.0, 0.0, 1.0),
    voxel: float = 0.005,
    plane_distance: float = 0.01,
    cluster_eps: float = 0.03,
    max_planes: int = 6,
    seed: int = 0,
) -> Exploration:
    """Couch plane, body points and body frame of a cloud (N×3, metres, ``up`` the room's vertical) — steps
    1–4 of the module docstring. Raises :class:`~rus_gym.errors.DegenerateInputError` for an empty cloud, a
    cloud without a table-sized horizontal plane, or a couch with nothing on it."""
    p = points3(points, "points", 100)
    u = np.asarray(up, dtype=np.float64)
    if u.shape != (3,) or not np.isfinite(u).all() or np.linalg.norm(u) < 1e-9:
        raise ValueError(f"up={np.asarray(up).tolist()}; allowed: a non-zero 3-vector")
    u = u / np.linalg.norm(u)
    positive("voxel", voxel)
    positive("plane_distance", plane_distance)
    positive("cluster_eps", cluster_eps)
    o3d.utility.random.seed(int(seed))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).voxel_down_sample(voxel)
    fused = np.asarray(pc.points, dtype=np.float64).copy()
    min_plane = max(50, len(fused) // 100)
    cands = _plane_candidates(fused, u, plane_distance, max_planes, min_plane, max(0.02, voxel))
    if not cands:
        raise DegenerateInputError(
            f"points: no horizontal plane of at least {MIN_PLANE_EXTENT} m × {MIN_PLANE_EXTENT} m found "
            f"(RANSAC, {plane_distance} m); allowed: a cloud of a couch (with z = up) and a body on it")
    body: FloatArray | None = None
    couch: FloatArray | None = None
    for pl, inl in sorted(cands, key=lambda c: -float(c[1].mean(axis=0) @ u)):
        h = fused @ pl[:3] + pl[3]
        # footprint: the plane's inlier box (in the plane's principal axes) + 5 cm
        c0 = inl.mean(axis=0)
        flat_i = (inl - c0) - np.outer((inl - c0) @ pl[:3], pl[:3])
        ev = np.linalg.eigh(flat_i.T @ flat_i / len(flat_i))[1][:, 1:]
        lo = np.percentile(flat_i @ ev, 0.5, axis=0) - 0.05
        hi = np.percentile(flat_i @ ev, 99.5, axis=0) + 0.05
        fp = ((fused - c0) - np.outer((fused - c0) @ pl[:3], pl[:3])) @ ev
        inside = np.all((fp >= lo) & (fp <= hi), axis=1)
        above = inside & (h > BODY_HEIGHT_RANGE[0]) & (h < BODY_HEIGHT_RANGE[1])
        if above.sum() >= 50:
            body, couch = fused[above], pl
            break
    if body is None or couch is None:
        raise DegenerateInputError(
            "points: the couch plane carries no body (fewer than 50 points 1 cm – 0.6 m above it); "
            "allowed: a cloud with a body lying on the couch")
    # largest DBSCAN cluster, clustered on a 1 cm copy
    bc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(body))
    coarse = bc.voxel_down_sample(max(0.01, voxel))
    lab_c = np.asarray(coarse.cluster_dbscan(eps=cluster_eps, min_points=4, print_progress=False))
    if lab_c.size == 0 or lab_c.max() < 0:
        raise DegenerateInputError(f"points: the body points form no cluster (DBSCAN eps={cluster_eps} m)")
    _, nn = cKDTree(np.asarray(coarse.points)).query(body)
    lab = lab_c[nn]
    big = int(np.argmax(np.bincount(lab[lab >= 0])))
    body = body[lab == big]
    if len(body) < 50:
        raise DegenerateInputError(f"points: the body cluster has {len(body)} points; allowed: at least 50")
    return Exploration(points=fused, couch_plane=couch, body_points=body, T_world_body=body_frame(body, couch))


def _look_at(eye: FloatArray, target: FloatArray, up: FloatArray) -> FloatArray:
    """Camera pose (OpenCV axes: z forward, x right, y down) at ``eye`` looking at ``target``."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = eye
    return T


def exploration_views(scene: Scene, n_views: int = 4, *, camera_height: float = 1.6,
                      standoff: float = 0.9) -> list[FloatArray]:
    """Camera poses ``T_world_camera`` of the exploration: ``n_views`` base poses alternating between the
    couch's two long sides, spread along it, ``standoff`` beyond its edge, the camera ``camera_height`` above
    the floor looking across the couch's centre line."""
    check_range("n_views", n_views, 1, 64)
    g = scene.model.geom("couch")
    d = scene.data
    c = np.asarray(d.geom_xpos[g.id], dtype=np.float64)
    R = np.asarray(d.geom_xmat[g.id], dtype=np.float64).reshape(3, 3)
    hx, hy, hz = (float(v) for v in scene.model.geom_size[g.id])
    top = c + R[:, 2] * hz
    floor_z = top[2] - 2 * hz
    views = []
    for k in range(n_views):
        side = 1.0 if k % 2 == 0 else -1.0
        per_side = (n_views + (1 if side > 0 else 0)) // 2
        j = k // 2
        frac = 0.0 if per_side == 1 else (j / (per_side - 1) - 0.5) * 1.2
        along = frac * hy
        eye = top + R[:, 0] * side * (hx + standoff) + R[:, 1] * along
        eye[2] = floor_z + camera_height
        target = top + R[:, 1] * along * 0.8 - R[:, 0] * side * 0.1
        views.append(_look_at(eye, target, np.array([0.0, 0.0, 1.0])))
    return views


def explore_body(
    scene: Scene,
    *,
    n_views: int = 4,
    seed: int | None = 0,
    camera: RGBDCamera | None = None,
    stride: int = 1,
    camera_height: float = 1.6,
    standoff: float = 0.9,
) -> Exploration:
    """Exploration of the room (module docstring): ``n_views`` RGB-D captures (Azure Kinect NFOV binned by
    default, noise from ``seed``; ``None`` = noise-free; every ``stride``-th pixel), self-filtered, fused in
    the world frame, then :func:`segment_body`."""
    from rus_gym.world.camera import RGBDCamera

    if camera is None:
        # the Azure Kinect's NFOV 2×2-binned mode (320 × 288), a quarter of the rays of the unbinned one
        from rus_gym.world.camera import CameraIntrinsics

        cam = RGBDCamera("azure_kinect", intrinsics=CameraIntrinsics(320, 288, 252.0, 252.0, 159.5, 143.5))
    else:
        cam = camera
    rng = None if seed is None else np.random.default_rng(seed)
    clouds = []
    for T in exploration_views(scene, n_views, camera_height=camera_height, standoff=standoff):
        depth, _ = cam.capture(scene, T, rng)
        reg = cam.last_regions
        if reg is not None:
            depth = np.where((reg == 3) | (reg == 4), 0.0, depth).astype(np.float32)
        pts, ok = cam.deproject(depth)
        s = int(stride)
        pc = pts[::s, ::s][ok[::s, ::s]]
        clouds.append(pc @ T[:3, :3].T + T[:3, 3])
    allp = np.concatenate(clouds) if clouds else np.zeros((0, 3))
    return segment_body(allp, seed=0 if seed is None else int(seed))


# --------------------------------------------------------------------------------------------------------
# atlas registration
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AtlasRegistration:
    """``T_world_atlas``: a similarity (3×3 block ``s·R``, uniform ``scale`` s) from the atlas frame to the
    world; ICP's ``fitness`` (inlier fraction) and ``inlier_rmse`` (m); the registered ``atlas``."""

    T_world_atlas: FloatArray
    scale: float
    fitness: float
    inlier_rmse: float
    atlas: Atlas

    def structure(self, name: str) -> FloatArray:
        """``world O_i = T_world_atlas · atlas O_i`` (M×3, world frame) of atlas structure ``name``."""
        check_choice("name", name, self.atlas.organs)
        return self.to_world(self.atlas.organs[name])

    def to_world(self, points_atlas: ArrayLike) -> FloatArray:
        """Atlas-frame points (N×3) in the world frame."""
        p = np.asarray(points_atlas, dtype=np.float64)
        return p @ self.T_world_atlas[:3, :3].T + self.T_world_atlas[:3, 3]


Registration = AtlasRegistration
"""Alias of :class:`AtlasRegistration` (the name the issue uses; :class:`rus_gym.pipeline.cloud.Registration`
is Tang's view registration)."""


def register_atlas(
    atlas: Atlas,
    exploration: Exploration,
    *,
    max_distances: tuple[float, ...] = (0.10, 0.04, 0.015),
    tukey_k: float | None = 0.02,
    voxel: float = 0.008,
) -> AtlasRegistration:
    """Scale, then ICP, of the atlas skin to the subject's body cloud (module docstring). ``max_distances``: the
    ICP stages' correspondence distances (m; empty: the scaled frame alignment alone); ``tukey_k``: the Tukey
    loss width (m) of the robust point-to-plane ICP, ``None`` for plain least squares."""
    if len(exploration.body_points) < 50:
        raise DegenerateInputError(
            f"exploration.body_points has {len(exploration.body_points)} points; allowed: at least 50")
    T_wb = as_transform(exploration.T_world_body, "exploration.T_world_body")
    skin = np.asarray(atlas.surface, dtype=np.float64)
    skin = skin[skin[:, 2] > 0.005]
    T_ab = body_frame(skin, np.array([0.0, 0.0, 1.0, 0.0]))  # the atlas's own body frame, same rule
    T_ba = np.linalg.inv(T_ab)
    s = exploration.body_length / _extent(skin, T_ab, 1)
    check_range("scale", s, 0.5, 2.0)
    T0 = T_wb @ np.diag([s, s, s, 1.0]) @ T_ba
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(skin @ T0[:3, :3].T + T0[:3, 3]))
    src = src.voxel_down_sample(voxel)
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(exploration.body_points)).voxel_down_sample(voxel)
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel, max_nn=30))
    tgt.orient_normals_to_align_with_direction(exploration.couch_plane[:3])
    reg = o3d.pipelines.registration
    est = (reg.TransformationEstimationPointToPlane() if tukey_k is None else
           reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=positive("tukey_k", tukey_k))))
    T_icp = np.eye(4)
    for dmax in max_distances:
        res = reg.registration_icp(src, tgt, positive("max_distances", dmax), T_icp, est,
                                   reg.ICPConvergenceCriteria(max_iteration=60))
        T_icp = np.asarray(res.transformation)
    ev = reg.evaluate_registration(src, tgt, float(max_distances[-1]) if max_distances else 0.015, T_icp)
    return AtlasRegistration(T_world_atlas=T_icp @ T0, scale=float(s), fitness=float(ev.fitness),
                             inlier_rmse=float(ev.inlier_rmse), atlas=atlas)


# --------------------------------------------------------------------------------------------------------
# ASSD
# --------------------------------------------------------------------------------------------------------


def surface_shell(points: ArrayLike, spacing: float) -> FloatArray:
    """Boundary of a volumetric point set: centres of the occupied ``spacing`` voxels with an empty
    6-neighbour, after a morphological closing (3×3×3) and hole filling of the occupancy — so a thinned voxel
    cloud (the atlas keeps every k-th voxel) yields its outer surface, not the gaps between its points."""
    from scipy import ndimage

    p = points3(points, "points", 1)
    positive("spacing", spacing)
    idx = np.floor(p / spacing).astype(np.int64)
    lo = idx.min(axis=0) - 2
    ext = idx.max(axis=0) - lo + 3
    if int(np.prod(ext)) > 50_000_000:
        raise ValueError(f"spacing={spacing!r} m gives a {ext.tolist()} voxel grid; allowed: ≤ 5e7 voxels")
    occ = np.zeros(tuple(int(e) for e in ext), dtype=bool)
    rel = idx - lo
    occ[rel[:, 0], rel[:, 1], rel[:, 2]] = True
    occ = ndimage.binary_fill_holes(ndimage.binary_closing(occ, structure=np.ones((3, 3, 3), dtype=bool)) | occ)
    inner = ndimage.binary_erosion(occ, structure=ndimage.generate_binary_structure(3, 1))
    cells = np.argwhere(occ & ~inner) + lo
    return np.asarray((cells + 0.5) * spacing, dtype=np.float64)


def assd(a: ArrayLike, b: ArrayLike, *, surface_spacing: float | None = None) -> float:
    """Average symmetric surface distance (m) between point sets ``a`` and ``b`` (module docstring)."""
    pa = points3(a, "a", 1)
    pb = points3(b, "b", 1)
    if surface_spacing is not None:
        pa = surface_shell(pa, surface_spacing)
        pb = surface_shell(pb, surface_spacing)
    da, _ = cKDTree(pb).query(pa)
    db, _ = cKDTree(pa).query(pb)
    return float((da.sum() + db.sum()) / (len(pa) + len(pb)))
