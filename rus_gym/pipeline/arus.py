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
``p^O`` is not known from trilateration (:func:`trilaterate`), its 3 coordinates too; ``T_s = diag(s_x, s_y,
1, 1)`` is the pixel size (given, or estimated as well with ``estimate_scale=True``). The residual is reported
as the paper does:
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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

import cv2
import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import DegenerateInputError, check_choice
from rus_gym.geometry import as_transform, invert
from rus_gym.pipeline._checks import points3, positive

if TYPE_CHECKING:
    from rus_gym.world.camera import RGBDCamera
    from rus_gym.world.scene import Scene

__all__ = [
    "ARUS_CAMERA_MOUNT",
    "ELBOW_CLEARANCE",
    "HAND_EYE_METHODS",
    "OBJECT_MIN_HEIGHT",
    "PLANNER_VERSION",
    "ROI_VOXEL",
    "SPHERE_DETECTORS",
    "TRAJECTORY_SPACING",
    "HandEyeComparison",
    "HandEyeViews",
    "Roi",
    "SceneCloud",
    "SphereFrames",
    "TablePlane",
    "UsCalibration",
    "arus_roi",
    "arus_trajectory",
    "calibrate_hand_eye",
    "calibrate_us",
    "capture_scene_cloud",
    "chessboard_corners",
    "compare_hand_eye_methods",
    "default_flange_image",
    "fiducial_rectangle",
    "fit_table_plane",
    "hand_eye_table",
    "image_frame_in_probe",
    "plan_from_scene",
    "render_handeye_views",
    "rotation_error_deg",
    "scene_fiducials",
    "simulate_handeye_views",
    "simulate_sphere_frames",
    "sphere_centres",
    "trajectory_transforms",
    "trilaterate",
]

FloatArray = NDArray[np.float64]

PLANNER_VERSION: Final = "arus-pipeline-3"
"""Bumped with any change of :func:`plan_from_scene` / :func:`arus_trajectory` that changes their output; plan
caches put it in their keys."""
OBJECT_MIN_HEIGHT: Final = 0.01
"""ARUS II-D: points less than 1 cm above the table plane are dropped."""
ROI_VOXEL: Final = 0.008
"""ARUS II-D: voxel size of the down-sampling, m."""
TRAJECTORY_SPACING: Final = 0.0005
"""ARUS II-D: consecutive trajectory poses are 0.5 mm apart."""
ELBOW_CLEARANCE: Final = 0.03
"""On a human forearm the markers start this far distal of the elbow keypoint (m; our choice): the skin over
the elbow is steep and bumpy."""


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
    up: ArrayLike | None = None,
    max_tilt_deg: float = 30.0,
    seed: int = 0,
) -> TablePlane:
    """RANSAC plane (Fischler & Bolles 1981) of the dominant flat surface, refit by least squares to its
    inliers; ``distance`` is the inlier tolerance (m). Hypotheses are scored on at most ``max_points``
    points drawn with ``seed`` (deterministic); the normal is oriented toward ``viewpoint`` (the camera: the
    origin of a camera-frame cloud). ``up``: the table's approximate normal, if known (e.g. the camera's
    −z when it looks down at the table); hypotheses tilted from it by more than ``max_tilt_deg`` are
    rejected — a curved body can hold more points within a few millimetres of a slanted plane than the
    visible part of the table does."""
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
    a = a[ok]
    if up is not None:
        u = np.asarray(up, dtype=np.float64)
        if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-12:
            raise ValueError(f"up={up!r} is not allowed; allowed: a finite non-zero 3-vector")
        near = np.abs(n @ (u / np.linalg.norm(u))) >= np.cos(np.radians(float(max_tilt_deg)))
        if not near.any():
            raise DegenerateInputError(
                f"points: no plane within max_tilt_deg={max_tilt_deg} of up={up!r}; allowed: a cloud with the table"
            )
        n, a = n[near], a[near]
    d = -np.einsum("ij,ij->i", n, a)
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
    up: ArrayLike | None = None,
    outlier_neighbors: int = 10,
    outlier_std: float = 2.0,
    seed: int = 0,
) -> Roi:
    """ARUS II-D: the scan target of a depth cloud, in the base frame.

    ``points``: N×3 cloud (m) in the camera frame (or any frame with the table in view); ``fiducials``: K ≥ 3
    marker positions (K×3, same frame) — the paper's four markers; points whose projection on the table lies
    outside the markers' convex hull are dropped. ``T_base_cloud``: Eq. 1's ``O T_EE · EE T_C`` (identity if
    omitted: the output stays in the cloud's frame). ``viewpoint``: a point on the camera's side of the table
    (the camera origin for camera-frame clouds); ``up``: the table's approximate normal in the cloud's frame,
    if known (planes tilted more than 30° from it are not the table). Steps, in the paper's order: RANSAC table plane
    (:func:`fit_table_plane`), points ≥ ``min_height`` above it, fiducial region, voxel down-sampling,
    conversion to the base frame, statistical outlier removal, surface mesh.
    """
    p = points3(points, "points", 3)
    positive("min_height", min_height, allow_zero=True)
    positive("voxel", voxel)
    plane = fit_table_plane(p, distance=plane_distance, viewpoint=viewpoint, up=up, seed=seed)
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
    max_tilt_deg: float = 25.0,
    normal_radius: float = 0.015,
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
    ROI's long axis as :func:`arus_roi` orients it). ``max_tilt_deg``: the path is cut to its longest stretch
    where the surface normal is within this angle of the table's (the rounded ends of a forearm or phantom
    would otherwise tilt the probe by 30° and more; our choice: 25°). ``normal_radius``: the normals come from
    a weighted plane fit to the ROI points within this radius of each path point (m; 0: the mesh's vertex
    normals) — near the mesh's border, where the triangles are long and thin, the vertex normals tilt."""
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
    if normal_radius > 0 and hit.any():
        nrm[hit] = _pca_normals(roi.points, pos[hit], float(normal_radius), n)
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
        # smooth the deviation from the end-to-end chord (zero at both ends), so the path keeps its ends
        u = np.linspace(0.0, 1.0, len(pos))[:, None]
        chord = pos[:1] + u * (pos[-1:] - pos[:1])
        pos = chord + gaussian_filter1d(pos - chord, sig, axis=0, mode="constant")
        nrm = gaussian_filter1d(nrm, sig, axis=0, mode="nearest")
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    flat = nrm @ n >= np.cos(np.radians(float(max_tilt_deg)))
    if not flat.any():
        raise DegenerateInputError(
            f"roi: the surface along the path is tilted beyond max_tilt_deg={max_tilt_deg} everywhere"
        )
    runs = np.flatnonzero(np.diff(np.concatenate([[0], flat.astype(np.int8), [0]])))
    starts, ends = runs[::2], runs[1::2]
    k = int(np.argmax(ends - starts))
    pos, nrm = pos[starts[k]:ends[k]], nrm[starts[k]:ends[k]]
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


def _pca_normals(cloud: FloatArray, at: FloatArray, radius: float, up: FloatArray) -> FloatArray:
    """Unit normals (oriented to ``up``) of the least-squares plane through the cloud points within ``radius``
    of each query point (Gaussian weights, σ = radius / 2; at least the 6 nearest points)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(cloud)
    k = int(min(len(cloud), 32))
    d, idx = tree.query(at, k=k)
    d = np.atleast_2d(d)
    idx = np.atleast_2d(idx)
    w = np.exp(-0.5 * (d / (0.5 * radius)) ** 2)
    w[:, 6:] *= d[:, 6:] <= radius
    nb = cloud[idx]
    cen = np.einsum("nk,nkd->nd", w, nb) / w.sum(axis=1, keepdims=True)
    rel = nb - cen[:, None, :]
    cov = np.einsum("nk,nki,nkj->nij", w, rel, rel)
    _, vec = np.linalg.eigh(cov)
    nrm = vec[:, :, 0]
    nrm *= np.where(nrm @ up < 0, -1.0, 1.0)[:, None]
    return np.asarray(nrm)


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
    forearm of a human subject (from :data:`ELBOW_CLEARANCE` distal of the elbow keypoint to the wrist, the
    forearm's width from the skin height map), around the whole object for a bench phantom (its footprint
    ≥ 1 cm high on the table), widened by ``margin`` (m) on every side."""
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
        # from ELBOW_CLEARANCE distal of the elbow (the skin over the elbow is steep and bumpy) to the wrist
        c2 = mid[:2] + 0.5 * (h_plus - h_minus) * b2 + 0.5 * ELBOW_CLEARANCE * a2
        centre_b = np.array([c2[0], c2[1], 0.0])
        axis_b = np.array([a2[0], a2[1], 0.0])
        length, width = L - ELBOW_CLEARANCE + 2 * margin, h_minus + h_plus + 2 * margin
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
    up_cam = cap.T_world_camera_estimated[:3, :3].T @ scene.T_world_body[:3, 2]  # the couch's normal, roughly
    roi = arus_roi(cap.points_camera, cap.fiducials_camera, T_base_cloud=cap.T_world_camera_estimated, up=up_cam)
    kp = scene.keypoints
    direction = None
    if kp is not None and np.all(np.isfinite(kp[[7, 9]])):
        direction = scene.T_world_body[:3, :3] @ (kp[9] - kp[7])  # elbow → wrist
    traj = arus_trajectory(roi, spacing, waypoints=waypoints, end_margin=end_margin, direction=direction)
    return (traj, roi) if return_roi else traj


# ======================================================================================================
# camera-to-flange hand-eye calibration (II-B)
# ======================================================================================================

HAND_EYE_METHODS: Final[dict[str, int]] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
"""OpenCV's AX = XB solvers by name: Tsai & Lenz 1989, Park & Martin 1994, Horaud & Dornaika 1995, Andreff et
al. 1999, Daniilidis 1999."""

ARUS_CAMERA_MOUNT: Final = np.array(
    [[0.0, -1.0, 0.0, 0.075], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.03], [0.0, 0.0, 0.0, 1.0]]
)
"""Default true ``EE T_C`` of the simulated views: the scene's eye-in-hand mount (75 mm beside the probe axis,
30 mm along it) with the image turned 90° about the optical axis, so that no axis of X is trivially aligned."""


def rotation_error_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """The angle (degrees) of ``R_a R_bᵀ``."""
    Ra = np.asarray(R_a, dtype=np.float64)
    Rb = np.asarray(R_b, dtype=np.float64)
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _rotvec_to_matrix(r: FloatArray) -> FloatArray:
    from scipy.spatial.transform import Rotation

    return np.asarray(Rotation.from_rotvec(r).as_matrix())


@dataclass(frozen=True, eq=False)
class HandEyeViews:
    """Simulated calibration data (II-B): per view ``i`` the flange pose ``O T_EE,i`` (``R_gripper2base``,
    ``t_gripper2base``) and the board pose ``C T_obj,i`` recovered by ``cv2.solvePnP`` from noisy corners
    (``R_target2cam``, ``t_target2cam``); ``corners_px`` (n×K×2) the noisy corners; ``reprojection_px`` the
    RMS reprojection error of the PnP solutions; the truth ``T_flange_camera`` and ``T_base_board``."""

    R_gripper2base: FloatArray
    t_gripper2base: FloatArray
    R_target2cam: FloatArray
    t_target2cam: FloatArray
    corners_px: FloatArray
    reprojection_px: float
    T_flange_camera: FloatArray
    T_base_board: FloatArray
    camera_matrix: FloatArray


def chessboard_corners(board: tuple[int, int] = (9, 6), square: float = 0.025) -> FloatArray:
    """Inner corners (K×3, board frame, z = 0) of a chessboard with ``board`` = (columns, rows) inner corners,
    ``square`` m apart, in OpenCV's order (row by row)."""
    nx, ny = int(board[0]), int(board[1])
    if nx < 2 or ny < 2:
        raise ValueError(f"board={board!r} is not allowed; allowed: at least 2 × 2 inner corners")
    positive("square", square)
    g = np.stack(np.meshgrid(np.arange(nx), np.arange(ny)), axis=-1).reshape(-1, 2).astype(np.float64)
    return np.concatenate([g * float(square), np.zeros((len(g), 1))], axis=1)


def simulate_handeye_views(
    n_views: int = 20,
    *,
    T_flange_camera: ArrayLike | None = None,
    camera_matrix: ArrayLike | None = None,
    image_size: tuple[int, int] = (640, 480),
    board: tuple[int, int] = (9, 6),
    square: float = 0.025,
    pixel_noise: float = 0.2,
    distance: tuple[float, float] = (0.30, 0.55),
    max_tilt_deg: float = 35.0,
    max_roll_deg: float = 60.0,
    robot_noise_mm: float = 0.0,
    robot_noise_deg: float = 0.0,
    seed: int | np.random.Generator = 0,
) -> HandEyeViews:
    """Views of a chessboard from an eye-in-hand camera (II-B), the board fixed on the table.

    Each view: the camera at a random ``distance`` (m) from the board centre, up to ``max_tilt_deg`` from the
    board's normal, looking at a point near the centre, rolled by up to ``max_roll_deg`` about its optical
    axis; views whose corners leave the image are drawn again. The corners are projected with
    ``camera_matrix`` (default the scene's RealSense D435 preset), Gaussian noise of ``pixel_noise`` px
    added, and the board pose recovered by ``cv2.solvePnP``; the flange pose is ``T_base_camera · X⁻¹`` with
    ``X = T_flange_camera`` (default :data:`ARUS_CAMERA_MOUNT`), optionally perturbed by the robot's own
    error (``robot_noise_mm``, ``robot_noise_deg``, 1σ per axis)."""
    if int(n_views) < 3:
        raise ValueError(f"n_views={n_views!r} is not allowed; allowed: at least 3 views (2 motions)")
    positive("pixel_noise", pixel_noise, allow_zero=True, unit="px")
    positive("robot_noise_mm", robot_noise_mm, allow_zero=True, unit="mm")
    positive("robot_noise_deg", robot_noise_deg, allow_zero=True, unit="deg")
    if not 0 < distance[0] <= distance[1]:
        raise ValueError(f"distance={distance!r} is not allowed; allowed: 0 < near <= far (m)")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    X = ARUS_CAMERA_MOUNT.copy() if T_flange_camera is None else as_transform(T_flange_camera, "T_flange_camera")
    if camera_matrix is None:
        from rus_gym.world.camera import CAMERA_PRESETS

        K = CAMERA_PRESETS["realsense"].intrinsics.K
    else:
        K = np.asarray(camera_matrix, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"camera_matrix must be a 3×3 pinhole matrix with fx, fy > 0, got {K.tolist()}")
    W, H = int(image_size[0]), int(image_size[1])
    obj = chessboard_corners(board, square)
    centre = obj.mean(axis=0)
    # the board on the table 0.5 m in front of the robot base, turned 20° about the vertical
    c20, s20 = np.cos(np.radians(20.0)), np.sin(np.radians(20.0))
    T_base_board = np.array([[c20, -s20, 0, 0.45], [s20, c20, 0, -0.05], [0, 0, 1, 0.0], [0, 0, 0, 1.0]])
    T_base_board[:3, 3] -= T_base_board[:3, :3] @ centre
    dist0 = np.zeros(5)
    Rg: list[FloatArray] = []
    tg: list[FloatArray] = []
    Rt: list[FloatArray] = []
    tt: list[FloatArray] = []
    corners: list[FloatArray] = []
    err2: list[float] = []
    tries = 0
    while len(Rg) < int(n_views):
        tries += 1
        if tries > 100 * int(n_views):
            raise DegenerateInputError(
                f"no board view fits the {W}×{H} image at distance={distance!r}; allowed: a larger distance or "
                "a smaller board"
            )
        d = rng.uniform(*distance)
        tilt = np.radians(rng.uniform(0.0, max_tilt_deg))
        az = rng.uniform(0.0, 2 * np.pi)
        eye_b = centre + d * np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        look = centre + np.array([*rng.uniform(-0.3, 0.3, 2) * float(square) * 2, 0.0])
        z = look - eye_b
        z /= np.linalg.norm(z)
        a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        x = a - (a @ z) * z
        x /= np.linalg.norm(x)
        R_bc = np.stack([x, np.cross(z, x), z], axis=1)
        roll = np.radians(rng.uniform(-max_roll_deg, max_roll_deg))
        cr, sr = np.cos(roll), np.sin(roll)
        R_bc = R_bc @ np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]])
        T_board_cam = np.eye(4)
        T_board_cam[:3, :3], T_board_cam[:3, 3] = R_bc, eye_b
        T_cam_board = invert(T_board_cam)
        uv, _ = cv2.projectPoints(obj, cv2.Rodrigues(T_cam_board[:3, :3])[0], T_cam_board[:3, 3], K, dist0)
        uv = uv.reshape(-1, 2)
        if not (np.all(uv[:, 0] > 5) and np.all(uv[:, 0] < W - 6) and np.all(uv[:, 1] > 5)
                and np.all(uv[:, 1] < H - 6)):
            continue
        uvn = uv + rng.normal(0.0, float(pixel_noise), uv.shape)
        ok, rvec, tvec = cv2.solvePnP(obj, uvn, K, dist0, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        rep, _ = cv2.projectPoints(obj, rvec, tvec, K, dist0)
        err2.append(np.mean(np.sum((rep.reshape(-1, 2) - uvn) ** 2, axis=1)))
        T_base_flange = T_base_board @ T_board_cam @ invert(X)
        if robot_noise_mm > 0 or robot_noise_deg > 0:
            T_base_flange = T_base_flange.copy()
            T_base_flange[:3, 3] += rng.normal(0.0, robot_noise_mm * 1e-3, 3)
            dR = _rotvec_to_matrix(rng.normal(0.0, np.radians(robot_noise_deg), 3))
            T_base_flange[:3, :3] = dR @ T_base_flange[:3, :3]
        Rg.append(T_base_flange[:3, :3])
        tg.append(T_base_flange[:3, 3])
        Rt.append(np.asarray(cv2.Rodrigues(rvec)[0], dtype=np.float64))
        tt.append(np.asarray(tvec, dtype=np.float64).ravel())
        corners.append(uvn)
    return HandEyeViews(np.array(Rg), np.array(tg), np.array(Rt), np.array(tt), np.array(corners),
                        float(np.sqrt(np.mean(err2))), X, T_base_board, K)


def _rotations(R: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(R, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == 3:  # rotation vectors
        a = _rotvec_to_matrix(a)
    if a.ndim != 3 or a.shape[1:] != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be n rotation matrices (n×3×3) or rotation vectors (n×3), got shape "
                         f"{np.shape(R)}")
    err = np.abs(np.einsum("nij,nkj->nik", a, a) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(a)
    bad = np.flatnonzero((err > 1e-4) | (det < 0))
    if bad.size:
        raise ValueError(f"{name}[{int(bad[0])}] is not a rotation matrix (orthonormal, det +1)")
    return a


def _translations(t: ArrayLike, n: int, name: str) -> FloatArray:
    a = np.asarray(t, dtype=np.float64)
    if a.shape in ((n, 3, 1), (n, 1, 3)):
        a = a.reshape(n, 3)
    if a.shape != (n, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite translations (n×3, m), got shape {np.shape(t)}")
    return a


def _check_motion_diversity(R_g: FloatArray, min_angle_deg: float = 1.0) -> None:
    """AX = XB needs two relative motions with non-parallel rotation axes (Tsai & Lenz 1989)."""
    from scipy.spatial.transform import Rotation

    rel = np.einsum("nji,njk->nik", R_g[:1], R_g[1:])  # R_0ᵀ R_i
    rv = Rotation.from_matrix(rel).as_rotvec()
    ang = np.linalg.norm(rv, axis=1)
    big = rv[ang > np.radians(min_angle_deg)]
    if len(big) >= 2:
        ax = big / np.linalg.norm(big, axis=1, keepdims=True)
        if np.max(np.linalg.norm(np.cross(ax[0], ax), axis=1)) > np.sin(np.radians(min_angle_deg)):
            return
    raise DegenerateInputError(
        "R_gripper2base: the robot poses turn about fewer than two distinct axes (by more than "
        f"{min_angle_deg}°); allowed: views with rotations about at least two non-parallel axes"
    )


def calibrate_hand_eye(
    R_gripper2base: ArrayLike,
    t_gripper2base: ArrayLike,
    R_target2cam: ArrayLike,
    t_target2cam: ArrayLike,
    method: str = "park",
) -> FloatArray:
    """ARUS II-B: ``EE T_C`` (4×4, the camera in the flange frame) from n ≥ 3 pairs of flange poses in the base
    (``O T_EE,i``) and board poses in the camera (``C T_obj,i``), with ``cv2.calibrateHandEye``. Rotations
    as n×3×3 matrices or n×3 rotation vectors; translations in metres. ``method``: one of
    :data:`HAND_EYE_METHODS`."""
    check_choice("method", method, HAND_EYE_METHODS)
    Rg = _rotations(R_gripper2base, "R_gripper2base")
    n = len(Rg)
    if n < 3:
        raise DegenerateInputError(f"R_gripper2base holds {n} poses; allowed: at least 3 (2 motions)")
    tg = _translations(t_gripper2base, n, "t_gripper2base")
    Rt = _rotations(R_target2cam, "R_target2cam")
    if len(Rt) != n:
        raise ValueError(f"R_target2cam holds {len(Rt)} poses, R_gripper2base {n}; allowed: one per view")
    tt = _translations(t_target2cam, n, "t_target2cam")
    _check_motion_diversity(Rg)
    R, t = cv2.calibrateHandEye(list(Rg), list(tg.reshape(n, 3, 1)), list(Rt), list(tt.reshape(n, 3, 1)),
                                method=HAND_EYE_METHODS[method])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64).ravel()
    if not np.all(np.isfinite(T)):
        raise DegenerateInputError(f"method={method!r}: cv2.calibrateHandEye returned no finite solution")
    return T


@dataclass(frozen=True)
class HandEyeComparison:
    """One row of :func:`compare_hand_eye_methods`: errors against the truth (NaN without one) and the spread
    of the board pose ``O T_obj,i = O T_EE,i X C T_obj,i`` over the views (a residual needing no truth)."""

    method: str
    rotation_error_deg: float
    translation_error_mm: float
    board_spread_mm: float
    board_spread_deg: float
    time_ms: float
    T_flange_camera: FloatArray

    def row(self) -> dict[str, float | str]:
        return {"method": self.method, "rotation_error_deg": self.rotation_error_deg,
                "translation_error_mm": self.translation_error_mm, "board_spread_mm": self.board_spread_mm,
                "board_spread_deg": self.board_spread_deg, "time_ms": self.time_ms}


def compare_hand_eye_methods(
    R_gripper2base: ArrayLike,
    t_gripper2base: ArrayLike,
    R_target2cam: ArrayLike,
    t_target2cam: ArrayLike,
    T_true: ArrayLike | None = None,
    methods: Sequence[str] = tuple(HAND_EYE_METHODS),
) -> list[HandEyeComparison]:
    """Every method of :data:`HAND_EYE_METHODS` on the same data (a method that finds no solution gets a row
    of NaN); errors against ``T_true`` (the known ``EE T_C``, if any) and the board-pose spread (RMS distance
    of the board origins from their mean, mm; RMS angle of the board rotations from their chordal mean,
    degrees)."""
    import time

    from scipy.spatial.transform import Rotation

    Tt = None if T_true is None else as_transform(T_true, "T_true")
    Rg = _rotations(R_gripper2base, "R_gripper2base")
    n = len(Rg)
    tg = _translations(t_gripper2base, n, "t_gripper2base")
    Rt = _rotations(R_target2cam, "R_target2cam")
    tt = _translations(t_target2cam, len(Rt), "t_target2cam")
    _check_motion_diversity(Rg)  # degenerate data fail every method: say so once
    rows = []
    for m in methods:
        t0 = time.perf_counter()
        try:
            X = calibrate_hand_eye(Rg, tg, Rt, tt, method=m)
        except (DegenerateInputError, cv2.error):  # this method found no solution: a row of NaN names it
            nan = float("nan")
            rows.append(HandEyeComparison(m, nan, nan, nan, nan, (time.perf_counter() - t0) * 1e3,
                                          np.full((4, 4), np.nan)))
            continue
        dt = (time.perf_counter() - t0) * 1e3
        Rb = np.einsum("nij,jk,nkl->nil", Rg, X[:3, :3], Rt)
        pb = np.einsum("nij,nj->ni", Rg, tt @ X[:3, :3].T + X[:3, 3]) + tg
        spread_mm = float(np.sqrt(np.mean(np.sum((pb - pb.mean(axis=0)) ** 2, axis=1)))) * 1e3
        Rm = Rotation.from_matrix(Rb).mean().as_matrix()
        spread_deg = float(np.sqrt(np.mean([rotation_error_deg(r, Rm) ** 2 for r in Rb])))
        if Tt is None:
            er, et = float("nan"), float("nan")
        else:
            er = rotation_error_deg(X[:3, :3], Tt[:3, :3])
            et = float(np.linalg.norm(X[:3, 3] - Tt[:3, 3])) * 1e3
        rows.append(HandEyeComparison(m, er, et, spread_mm, spread_deg, dt, X))
    return rows


def hand_eye_table(rows: Sequence[HandEyeComparison]) -> str:
    """The comparison as a markdown table."""
    out = ["| method | rotation error (deg) | translation error (mm) | board spread (mm) | board spread (deg) |",
           "|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r.method} | {r.rotation_error_deg:.3f} | {r.translation_error_mm:.2f} | "
                   f"{r.board_spread_mm:.2f} | {r.board_spread_deg:.3f} |")
    return "\n".join(out)


# ======================================================================================================
# ultrasound-to-flange calibration with a sphere phantom (II-C, Eq. 2–4)
# ======================================================================================================


def image_frame_in_probe(probe: Any) -> FloatArray:
    """``T_probe_image`` of a scan-converted image (:class:`rus_gym.ultrasound.ProbeGeometry`): pixel
    ``p^I = [u, v, 0, 1]`` (u = column, v = row) at ``T_s p^I = (s u, s v, 0)`` in the image frame, whose
    origin is the centre of pixel (0, 0), x along the columns (the probe's x, the array), y down the rows
    (the probe's z, the beam) and z = x × y (the probe's −y)."""
    x0, z0, px = probe.image_extent()
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    T[:3, 3] = [x0 + 0.5 * px, 0.0, z0 + 0.5 * px]
    return T


def default_flange_image(probe: Any) -> FloatArray:
    """The true ``EE T_I`` of the simulated calibration: the scene's linear probe on the flange (F/T sensor
    plus probe length along the flange z) with a holder error of 1.5 mm and 1.2° (a 3-D printed part's
    tolerance; our choice), times :func:`image_frame_in_probe`."""
    from rus_gym.world.probes import PROBE_SHAPES
    from rus_gym.world.sensors import FT_SENSOR_THICKNESS

    T_fp = np.eye(4)
    T_fp[:3, :3] = _rotvec_to_matrix(np.radians(1.2) * np.array([0.6, -0.8, 0.0]))
    T_fp[:3, 3] = [0.0012, -0.0009, FT_SENSOR_THICKNESS + PROBE_SHAPES["linear"].length]
    return T_fp @ image_frame_in_probe(probe)


@dataclass(frozen=True, eq=False)
class SphereFrames:
    """Simulated sphere-phantom calibration data: B-mode ``frames`` (n×H×W uint8), the flange poses the robot
    reports ``T_base_flange`` (n×4×4), the pixel size, and the truth — ``T_flange_image``, the sphere's
    position and radius (base frame, m), the sphere centre's projection in each image ``centres_px`` (n×2,
    u = column, v = row) and the image plane's distance from the centre ``elevation_mm``."""

    frames: NDArray[np.uint8]
    T_base_flange: FloatArray
    pixel_mm: float
    T_flange_image: FloatArray
    sphere_position: FloatArray
    sphere_radius: float
    centres_px: FloatArray
    elevation_mm: FloatArray


def simulate_sphere_frames(
    n_frames: int = 60,
    *,
    sphere_radius: float = 0.005,
    sphere_position: ArrayLike = (0.45, 0.0, 0.10),
    sphere_tissue: str = "pva",
    T_flange_image: ArrayLike | None = None,
    probe: Any = None,
    depth_range: tuple[float, float] = (0.015, 0.045),
    max_tilt_deg: float = 25.0,
    elevation_sd: float = 0.0003,
    robot_noise_mm: float = 0.0,
    seed: int = 0,
) -> SphereFrames:
    """B-mode frames of a sphere in a water tank (II-C, Fig. 2) from the suite's ultrasound simulator.

    The sphere (``sphere_tissue``, radius ``sphere_radius``) sits at ``sphere_position`` in the robot's base
    frame; the probe (default the ARUS 12 MHz linear probe, 6 cm, 256² image) images it from random poses:
    beam turned by any angle about its axis and tilted by up to ``max_tilt_deg``, the sphere anywhere across
    the middle 60 % of the array and at ``depth_range``, the image plane ``N(0, elevation_sd)`` m from the
    sphere's centre (the plane never passes exactly through it). ``robot_noise_mm``: 1σ error of the
    reported flange positions. Deterministic in ``seed``."""
    from rus_gym.anatomy.tissues import label
    from rus_gym.anatomy.volume import LabelVolume
    from rus_gym.ultrasound import Simulator, linear_probe

    n = int(n_frames)
    if n < 4:
        raise ValueError(f"n_frames={n_frames!r} is not allowed; allowed: at least 4 frames")
    r = positive("sphere_radius", sphere_radius)
    c = np.asarray(sphere_position, dtype=np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f"sphere_position={sphere_position!r} is not allowed; allowed: 3 finite numbers (m)")
    positive("elevation_sd", elevation_sd, allow_zero=True)
    pr = linear_probe(out_size=256) if probe is None else probe
    if not 0 < depth_range[0] < depth_range[1] <= pr.depth:
        raise ValueError(f"depth_range={depth_range!r} is not allowed; allowed: 0 < near < far <= {pr.depth} m")
    X = default_flange_image(pr) if T_flange_image is None else as_transform(T_flange_image, "T_flange_image")
    T_pi = image_frame_in_probe(pr)
    T_flange_probe = X @ invert(T_pi)
    rng = np.random.default_rng(seed)
    # a fine volume around the sphere (0.1 mm) inside a coarse water tank (2 mm) — finest first
    sp = 1e-4
    half = r + 0.002
    m = int(np.ceil(2 * half / sp)) + 1
    ax = np.arange(m) * sp - half
    gx, gy, gz = np.meshgrid(ax, ax, ax, indexing="ij")
    lab = np.full((m, m, m), label("water"), np.uint8)
    lab[gx**2 + gy**2 + gz**2 <= r * r] = label(sphere_tissue)
    fine = LabelVolume(lab, np.full(3, sp), c - half, name="sphere")
    tank_half = pr.depth + 0.04
    mt = int(np.ceil(2 * tank_half / 0.002)) + 1
    tank = LabelVolume(np.full((mt, mt, mt), label("water"), np.uint8), np.full(3, 0.002), c - tank_half,
                       name="water_tank")
    sim = Simulator([fine, tank], pr, seed=seed)
    R_down = np.diag([1.0, -1.0, -1.0])  # beam (probe z) pointing down the base z
    frames = np.empty((n, pr.out_size, pr.out_size), np.uint8)
    T_bf = np.empty((n, 4, 4))
    centres = np.empty((n, 2))
    elev = np.empty(n)
    half_w = 0.3 * pr.width
    for i in range(n):
        yaw = rng.uniform(-np.pi, np.pi)
        tilt = _rotvec_to_matrix(np.append(rng.uniform(-1.0, 1.0, 2) * np.radians(max_tilt_deg) / np.sqrt(2), 0.0))
        cy, sy = np.cos(yaw), np.sin(yaw)
        R = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]]) @ R_down @ tilt
        q = np.array([rng.uniform(-half_w, half_w), rng.normal(0.0, float(elevation_sd)), rng.uniform(*depth_range)])
        T_bp = np.eye(4)
        T_bp[:3, :3], T_bp[:3, 3] = R, c - R @ q
        frames[i] = sim.render(T_bp).bmode
        T = T_bp @ invert(T_flange_probe)
        if robot_noise_mm > 0:
            T[:3, 3] += rng.normal(0.0, robot_noise_mm * 1e-3, 3)
        T_bf[i] = T
        row, col = pr.probe_to_pixel(q[0], q[2])
        centres[i] = (float(col), float(row))
        elev[i] = q[1] * 1e3
    return SphereFrames(frames, T_bf, pr.image_extent()[2] * 1e3, X, c, r, centres, elev)


def _circle_ransac(P: FloatArray, rng: np.random.Generator, iterations: int, tol: float
                   ) -> tuple[FloatArray, float] | None:
    """RANSAC circle (3-point circumcircles), refit by the algebraic least-squares circle (Kåsa 1976) to the
    best hypothesis' inliers. ``P``: (m, 2) boundary points."""
    if len(P) < 5:
        return None
    idx = rng.integers(0, len(P), size=(iterations, 3))
    a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    d = 2.0 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1]) + c[:, 0] * (a[:, 1] - b[:, 1]))
    ok = np.abs(d) > 1e-9
    if not ok.any():
        return None
    a, b, c, d = a[ok], b[ok], c[ok], d[ok]
    na, nb, nc = (a**2).sum(1), (b**2).sum(1), (c**2).sum(1)
    ux = (na * (b[:, 1] - c[:, 1]) + nb * (c[:, 1] - a[:, 1]) + nc * (a[:, 1] - b[:, 1])) / d
    uy = (na * (c[:, 0] - b[:, 0]) + nb * (a[:, 0] - c[:, 0]) + nc * (b[:, 0] - a[:, 0])) / d
    rad = np.hypot(a[:, 0] - ux, a[:, 1] - uy)
    res = np.abs(np.hypot(P[None, :, 0] - ux[:, None], P[None, :, 1] - uy[:, None]) - rad[:, None])
    best = int(np.argmax((res < tol).sum(axis=1)))
    inl = res[best] < tol
    Q = P[inl] if inl.sum() >= 3 else P
    A = np.column_stack([2.0 * Q[:, 0], 2.0 * Q[:, 1], np.ones(len(Q))])
    sol, *_ = np.linalg.lstsq(A, (Q**2).sum(axis=1), rcond=None)
    cx, cyy = float(sol[0]), float(sol[1])
    r2 = float(sol[2]) + cx * cx + cyy * cyy
    if r2 <= 0:
        return None
    return np.array([cx, cyy]), float(np.sqrt(r2))


SPHERE_DETECTORS: Final = ("ransac", "hough")
"""Circle finders of :func:`sphere_centres`."""


def sphere_centres(
    frames: ArrayLike,
    *,
    method: str = "ransac",
    min_radius_px: float = 4.0,
    max_radius_px: float | None = None,
    inlier_px: float = 1.5,
    iterations: int = 200,
    seed: int = 0,
) -> tuple[FloatArray, FloatArray]:
    """The sphere's cross-section in each B-mode frame (II-C, Fig. 2): centres ``p_i^I`` as (u, v) pixels
    (u = column, v = row) and radii (px); NaN rows where none is found.

    ``method="ransac"`` (the paper's): Gaussian blur, Otsu threshold, closing and opening, the most circular
    connected region of at least ``min_radius_px``, a RANSAC circle fit to its outer boundary (``inlier_px``
    tolerance). ``method="hough"``: ``cv2.HoughCircles`` on the blurred frame (the strongest circle)."""
    check_choice("method", method, SPHERE_DETECTORS)
    F = np.asarray(frames)
    if F.ndim == 2:
        F = F[None]
    if F.ndim != 3 or F.shape[0] == 0 or min(F.shape[1:]) < 8:
        raise ValueError(f"frames must be a non-empty n×H×W (or H×W) image stack, got shape {np.shape(frames)}")
    positive("min_radius_px", min_radius_px, unit="px")
    rmax = float(max(F.shape[1:]) / 2 if max_radius_px is None else positive("max_radius_px", max_radius_px, unit="px"))
    rng = np.random.default_rng(seed)
    centres = np.full((len(F), 2), np.nan)
    radii = np.full(len(F), np.nan)
    k_close = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    k_open = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    for i, f in enumerate(F):
        img = f if f.dtype == np.uint8 else np.clip(f, 0, 255).astype(np.uint8)
        blur = cv2.GaussianBlur(img, (0, 0), 1.5)
        if method == "hough":
            circ = cv2.HoughCircles(blur, cv2.HOUGH_GRADIENT, dp=1, minDist=float(max(F.shape[1:])), param1=100,
                                    param2=12, minRadius=int(min_radius_px), maxRadius=int(rmax))
            if circ is not None:
                centres[i] = circ[0, 0, :2]
                radii[i] = circ[0, 0, 2]
            continue
        thr, _ = cv2.threshold(blur, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        mask = (blur > max(thr, 10)).astype(np.uint8)
        mask = cv2.morphologyEx(cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k_close), cv2.MORPH_OPEN, k_open)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        best, score = None, 0.0
        for cnt in contours:
            area = cv2.contourArea(cnt)
            (_, _), rad = cv2.minEnclosingCircle(cnt)
            if rad < min_radius_px or rad > rmax or area <= 0:
                continue
            s = area / (np.pi * rad * rad)  # 1 for a disc
            if s > score:
                best, score = cnt, s
        if best is None or score < 0.5:
            continue
        fit = _circle_ransac(best.reshape(-1, 2).astype(np.float64), rng, int(iterations), float(inlier_px))
        if fit is not None:
            centres[i], radii[i] = fit
    return centres, radii


@dataclass(frozen=True, eq=False)
class UsCalibration:
    """Result of :func:`calibrate_us`: ``T_ee_image`` (Eq. 4, ``EE T_I``), the pixel size ``pixel_mm``
    (s_x, s_y of ``T_s``), the sphere position in the base frame, and the residual as the paper reports it:
    ``residuals_mm`` = ``|O T_EE,i EE T_I T_s p_i^I − p^O|`` per frame, their RMSE and standard deviation."""

    T_ee_image: FloatArray
    pixel_mm: tuple[float, float]
    sphere_position: FloatArray
    rmse_mm: float
    sd_mm: float
    residuals_mm: FloatArray
    n_frames: int

    @property
    def T_s(self) -> FloatArray:
        """The scale matrix ``T_s = diag(s_x, s_y, 1, 1)`` (m per pixel)."""
        return np.diag([self.pixel_mm[0] * 1e-3, self.pixel_mm[1] * 1e-3, 1.0, 1.0])

    def pixels_to_base(self, T_base_ee: ArrayLike, uv: ArrayLike) -> FloatArray:
        """Eq. 3: base-frame points (m×3) of pixels ``uv`` (m×2: u = column, v = row) of a frame taken at
        flange pose ``T_base_ee``."""
        T = as_transform(T_base_ee, "T_base_ee")
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        q = np.column_stack([p[:, 0] * self.pixel_mm[0] * 1e-3, p[:, 1] * self.pixel_mm[1] * 1e-3,
                             np.zeros(len(p))])
        M = T @ self.T_ee_image
        return np.asarray(q @ M[:3, :3].T + M[:3, 3])


def _project_rotation(M: FloatArray) -> FloatArray:
    U, _, Vt = np.linalg.svd(M)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return np.asarray(R)


def calibrate_us(
    poses: ArrayLike,
    centres_px: ArrayLike,
    pixel_mm: float | tuple[float, float] | None,
    *,
    sphere_position: ArrayLike | None = None,
    estimate_scale: bool = False,
    T_ee_image0: ArrayLike | None = None,
    loss: str = "linear",
) -> UsCalibration:
    """ARUS II-C, Eq. 2: ``EE T_I`` (and the sphere position ``p^O`` unless it is given) from flange poses
    ``poses`` (n×4×4, ``O T_EE,i``) and the sphere centres ``centres_px`` (n×2, (u, v) pixels, NaN rows are
    skipped) by ``scipy.optimize.least_squares``.

    ``pixel_mm``: the image's pixel size (one number or (s_x, s_y), mm), i.e. ``T_s``; with
    ``estimate_scale=True`` it is estimated too (``pixel_mm`` then only seeds nothing and may be ``None``).
    ``sphere_position``: ``p^O`` from trilateration (3, m), held fixed. The start is the linear solution of
    ``R_i (u_i a_1 + v_i a_2 + t) − p = −t_i`` (``a_1, a_2`` the first two columns of ``EE R_I`` scaled by
    the pixel size), projected on a rotation, unless ``T_ee_image0`` is given. ``loss``: scipy's robust loss
    ("linear", "soft_l1", "huber", "cauchy")."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    check_choice("loss", loss, ("linear", "soft_l1", "huber", "cauchy"))
    T = np.asarray(poses, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"poses must be n finite 4×4 flange poses (n×4×4), got shape {np.shape(poses)}")
    C = np.asarray(centres_px, dtype=np.float64)
    if C.shape != (len(T), 2):
        raise ValueError(f"centres_px must be {len(T)}×2 (one (u, v) per pose), got shape {C.shape}")
    ok = np.all(np.isfinite(C), axis=1)
    p_known = None
    if sphere_position is not None:
        p_known = np.asarray(sphere_position, dtype=np.float64)
        if p_known.shape != (3,) or not np.all(np.isfinite(p_known)):
            raise ValueError(f"sphere_position={sphere_position!r} is not allowed; allowed: 3 finite numbers (m)")
    need = 5 if p_known is None else 4
    if ok.sum() < need:
        raise DegenerateInputError(
            f"centres_px has {int(ok.sum())} detected centres; allowed: at least {need} (more than the unknowns / 3)"
        )
    T, C = T[ok], C[ok]
    R_i, t_i = T[:, :3, :3], T[:, :3, 3]
    if estimate_scale:
        s0 = None
    else:
        if pixel_mm is None:
            raise ValueError("pixel_mm=None is not allowed without estimate_scale=True; allowed: the pixel size in mm")
        sx, sy = (float(pixel_mm), float(pixel_mm)) if np.isscalar(pixel_mm) else map(float, pixel_mm)  # type: ignore[arg-type]
        positive("pixel_mm", sx, unit="mm")
        positive("pixel_mm", sy, unit="mm")
        s0 = np.array([sx, sy]) * 1e-3
    n = len(T)
    us = float(max(np.abs(C).max(), 1.0))
    u, v = C[:, 0] / us, C[:, 1] / us
    # linear start: rows [u R_i, v R_i, R_i, −I] [a1 a2 t p] = −t_i  (or p on the right when known)
    A = np.concatenate([u[:, None, None] * R_i, v[:, None, None] * R_i, R_i], axis=2)
    if p_known is None:
        A = np.concatenate([A, -np.broadcast_to(np.eye(3), (n, 3, 3))], axis=2)
        b = -t_i
    else:
        b = p_known[None, :] - t_i
    A2, b2 = A.reshape(3 * n, -1), b.reshape(-1)
    sv = np.linalg.svd(A2, compute_uv=False)
    if sv[-1] < 1e-6 * sv[0]:
        raise DegenerateInputError(
            "poses: the flange rotations and sphere positions in the image do not determine EE T_I (rank-deficient "
            "Eq. 2); allowed: frames with the probe turned about at least two axes and the sphere at several "
            "places in the image"
        )
    x, *_ = np.linalg.lstsq(A2, b2, rcond=None)
    a1, a2 = x[0:3] / us, x[3:6] / us
    t0 = x[6:9]
    if T_ee_image0 is not None:
        T0 = as_transform(T_ee_image0, "T_ee_image0")
        R0, t0 = T0[:3, :3], T0[:3, 3]
    else:
        R0 = _project_rotation(np.column_stack([a1 / np.linalg.norm(a1), a2 / np.linalg.norm(a2),
                                                np.cross(a1, a2) / np.linalg.norm(np.cross(a1, a2))]))
    s_init = np.array([np.linalg.norm(a1), np.linalg.norm(a2)]) if s0 is None else s0
    p_init = x[9:12] if p_known is None else p_known

    def unpack(z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        R = Rotation.from_rotvec(z[:3]).as_matrix()
        k = 6
        p = p_known if p_known is not None else z[k:k + 3]
        k += 0 if p_known is not None else 3
        s = s0 if s0 is not None else z[k:k + 2]
        return R, z[3:6], p, s

    def points(z: FloatArray) -> FloatArray:
        R, t, _, s = unpack(z)
        q = np.column_stack([C[:, 0] * s[0], C[:, 1] * s[1], np.zeros(n)]) @ R.T + t
        return np.einsum("nij,nj->ni", R_i, q) + t_i

    def residual(z: FloatArray) -> FloatArray:
        return (points(z) - unpack(z)[2]).ravel()

    z0 = np.concatenate([Rotation.from_matrix(R0).as_rotvec(), t0,
                         [] if p_known is not None else p_init, [] if s0 is not None else s_init])
    sol = least_squares(residual, z0, method="lm" if loss == "linear" else "trf", loss=loss, x_scale="jac")
    R, t, p, s = unpack(sol.x)
    Tei = np.eye(4)
    Tei[:3, :3], Tei[:3, 3] = R, t
    err = np.linalg.norm(points(sol.x) - p, axis=1) * 1e3
    return UsCalibration(Tei, (float(s[0]) * 1e3, float(s[1]) * 1e3), np.asarray(p, dtype=np.float64).copy(),
                         float(np.sqrt(np.mean(err**2))), float(np.std(err)), err, n)


def render_handeye_views(
    scene: Scene,
    n_views: int = 12,
    *,
    board_squares: tuple[int, int] = (6, 9),
    square: float = 0.010,
    distance: tuple[float, float] = (0.24, 0.34),
    max_tilt_deg: float = 25.0,
    camera: RGBDCamera | None = None,
    seed: int = 0,
) -> HandEyeViews:
    """Hand-eye views rendered by the scene's own eye-in-hand RGB-D camera (II-B, the whole chain on images).

    A chessboard of ``board_squares`` (across × along the body's x and y) squares of ``square`` m, with a white
    margin of one square, is printed on the flat top of the object under the body origin (the simple ARUS
    phantom's top face). For each view the camera is placed at a random ``distance`` and tilt (up to
    ``max_tilt_deg``) looking at the board, the arm brought there by IK, the colour image rendered (RealSense
    preset with its noise, ``seed``), the inner corners found by ``cv2.findChessboardCorners`` and refined by
    ``cv2.cornerSubPix``, the board pose solved by ``cv2.solvePnP``; the flange pose is the arm's forward
    kinematics in its base frame. The board's 180° ambiguity is resolved in the image (the corner square at
    the first inner corner is black). Views whose board is not found, or out of reach, are drawn again. The
    truth ``T_flange_camera`` is the scene's mount. The scene is left reset at its home pose."""
    from rus_gym.world.camera import RGBDCamera

    if scene.camera != "eye_in_hand" or scene.T_mount_camera is None:
        raise ValueError(f"scene.camera={scene.camera!r}; allowed: 'eye_in_hand' (the camera on the flange)")
    if int(n_views) < 3:
        raise ValueError(f"n_views={n_views!r} is not allowed; allowed: at least 3 views (2 motions)")
    nsx, nsy = int(board_squares[0]), int(board_squares[1])
    if nsx < 3 or nsy < 3 or (nsx + nsy) % 2 == 0:
        raise ValueError(f"board_squares={board_squares!r} is not allowed; allowed: at least 3 × 3 squares, one "
                         "count odd and one even (a board without 180° symmetry)")
    sq = positive("square", square)
    x0, y0 = -0.5 * nsx * sq, -0.5 * nsy * sq
    gx, gy = np.meshgrid(x0 + sq * np.arange(-1, nsx + 2), y0 + sq * np.arange(-1, nsy + 2))
    h = scene.skin_height(gx, gy)
    if np.ptp(h) > 0.001 or h.min() < OBJECT_MIN_HEIGHT:
        raise DegenerateInputError(
            f"scene: the board area ({(nsx + 2) * sq * 1e3:.0f} × {(nsy + 2) * sq * 1e3:.0f} mm under the body "
            f"origin) is not a flat top (heights {h.min() * 1e3:.1f}–{h.max() * 1e3:.1f} mm); allowed: a flat-topped "
            "phantom such as 'arus_forearm_simple'"
        )
    z_top = float(h.mean())

    def board_rgb(p: FloatArray) -> NDArray[np.uint8]:
        i = np.floor((p[:, 0] - x0) / sq).astype(np.int64)
        j = np.floor((p[:, 1] - y0) / sq).astype(np.int64)
        out = np.full((len(p), 3), (200, 190, 170), np.uint8)  # gelatine
        out[(i >= -1) & (i <= nsx) & (j >= -1) & (j <= nsy)] = 235
        out[(i >= 0) & (i < nsx) & (j >= 0) & (j < nsy) & ((i + j) % 2 == 0)] = 25
        return out

    cam = camera if camera is not None else RGBDCamera(preset="realsense")
    cam = RGBDCamera(preset=cam.preset, skin_tone=cam.skin_tone, skin_region_rgb=board_rgb, intrinsics=cam.intrinsics)
    K = cam.K.K
    pattern = (nsx - 1, nsy - 1)
    ii, jj = np.meshgrid(np.arange(nsx - 1), np.arange(nsy - 1))
    obj = np.column_stack([x0 + sq * (ii.ravel() + 1), y0 + sq * (jj.ravel() + 1), np.zeros(ii.size)])
    T_wb = scene.T_world_body @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, z_top], [0, 0, 0, 1.0]])
    T_root_inv = invert(scene.kin.T_world_root)
    centre = T_wb[:3, 3]
    up = scene.T_world_body[:3, 2]
    rng = np.random.default_rng(seed)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    Rg: list[FloatArray] = []
    tg: list[FloatArray] = []
    Rt: list[FloatArray] = []
    tt: list[FloatArray] = []
    corners: list[FloatArray] = []
    err2: list[float] = []
    X = scene.T_mount_camera.copy()
    tries = 0
    while len(Rg) < int(n_views):
        tries += 1
        if tries > 20 * int(n_views):
            scene.reset()
            raise DegenerateInputError(f"only {len(Rg)} of {n_views} board views were found and reachable; "
                                       "allowed: a board in the arm's reach (check distance, max_tilt_deg)")
        d = rng.uniform(*distance)
        tilt = np.radians(rng.uniform(0.0, max_tilt_deg))
        az = rng.uniform(0.0, 2 * np.pi)
        e1, e2 = scene.T_world_body[:3, 0], scene.T_world_body[:3, 1]
        eye = centre + d * (np.cos(tilt) * up + np.sin(tilt) * (np.cos(az) * e1 + np.sin(az) * e2))
        z = centre + rng.uniform(-0.01, 0.01, 3) * [1, 1, 0] - eye
        z /= np.linalg.norm(z)
        a = e2 if rng.random() < 0.5 else e1
        xa = a - (a @ z) * z
        xa /= np.linalg.norm(xa)
        roll = np.radians(rng.uniform(-30.0, 30.0))
        R = np.stack([xa, np.cross(z, xa), z], axis=1) @ np.array(
            [[np.cos(roll), -np.sin(roll), 0.0], [np.sin(roll), np.cos(roll), 0.0], [0.0, 0.0, 1.0]])
        T_cam = np.eye(4)
        T_cam[:3, :3], T_cam[:3, 3] = R, eye
        try:
            scene.reset_to_probe_pose(scene.probe_target_for_camera(T_cam))
        except ValueError:
            continue
        _, rgb = cam.capture(scene, rng=rng)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        found, c = cv2.findChessboardCorners(gray, pattern, None,
                                             flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            continue
        c = np.asarray(cv2.cornerSubPix(gray, c, (5, 5), (-1, -1), crit), dtype=np.float64).reshape(-1, 2)
        # 180° ambiguity: the square diagonally outside the first corner is black (square (0, 0))
        di, dj = c[1] - c[0], c[pattern[0]] - c[0]
        probe_px = np.rint(c[0] - 0.5 * di - 0.5 * dj).astype(int)
        r0, c0 = np.clip(probe_px[1], 1, gray.shape[0] - 2), np.clip(probe_px[0], 1, gray.shape[1] - 2)
        if gray[r0 - 1:r0 + 2, c0 - 1:c0 + 2].mean() > 128:
            c = c[::-1].copy()
        ok, rvec, tvec = cv2.solvePnP(obj, c, K, np.zeros(5), flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        rep, _ = cv2.projectPoints(obj, rvec, tvec, K, np.zeros(5))
        e = float(np.mean(np.sum((rep.reshape(-1, 2) - c) ** 2, axis=1)))
        if e > 4.0:  # a mirrored or broken detection
            continue
        T_bf = T_root_inv @ scene.T_world_flange()
        Rg.append(T_bf[:3, :3].copy())
        tg.append(T_bf[:3, 3].copy())
        Rt.append(np.asarray(cv2.Rodrigues(rvec)[0], dtype=np.float64))
        tt.append(np.asarray(tvec, dtype=np.float64).ravel())
        corners.append(c)
        err2.append(e)
    scene.reset()
    return HandEyeViews(np.array(Rg), np.array(tg), np.array(Rt), np.array(tt), np.array(corners),
                        float(np.sqrt(np.mean(err2))), X, T_root_inv @ T_wb, K)


def trilaterate(reference_points: ArrayLike, distances: ArrayLike) -> FloatArray:
    """ARUS II-C (Fig. 3): the sphere's centre ``p^O`` from K ≥ 4 reference points of the phantom measured in
    the base frame (touched with a pivot-calibrated pointer) and their known distances to the centre (the
    phantom's design): ``argmin_p Σ_k (|p − r_k| − d_k)²``, started from the linear solution of
    ``|p|² − 2 r_k·p + |r_k|² = d_k²`` differenced against the first point. The points must not be coplanar
    (three or coplanar points leave a mirror ambiguity)."""
    from scipy.optimize import least_squares

    r = points3(reference_points, "reference_points", 4)
    d = np.asarray(distances, dtype=np.float64)
    if d.shape != (len(r),) or not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError(f"distances must be {len(r)} finite non-negative distances (m), got {np.shape(distances)}")
    A = 2.0 * (r[1:] - r[0])
    b = (r[1:] ** 2).sum(1) - (r[0] ** 2).sum() - d[1:] ** 2 + d[0] ** 2
    sv = np.linalg.svd(A, compute_uv=False)
    if sv[-1] < 1e-9 * max(sv[0], 1e-12):
        raise DegenerateInputError("reference_points are coplanar; allowed: at least 4 points not in one plane")
    p0, *_ = np.linalg.lstsq(A, b, rcond=None)
    sol = least_squares(lambda p: np.linalg.norm(r - p, axis=1) - d, p0, method="lm")
    return np.asarray(sol.x, dtype=np.float64)
