"""ARUS calibration and planning (003_5c615332ef8e7054.txt, sections II-B to II-D) on plain arrays.

Three stages, each usable on a user's own data (numpy arrays in, numpy arrays out; open3d and OpenCV inside):

**Camera-to-flange hand-eye calibration (II-B, AX = XB).** ``EE T_C`` from pairs ``{O T_EE, C T_obj}_i`` of
robot poses and calibration-board poses. The paper solves it with ViSP; we run every OpenCV solver
(``cv2.calibrateHandEye``: Tsai–Lenz, Park–Martin, Horaud, Andreff, Daniilidis) and compare them against the
known truth (:func:`compare_hand_eye_methods`). The board views are simulated by projecting the inner corners
of a chessboard with the camera intrinsics (the scene's RGB-D preset), adding Gaussian pixel noise and
recovering ``C T_obj`` with ``cv2.solvePnP`` — the same chain as detected corners on real images
(:func:`simulate_handeye_views`).

**Ultrasound-to-flange calibration with a sphere phantom (II-C, Eq. 2–4).** Each B-mode frame of a small
sphere shows a disc; its centre ``p_i^I = [u, v, 0, 1]`` (pixels) is found by a RANSAC circle fit to the
disc's boundary (:func:`sphere_centres`; the paper: "processed by a RANSAC algorithm to estimate its centre").
Eq. 2, ``min Σ_i |O T_EE,i · EE T_I · T_s · p_i^I − p^O|``, is solved by :func:`calibrate_us` with
``scipy.optimize.least_squares`` over the 6 parameters of ``EE T_I`` (Eq. 4) and, when the sphere position
``p^O`` is not known from trilateration, its 3 coordinates too; ``T_s = diag(s_x, s_y, 1, 1)`` is the pixel
size (given, or estimated as well with ``estimate_scale=True``). The residual is reported as the paper does:
the RMSE of the sphere positions ``O T_EE,i EE T_I T_s p_i^I`` about ``p^O`` (Eq. 3; 2.75 mm, sd 1.04 mm in
the paper). :func:`simulate_sphere_frames` renders the frames with the suite's ultrasound simulator (a
12 MHz linear probe over a 5 mm scattering sphere in water). Our choice: the sum in Eq. 2 is taken of squared
norms (least squares), the paper writes the norm.

**ROI and scan trajectory (II-D).** From a depth cloud: a RANSAC plane for the table, the points at least
1 cm above it, the region bounded by four fiducial markers, 8 mm voxel down-sampling, conversion to the base
frame (Eq. 1), statistical outlier removal and a surface mesh (:func:`arus_roi`); then the trajectory, an
``N × 7`` array of rows ``[p_x, p_y, p_z, q_x, q_y, q_z, q_w]`` (position in metres, unit quaternion in
**x, y, z, w** order, as the paper writes ``p_i^US``) 0.5 mm apart, the probe's z axis along the inward
surface normal and its x axis (the array) in one constant direction (:func:`arus_trajectory`). The paper
lets an operator pick the path's markers on the mesh in a GUI; without ``waypoints`` we take the object's
centreline along its long axis (principal axis in the table plane), from end to end less ``end_margin``.
Quaternions are kept on one hemisphere along the trajectory (each row's dot product with the previous is
positive; the first has ``q_w ≥ 0``), so interpolating consecutive rows never turns the long way round.

:func:`plan_from_scene` runs the planning stage in a simulated scene: the eye-in-hand camera moved above the
target, one RGB-D capture, virtual fiducials around the target (their detection in the colour image is not
simulated: the markers' positions are exact), :func:`arus_roi` and :func:`arus_trajectory`.

Parameters the paper does not give (our choices): RANSAC plane tolerance 4 mm (twice the depth noise of a
D435 at 0.5 m), 300 hypotheses scored on 5000 points; statistical outlier removal with 10 neighbours and
2 σ (on an 8 mm grid a forearm has only a few hundred points); mesh by a Delaunay triangulation in the table
plane (the cloud is one view of a surface above a table: a height field), triangles with an edge longer than
3 voxels dropped; trajectory normals from the mesh's vertex normals (barycentric interpolation at the
ray-cast hit) smoothed along the path over σ = 5 mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import as_transform, invert
from rus_gym.pipeline._checks import points3, positive

if TYPE_CHECKING:
    from rus_gym.world.camera import RGBDCamera
    from rus_gym.world.scene import Scene

__all__ = [
    "Roi",
    "SceneCloud",
    "TablePlane",
    "arus_roi",
    "arus_trajectory",
    "capture_scene_cloud",
    "fiducial_rectangle",
    "fit_table_plane",
    "plan_from_scene",
    "scene_fiducials",
    "trajectory_transforms",
]

FloatArray = NDArray[np.float64]

OBJECT_MIN_HEIGHT: Final = 0.01
"""ARUS II-D: points less than 1 cm above the table plane are dropped."""
ROI_VOXEL: Final = 0.008
"""ARUS II-D: voxel size of the down-sampling, m."""
TRAJECTORY_SPACING: Final = 0.0005
"""ARUS II-D: consecutive trajectory poses are 0.5 mm apart."""


# ======================================================================================================
# ROI (II-D)
# ======================================================================================================


@dataclass(frozen=True)
class TablePlane:
    """A plane ``n · p + d = 0`` with unit normal ``n`` pointing to the side of the viewpoint (up)."""

    normal: FloatArray
    offset: float
    inliers: NDArray[np.bool_]
    rmse: float

    def height(self, points: ArrayLike) -> FloatArray:
        """Signed distance of points (…×3) above the plane, m."""
        return np.asarray(points, dtype=np.float64) @ self.normal + self.offset


def _plane_basis(n: FloatArray, hint: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    a = np.array([1.0, 0.0, 0.0]) if hint is None else np.asarray(hint, dtype=np.float64)
    if abs(float(a @ n)) > 0.9 * np.linalg.norm(a):
        a = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = a - (a @ n) * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def fit_table_plane(
    points: ArrayLike,
    *,
    distance: float = 0.004,
    iterations: int = 300,
    max_points: int = 5000,
    viewpoint: ArrayLike = (0.0, 0.0, 0.0),
    seed: int = 0,
) -> TablePlane:
    """RANSAC plane (Fischler & Bolles 1981) of the dominant flat surface, refit by least squares to its
    inliers; ``distance`` is the inlier tolerance (m). Hypotheses are scored on at most ``max_points``
    points drawn with ``seed`` (deterministic); the normal is oriented toward ``viewpoint`` (the camera: the
    origin of a camera-frame cloud)."""
    p = points3(points, "points", 3)
    positive("distance", distance)
    if int(iterations) < 1:
        raise ValueError(f"iterations={iterations!r} is not allowed; allowed: an integer >= 1")
    rng = np.random.default_rng(seed)
    sub = p if len(p) <= max_points else p[rng.choice(len(p), int(max_points), replace=False)]
    idx = rng.integers(0, len(sub), size=(int(iterations), 3))
    a, b, c = sub[idx[:, 0]], sub[idx[:, 1]], sub[idx[:, 2]]
    n = np.cross(b - a, c - a)
    nn = np.linalg.norm(n, axis=1)
    ok = nn > 1e-12
    if not ok.any():
        raise DegenerateInputError(
            f"points: all {len(p)} points are collinear or coincide; allowed: a cloud spanning a plane"
        )
    n = n[ok] / nn[ok, None]
    d = -np.einsum("ij,ij->i", n, a[ok])
    counts = (np.abs(sub @ n.T + d) < distance).sum(axis=0)
    best = int(np.argmax(counts))
    normal, off = n[best], float(d[best])
    inl = np.abs(p @ normal + off) < distance
    for _ in range(2):  # least-squares refit (SVD) to the inliers, then re-select them
        q = p[inl]
        if len(q) < 3:
            break
        cen = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - cen, full_matrices=False)
        normal = vt[2]
        off = -float(normal @ cen)
        inl = np.abs(p @ normal + off) < distance
    if inl.sum() < 3:
        raise DegenerateInputError(
            f"points: no plane holds 3 points within distance={distance} m; allowed: a cloud with a table"
        )
    vp = np.asarray(viewpoint, dtype=np.float64)
    if float(vp @ normal + off) < 0:
        normal, off = -normal, -off
    rmse = float(np.sqrt(np.mean((p[inl] @ normal + off) ** 2)))
    return TablePlane(normal.copy(), off, inl, rmse)


def _convex_polygon(xy: FloatArray, name: str) -> FloatArray:
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(xy)
    except (QhullError, ValueError) as e:
        raise DegenerateInputError(
            f"{name}: the markers are collinear or coincide; allowed: at least 3 markers enclosing an area"
        ) from e
    return np.asarray(xy[hull.vertices])  # counter-clockwise


def _inside_convex(xy: FloatArray, poly: FloatArray) -> NDArray[np.bool_]:
    inside = np.ones(len(xy), dtype=bool)
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        e = b - a
        inside &= e[0] * (xy[:, 1] - a[1]) - e[1] * (xy[:, 0] - a[0]) >= 0.0
    return inside


@dataclass(frozen=True, eq=False)
class Roi:
    """The target of the scan (II-D), in the output frame of :func:`arus_roi` (the base frame).

    ``points``: down-sampled object points (M×3); ``mesh``: their surface (open3d ``TriangleMesh`` with vertex
    normals pointing away from the table); ``plane_normal`` / ``plane_offset``: the table (``n·p + d = 0``, n
    up); ``centre``: the points' centroid; ``long_axis`` / ``cross_axis``: principal directions in the table
    plane (long: the object's length); ``n_table``: RANSAC inliers; ``n_object``: points kept before
    down-sampling."""

    points: FloatArray
    mesh: o3d.geometry.TriangleMesh
    plane_normal: FloatArray
    plane_offset: float
    centre: FloatArray
    long_axis: FloatArray
    cross_axis: FloatArray
    n_table: int
    n_object: int


def _mesh_height_field(points: FloatArray, n: FloatArray, e1: FloatArray, e2: FloatArray, max_edge: float
                       ) -> o3d.geometry.TriangleMesh:
    from scipy.spatial import Delaunay, QhullError

    xy = np.stack([points @ e1, points @ e2], axis=1)
    try:
        tri = Delaunay(xy).simplices
    except (QhullError, ValueError) as e:
        raise DegenerateInputError(
            f"points: the {len(points)} object points do not span an area in the table plane"
        ) from e
    v = points[tri]
    edges = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 1], v[:, 0] - v[:, 2]], axis=1)
    keep = np.linalg.norm(edges, axis=2).max(axis=1) <= max_edge
    tri = tri[keep]
    if len(tri) == 0:
        raise DegenerateInputError(
            f"points: no triangle of the object surface has edges below {max_edge * 1e3:.0f} mm; the cloud is "
            "too sparse for a mesh"
        )
    # orient every triangle counter-clockwise seen from above (normal toward n)
    v = points[tri]
    up = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]) @ n
    tri[up < 0] = tri[up < 0][:, ::-1]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(points), o3d.utility.Vector3iVector(tri))
    mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    return mesh


def arus_roi(
    points: ArrayLike,
    fiducials: ArrayLike | None = None,
    *,
    T_base_cloud: ArrayLike | None = None,
    min_height: float = OBJECT_MIN_HEIGHT,
    voxel: float = ROI_VOXEL,
    plane_distance: float = 0.004,
    viewpoint: ArrayLike = (0.0, 0.0, 0.0),
    outlier_neighbors: int = 10,
    outlier_std: float = 2.0,
    seed: int = 0,
) -> Roi:
    """ARUS II-D: the scan target of a depth cloud, in the base frame.

    ``points``: N×3 cloud (m) in the camera frame (or any frame with the table in view); ``fiducials``: K ≥ 3
    marker positions (K×3, same frame) — the paper's four markers; points whose projection on the table lies
    outside the markers' convex hull are dropped. ``T_base_cloud``: Eq. 1's ``O T_EE · EE T_C`` (identity if
    omitted: the output stays in the cloud's frame). ``viewpoint``: a point on the camera's side of the table
    (the camera origin for camera-frame clouds). Steps, in the paper's order: RANSAC table plane
    (:func:`fit_table_plane`), points ≥ ``min_height`` above it, fiducial region, voxel down-sampling,
    conversion to the base frame, statistical outlier removal, surface mesh.
    """
    p = points3(points, "points", 3)
    positive("min_height", min_height, allow_zero=True)
    positive("voxel", voxel)
    plane = fit_table_plane(p, distance=plane_distance, viewpoint=viewpoint, seed=seed)
    n, d = plane.normal, plane.offset
    keep = p @ n + d >= min_height
    e1, e2 = _plane_basis(n)
    if fiducials is not None:
        f = points3(fiducials, "fiducials", 3)
        poly = _convex_polygon(np.stack([f @ e1, f @ e2], axis=1), "fiducials")
        keep &= _inside_convex(np.stack([p @ e1, p @ e2], axis=1), poly)
    obj = p[keep]
    if len(obj) < 10:
        raise DegenerateInputError(
            f"points: {len(obj)} points lie {min_height * 1e3:.0f} mm or more above the table"
            + (" inside the fiducials" if fiducials is not None else "")
            + "; allowed: an object of at least 10 points on the table (check fiducials, min_height)"
        )
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obj)).voxel_down_sample(float(voxel))
    T = np.eye(4) if T_base_cloud is None else as_transform(T_base_cloud, "T_base_cloud")
    cloud.transform(T)
    if len(cloud.points) > outlier_neighbors + 1:
        cloud, _ = cloud.remove_statistical_outlier(nb_neighbors=int(outlier_neighbors),
                                                    std_ratio=positive("outlier_std", outlier_std, unit="σ"))
    q = np.asarray(cloud.points, dtype=np.float64)
    if len(q) < 4:
        raise DegenerateInputError(
            f"points: {len(q)} object points remain after {voxel * 1e3:.0f} mm down-sampling; allowed: an "
            "object spanning several voxels"
        )
    nb = T[:3, :3] @ n
    db = d - float(nb @ T[:3, 3])
    c = q.mean(axis=0)
    b1, b2 = _plane_basis(nb)
    xy = np.stack([(q - c) @ b1, (q - c) @ b2], axis=1)
    w, v = np.linalg.eigh(xy.T @ xy)
    long2 = v[:, 1]
    long_axis = long2[0] * b1 + long2[1] * b2
    long_axis /= np.linalg.norm(long_axis)
    if long_axis[int(np.argmax(np.abs(long_axis)))] < 0:  # a deterministic sign: largest component positive
        long_axis = -long_axis
    cross_axis = np.cross(nb, long_axis)
    mesh = _mesh_height_field(q, nb, b1, b2, 3.0 * float(voxel))
    return Roi(q, mesh, nb, db, c, long_axis, cross_axis, int(plane.inliers.sum()), len(obj))


# ======================================================================================================
# trajectory (II-D)
# ======================================================================================================


def _quats(R: FloatArray) -> FloatArray:
    """(N, 4) quaternions (x, y, z, w) of rotations (N, 3, 3), hemisphere-continuous, the first w ≥ 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()  # scalar last: x, y, z, w
    if q[0, 3] < 0:
        q[0] = -q[0]
    s = np.sign(np.einsum("ij,ij->i", q[1:], q[:-1]))
    s[s == 0] = 1.0
    q[1:] *= np.cumprod(s)[:, None]
    return q


def _raycast_mesh(mesh: o3d.geometry.TriangleMesh, origins: FloatArray, direction: FloatArray
                  ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Hits (N×3) of rays ``origins + t·direction`` on ``mesh``, the interpolated vertex normals, hit mask."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    rays = np.concatenate([origins, np.broadcast_to(direction, origins.shape)], axis=1).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
    t = ans["t_hit"].numpy().astype(np.float64)
    hit = np.isfinite(t)
    prim = ans["primitive_ids"].numpy().astype(np.int64)
    uv = ans["primitive_uvs"].numpy().astype(np.float64)
    pos = origins + t[:, None] * direction
    tri = np.asarray(mesh.triangles)
    vn = np.asarray(mesh.vertex_normals)
    normals = np.zeros_like(origins)
    if hit.any():
        ids = tri[prim[hit]]
        u, v = uv[hit, 0], uv[hit, 1]
        nrm = (1 - u - v)[:, None] * vn[ids[:, 0]] + u[:, None] * vn[ids[:, 1]] + v[:, None] * vn[ids[:, 2]]
        normals[hit] = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    return pos, normals, hit


def _centreline(roi: Roi, end_margin: float, bin_width: float) -> FloatArray:
    """Plane coordinates (a along the long axis, b across) of the object's centreline, dense in a."""
    rel = roi.points - roi.centre
    a = rel @ roi.long_axis
    b = rel @ roi.cross_axis
    lo, hi = float(a.min()) + end_margin, float(a.max()) - end_margin
    if hi - lo < 2 * TRAJECTORY_SPACING:
        raise DegenerateInputError(
            f"roi: the object is {(a.max() - a.min()) * 1e3:.1f} mm long; allowed: longer than twice "
            f"end_margin={end_margin * 1e3:.1f} mm"
        )
    edges = np.arange(a.min(), a.max() + bin_width, bin_width)
    mids, cen = [], []
    for k in range(len(edges) - 1):
        m = (a >= edges[k]) & (a < edges[k + 1])
        if m.sum() >= 2:
            mids.append(0.5 * (edges[k] + edges[k + 1]))
            cen.append(0.5 * (b[m].min() + b[m].max()))
    deg = min(2, max(0, len(mids) - 1))
    coef = np.polyfit(mids, cen, deg) if mids else np.zeros(1)
    aa = np.linspace(lo, hi, max(int(np.ceil((hi - lo) / (TRAJECTORY_SPACING / 2))), 2))
    return np.stack([aa, np.polyval(coef, aa)], axis=1)


def arus_trajectory(
    roi: Roi,
    spacing: float = TRAJECTORY_SPACING,
    *,
    waypoints: ArrayLike | None = None,
    end_margin: float = 0.01,
    x_axis: ArrayLike | None = None,
    direction: ArrayLike | None = None,
    normal_smoothing: float = 0.005,
) -> FloatArray:
    """ARUS II-D: the scan trajectory over ``roi`` as an ``N × 7`` array ``[x, y, z, qx, qy, qz, qw]``.

    Positions lie on the ROI's surface mesh ``spacing`` apart (arc length; 0.5 mm in the paper). Each pose's
    z axis is the inward surface normal (the probe looks into the target), its x axis the projection of
    ``x_axis`` (default: the ROI's cross axis — the array across the object, a transverse scan; the paper
    keeps "the yaw angle constant relative to the EE"), y = z × x. ``waypoints`` (K ≥ 2 points, the paper's
    markers picked on the mesh): the path runs through their projections on the surface, in order; otherwise
    along the object's centreline from end to end less ``end_margin``. Normals are smoothed along the path
    with a Gaussian of σ = ``normal_smoothing`` (m; 0: none). Quaternion order x, y, z, w, hemisphere-
    continuous (module docstring). ``direction``: the centreline path runs toward it (default: along the
    ROI's long axis as :func:`arus_roi` orients it)."""
    from scipy.ndimage import gaussian_filter1d

    if not isinstance(roi, Roi):
        raise TypeError(f"roi must be a rus_gym.pipeline.arus.Roi (from arus_roi), got {type(roi).__name__}")
    ds = positive("spacing", spacing)
    if ds > 0.05:
        raise ValueError(f"spacing={spacing!r} is out of range; allowed: (0, 0.05] m")
    positive("end_margin", end_margin, allow_zero=True)
    positive("normal_smoothing", normal_smoothing, allow_zero=True)
    n = roi.plane_normal
    if waypoints is not None:
        w = points3(waypoints, "waypoints", 2)
        rel = w - roi.centre
        ab = np.stack([rel @ roi.long_axis, rel @ roi.cross_axis], axis=1)
        seg = np.linalg.norm(np.diff(ab, axis=0), axis=1)
        if seg.sum() < 2 * ds:
            raise DegenerateInputError(
                f"waypoints span {seg.sum() * 1e3:.2f} mm in the table plane; allowed: at least 2 × spacing"
            )
        s = np.concatenate([[0.0], np.cumsum(seg)])
        t = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / (ds / 2))), 2))
        ab = np.stack([np.interp(t, s, ab[:, 0]), np.interp(t, s, ab[:, 1])], axis=1)
    else:
        ab = _centreline(roi, float(end_margin), 2.0 * float(np.median(_nn_spacing(roi.points))))
        if direction is not None:
            dv = np.asarray(direction, dtype=np.float64)
            if dv.shape != (3,) or not np.all(np.isfinite(dv)):
                raise ValueError(f"direction={direction!r} is not allowed; allowed: a finite 3-vector")
            if float(dv @ roi.long_axis) < 0:
                ab = ab[::-1]
    top = float(np.max((roi.points - roi.centre) @ n)) + 0.05
    origins = roi.centre + ab[:, :1] * roi.long_axis + ab[:, 1:] * roi.cross_axis + top * n
    pos, nrm, hit = _raycast_mesh(roi.mesh, origins, -n)
    if hit.sum() < 2:
        raise DegenerateInputError(
            "roi: the path misses the surface mesh" + (" (check the waypoints)" if waypoints is not None else "")
        )
    # keep the longest run of hits (a path leaving the mesh ends there)
    runs = np.flatnonzero(np.diff(np.concatenate([[0], hit.astype(np.int8), [0]])))
    starts, ends = runs[::2], runs[1::2]
    k = int(np.argmax(ends - starts))
    pos, nrm = pos[starts[k]:ends[k]], nrm[starts[k]:ends[k]]
    if normal_smoothing > 0 and len(pos) > 2:
        # the same Gaussian on positions and normals: an 8 mm mesh has kinks at its edges, which would make
        # the chords between equal-arc samples shorter than ``spacing``
        step = float(np.linalg.norm(pos[-1] - pos[0])) / (len(pos) - 1)
        sig = float(normal_smoothing) / max(step, 1e-9)
        pos = gaussian_filter1d(pos, sig, axis=0, mode="nearest")
        nrm = gaussian_filter1d(nrm, sig, axis=0, mode="nearest")
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    if arc[-1] < 2 * ds:
        raise DegenerateInputError(
            f"roi: the path on the surface is {arc[-1] * 1e3:.2f} mm long; allowed: at least 2 × spacing"
        )
    ts = np.arange(0.0, arc[-1] + 1e-12, ds)
    P = np.stack([np.interp(ts, arc, pos[:, i]) for i in range(3)], axis=1)
    Nn = np.stack([np.interp(ts, arc, nrm[:, i]) for i in range(3)], axis=1)
    Nn /= np.linalg.norm(Nn, axis=1, keepdims=True)
    z = -Nn
    xr = roi.cross_axis if x_axis is None else np.asarray(x_axis, dtype=np.float64)
    if xr.shape != (3,) or not np.all(np.isfinite(xr)) or np.linalg.norm(xr) < 1e-9:
        raise ValueError(f"x_axis={x_axis!r} is not allowed; allowed: a finite non-zero 3-vector")
    x = xr[None, :] - np.einsum("ij,j->i", z, xr)[:, None] * z
    xn = np.linalg.norm(x, axis=1)
    if np.any(xn < 1e-6 * np.linalg.norm(xr)):
        raise DegenerateInputError("x_axis is parallel to a surface normal; allowed: a direction along the table")
    x /= xn[:, None]
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=2)
    return np.concatenate([P, _quats(R)], axis=1)


def _nn_spacing(points: FloatArray) -> FloatArray:
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=2)
    return np.asarray(d[:, 1])


def trajectory_transforms(trajectory: ArrayLike) -> FloatArray:
    """The ``N × 4 × 4`` poses of an ``N × 7`` trajectory (rows ``x, y, z, qx, qy, qz, qw``)."""
    from scipy.spatial.transform import Rotation

    t = np.asarray(trajectory, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 7 or not np.all(np.isfinite(t)):
        raise ValueError(f"trajectory must be a finite N×7 array (x, y, z, qx, qy, qz, qw), got shape {t.shape}")
    qn = np.linalg.norm(t[:, 3:], axis=1)
    if np.any(qn < 1e-9):
        raise ValueError(f"trajectory row {int(np.argmin(qn))} has a zero quaternion; allowed: unit quaternions")
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(t[:, 3:] / qn[:, None]).as_matrix()
    T[:, :3, 3] = t[:, :3]
    return T


# ======================================================================================================
# planning in a simulated scene
# ======================================================================================================


def fiducial_rectangle(centre: ArrayLike, axis: ArrayLike, up: ArrayLike, length: float, width: float
                       ) -> FloatArray:
    """Four marker positions (4×3) at the corners of a ``length × width`` rectangle centred on ``centre``,
    its length along ``axis`` (projected on the plane normal to ``up``)."""
    c = np.asarray(centre, dtype=np.float64)
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    a = np.asarray(axis, dtype=np.float64)
    a = a - (a @ u) * u
    if np.linalg.norm(a) < 1e-9:
        raise DegenerateInputError(f"axis={axis!r} is parallel to up={up!r}; allowed: a direction along the table")
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    positive("length", length)
    positive("width", width)
    return np.array([c + sa * 0.5 * length * a + sb * 0.5 * width * b
                     for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])


def _forearm_half_widths(scene: Scene, centre_b: FloatArray, a: FloatArray, b: FloatArray, length: float
                         ) -> tuple[float, float]:
    """Half widths (m) of the forearm on either side of its keypoint line, from the skin height map: walking
    out from the line until the skin drops below 1 cm or rises 1 cm above the forearm (the torso)."""
    t = np.arange(0.0, 0.08, 0.002)
    out: list[list[float]] = [[], []]
    for f in np.linspace(-0.35, 0.35, 8):
        c = centre_b[:2] + f * length * a
        h0 = float(scene.skin_height(c[0], c[1]))
        for k, sgn in enumerate((-1.0, 1.0)):
            pts = c[None, :] + sgn * t[:, None] * b[None, :]
            h = scene.skin_height(pts[:, 0], pts[:, 1])
            stop = (h < OBJECT_MIN_HEIGHT) | (h > h0 + 0.01)
            out[k].append(float(t[np.argmax(stop)]) if stop.any() else float(t[-1]))
    return float(np.median(out[0])), float(np.median(out[1]))


def scene_fiducials(scene: Scene, margin: float = 0.01) -> FloatArray:
    """Where the four ARUS markers go in ``scene`` (4×3, world, on the couch/table top): around the left
    forearm of a human subject (from the elbow and wrist keypoints, the forearm's width from the skin height
    map), around the whole object for a bench phantom (its footprint ≥ 1 cm high on the table), widened by
    ``margin`` (m) on every side."""
    Tb = scene.T_world_body
    kp = scene.keypoints
    if kp is not None and np.all(np.isfinite(kp[[7, 9]])):
        e, w = kp[7], kp[9]
        ab = (w - e)[:2]
        L = float(np.linalg.norm(ab))
        a2 = ab / L
        b2 = np.array([-a2[1], a2[0]])
        mid = 0.5 * (e + w)
        h_minus, h_plus = _forearm_half_widths(scene, mid, a2, b2, L)
        c2 = mid[:2] + 0.5 * (h_plus - h_minus) * b2
        centre_b = np.array([c2[0], c2[1], 0.0])
        axis_b = np.array([a2[0], a2[1], 0.0])
        length, width = L + 2 * margin, h_minus + h_plus + 2 * margin
    else:
        hm = scene.heightmap
        mask = hm.z >= OBJECT_MIN_HEIGHT
        if not mask.any():
            raise DegenerateInputError("scene: nothing on the table stands 1 cm high; allowed: a subject or phantom")
        jj, ii = np.nonzero(mask)
        x = hm.x0 + ii * hm.dx
        y = hm.y0 + jj * hm.dy
        lo = np.array([x.min(), y.min()])
        hi = np.array([x.max(), y.max()])
        ext = hi - lo
        centre_b = np.array([*(0.5 * (lo + hi)), 0.0])
        long_y = ext[1] >= ext[0]
        axis_b = np.array([0.0, 1.0, 0.0]) if long_y else np.array([1.0, 0.0, 0.0])
        length = float(max(ext)) + 2 * margin
        width = float(min(ext)) + 2 * margin
    f_body = fiducial_rectangle(centre_b, axis_b, (0.0, 0.0, 1.0), length, width)
    return f_body @ Tb[:3, :3].T + Tb[:3, 3]


def _capture_pose(fiducials_world: FloatArray, up: FloatArray, height: float) -> FloatArray:
    """Camera pose (OpenCV axes) ``height`` above the fiducials' centre, looking down, image x along the
    rectangle's long side."""
    c = fiducials_world.mean(axis=0)
    s1 = fiducials_world[1] - fiducials_world[0]
    s2 = fiducials_world[3] - fiducials_world[0]
    a = s1 if np.linalg.norm(s1) >= np.linalg.norm(s2) else s2
    z = -up / np.linalg.norm(up)
    x = a - (a @ z) * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, c + up * height
    return T


@dataclass(frozen=True, eq=False)
class SceneCloud:
    """One ARUS capture: camera-frame points (N×3) and fiducials (4×3), the true camera pose and the pose
    the robot believes (Eq. 1 with its calibrated ``EE T_C``), both world."""

    points_camera: FloatArray
    fiducials_camera: FloatArray
    T_world_camera: FloatArray
    T_world_camera_estimated: FloatArray
    eye_in_hand: bool


def capture_scene_cloud(
    scene: Scene,
    *,
    camera: RGBDCamera | None = None,
    rng: np.random.Generator | None = None,
    fiducials: ArrayLike | None = None,
    capture_height: float = 0.40,
    T_flange_camera: ArrayLike | None = None,
) -> SceneCloud:
    """ARUS II-D's initial scan: move the eye-in-hand camera ``capture_height`` above the target (the robot
    is reset to that pose by IK), capture one RGB-D frame (the RealSense D435 preset by default; ``rng``
    adds its depth noise) and return the cloud in the camera frame. ``fiducials``: the markers (4×3, world;
    default :func:`scene_fiducials`). ``T_flange_camera``: the hand-eye result the robot uses for Eq. 1
    (default: the true mount). When the scene's camera is not eye-in-hand or the pose is out of reach, the
    arm is turned away and the camera placed at the capture pose directly. The scene is left reset at its
    home pose."""
    from rus_gym.world.camera import RGBDCamera

    cam = camera if camera is not None else RGBDCamera(preset="realsense")
    f_world = scene_fiducials(scene) if fiducials is None else points3(fiducials, "fiducials", 3)
    up = scene.T_world_body[:3, 2]
    positive("capture_height", capture_height)
    T_cam = _capture_pose(f_world, up, float(capture_height))
    eye_in_hand = False
    T_true = T_cam
    T_est = T_cam
    if scene.camera == "eye_in_hand" and scene.T_mount_camera is not None:
        try:
            scene.reset_to_probe_pose(scene.probe_target_for_camera(T_cam))
            eye_in_hand = True
        except ValueError:
            eye_in_hand = False
        if eye_in_hand:
            T_true = scene.T_world_camera()
            Xc = scene.T_mount_camera if T_flange_camera is None else as_transform(T_flange_camera, "T_flange_camera")
            T_est = scene.T_world_flange() @ Xc
    if not eye_in_hand:
        q = scene.q_home.copy()
        q[0] = float(np.clip(q[0] + np.pi, scene.kin.lower[0], scene.kin.upper[0]))
        scene.reset(q)
    depth, _ = cam.capture(scene, T_true, rng)
    pts, ok = cam.deproject(depth)
    p_cam = pts[ok]
    Ti = invert(T_true)
    f_cam = f_world @ Ti[:3, :3].T + Ti[:3, 3]
    scene.reset()
    return SceneCloud(p_cam, f_cam, T_true, T_est, eye_in_hand)


def plan_from_scene(
    scene: Scene,
    *,
    camera: RGBDCamera | None = None,
    rng: np.random.Generator | None = None,
    fiducials: ArrayLike | None = None,
    capture_height: float = 0.40,
    T_flange_camera: ArrayLike | None = None,
    spacing: float = TRAJECTORY_SPACING,
    waypoints: ArrayLike | None = None,
    end_margin: float = 0.01,
    return_roi: bool = False,
) -> Any:
    """ARUS II-D in a simulated scene: :func:`capture_scene_cloud`, :func:`arus_roi` (with the markers and
    Eq. 1's camera pose) and :func:`arus_trajectory`. Returns the ``N × 7`` trajectory in the **world**
    frame (rows ``x, y, z, qx, qy, qz, qw``; probe-face poses on the skin, z into the tissue), or
    ``(trajectory, roi)`` with ``return_roi``. Works on human subjects (the left forearm) and the ARUS
    phantoms (the whole block); see :func:`scene_fiducials`. On a human subject the path runs from the
    elbow to the wrist."""
    cap = capture_scene_cloud(scene, camera=camera, rng=rng, fiducials=fiducials, capture_height=capture_height,
                              T_flange_camera=T_flange_camera)
    roi = arus_roi(cap.points_camera, cap.fiducials_camera, T_base_cloud=cap.T_world_camera_estimated)
    kp = scene.keypoints
    direction = None
    if kp is not None and np.all(np.isfinite(kp[[7, 9]])):
        direction = scene.T_world_body[:3, :3] @ (kp[9] - kp[7])  # elbow → wrist
    traj = arus_trajectory(roi, spacing, waypoints=waypoints, end_margin=end_margin, direction=direction)
    return (traj, roi) if return_roi else traj
