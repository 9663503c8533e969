"""Point-cloud chain of Tang et al. 2024, section 2.2.2 (Fig. 6A–E), on open3d clouds.

(i) pass-through filter on Z (:func:`passthrough`), (ii) voxel down-sampling (:func:`voxel_downsample`),
(iii) DBSCAN small-cluster removal (:func:`remove_small_clusters`) plus statistical outlier removal
(:func:`remove_statistical_outliers`), (iv) multi-view registration: FPFH features + RANSAC global
registration, then ICP, Eq. 5 ``T_{i+1} = argmin_T Σ_j ‖q_j − T(p_j)‖²`` (:func:`register_views`,
:func:`fuse_views`).

ICP variant: Eq. 5 is the point-to-point objective (``icp="point_to_point"``). We default to its
point-to-plane form (the residual ``q_j − T(p_j)`` projected on the target normal), because on a smooth,
nearly cylindrical torso point-to-point ICP slides along the body axis: on the synthetic torso of
:mod:`rus_gym.pipeline.synthetic` with a 4 mm / 1° calibration error it left 5.7 mm and 0.6° of error,
point-to-plane 0.45 mm and 0.03°.

The 180° ambiguity: a torso is nearly mirror-symmetric, so feature matching can return the view turned by
180° about the body axis or the normal. Every view comes with a prior ``T_target_source`` (from the camera
poses of the robot, or from keypoints seen in both views, :func:`prior_from_keypoints`); a RANSAC result whose
rotation differs from the prior by more than ``max_prior_angle`` (default 30°) is rejected and ICP starts
from the prior instead. The function reports which start it used.

Parameters the paper does not give (our choices, for a torso at ~0.7 m from an RGB-D camera): voxel 5 mm,
DBSCAN on a 10 mm copy with ``eps = 25 mm`` and ``min_points = 6``, keeping clusters with ≥ 10 % of the
largest cluster's points, statistical filter with 20 neighbours and 2 σ, FPFH on a 15 mm voxel copy
(normal radius 2×, feature radius 5× that voxel), RANSAC distance 1.5 feature voxels with 20 000
iterations at 0.99 confidence, ICP distance 2 voxels (10 mm).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from rus_gym.errors import DegenerateInputError, check_choice
from rus_gym.geometry import as_transform
from rus_gym.pipeline._checks import points3, positive

__all__ = [
    "Registration",
    "RegistrationTarget",
    "fuse_views",
    "passthrough",
    "preprocess",
    "prior_from_keypoints",
    "register_views",
    "remove_small_clusters",
    "remove_statistical_outliers",
    "to_cloud",
    "to_points",
    "voxel_downsample",
]

Cloud = o3d.geometry.PointCloud


def to_cloud(points: ArrayLike | Cloud, name: str = "points") -> Cloud:
    """An open3d cloud from an N×3 array (validated: finite, non-empty) or a cloud (checked likewise)."""
    if isinstance(points, o3d.geometry.PointCloud):
        p = np.asarray(points.points)
        points3(p, name, 1)
        return points
    p = points3(points, name, 1)
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))


def to_points(cloud: Cloud) -> NDArray[np.float64]:
    """The N×3 float64 coordinates of a cloud (a copy)."""
    return np.asarray(cloud.points, dtype=np.float64).copy()


def _nonempty(cloud: Cloud, step: str) -> Cloud:
    if len(cloud.points) == 0:
        raise DegenerateInputError(
            f"the cloud is empty after {step}; loosen its parameters or check the input"
        )
    return cloud


def passthrough(
    cloud: ArrayLike | Cloud, z_min: float, z_max: float, T_frame_cloud: ArrayLike | None = None
) -> Cloud:
    """Tang 2.2.2 i: keep points whose Z lies in ``[z_min, z_max]`` in the filter frame.

    ``T_frame_cloud`` maps cloud coordinates to the frame whose Z is filtered (the world, where the couch and
    the robot are fixed); identity if omitted. The kept points stay in the cloud's own frame.
    """
    if not z_min < z_max:
        raise ValueError(f"z_min={z_min!r}, z_max={z_max!r}; allowed: z_min < z_max (m)")
    if isinstance(cloud, o3d.geometry.PointCloud):
        p = points3(np.asarray(cloud.points), "cloud", 1)
    else:
        p = points3(cloud, "cloud", 1)
    if T_frame_cloud is None:
        z = p[:, 2]
    else:
        T = as_transform(T_frame_cloud, "T_frame_cloud")
        z = p @ T[2, :3] + T[2, 3]
    keep = (z >= z_min) & (z <= z_max)
    out = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[keep]))
    return _nonempty(out, "the pass-through filter")


def voxel_downsample(cloud: ArrayLike | Cloud, voxel: float = 0.005) -> Cloud:
    """Tang 2.2.2 ii: voxel-grid down-sampling (one centroid per occupied voxel of edge ``voxel`` m)."""
    return _nonempty(to_cloud(cloud).voxel_down_sample(positive("voxel", voxel)), "voxel down-sampling")


def remove_small_clusters(
    cloud: ArrayLike | Cloud,
    eps: float = 0.0125,
    min_points: int = 8,
    min_fraction: float = 0.1,
    cluster_voxel: float | None = None,
) -> Cloud:
    """Tang 2.2.2 iii: DBSCAN; drop noise points and clusters smaller than ``min_fraction`` of the largest.

    ``cluster_voxel`` (optional, for speed): cluster a copy down-sampled to that voxel and give every point
    the label of its nearest copy point — the same clusters when ``eps`` is a few such voxels, at a fraction
    of the cost (DBSCAN dominates the chain on 20k-point clouds).
    """
    c = to_cloud(cloud)
    positive("eps", eps)
    if cluster_voxel is not None:
        coarse = c.voxel_down_sample(positive("cluster_voxel", cluster_voxel))
        lab_c = np.asarray(coarse.cluster_dbscan(eps=eps, min_points=int(min_points), print_progress=False))
        _, nn = cKDTree(np.asarray(coarse.points)).query(np.asarray(c.points))
        labels = lab_c[nn]
    else:
        labels = np.asarray(c.cluster_dbscan(eps=eps, min_points=int(min_points), print_progress=False))
    if labels.size == 0 or labels.max() < 0:
        raise DegenerateInputError(
            f"DBSCAN found no cluster (eps={eps} m, min_points={min_points}); the cloud is too sparse"
        )
    sizes = np.bincount(labels[labels >= 0])
    keep_labels = np.flatnonzero(sizes >= min_fraction * sizes.max())
    keep = np.isin(labels, keep_labels)
    out = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(c.points)[keep]))
    return _nonempty(out, "DBSCAN")


def remove_statistical_outliers(
    cloud: ArrayLike | Cloud, nb_neighbors: int = 20, std_ratio: float = 2.0
) -> Cloud:
    """Tang 2.2.2 iii: drop points whose mean neighbour distance exceeds the mean by ``std_ratio`` σ."""
    c = to_cloud(cloud)
    ratio = positive("std_ratio", std_ratio, unit="σ")
    out, _ = c.remove_statistical_outlier(nb_neighbors=int(nb_neighbors), std_ratio=ratio)
    return _nonempty(out, "statistical outlier removal")


def preprocess(
    cloud: ArrayLike | Cloud,
    z_range: tuple[float, float],
    voxel: float = 0.005,
    T_frame_cloud: ArrayLike | None = None,
) -> Cloud:
    """Tang 2.2.2 i–iii in order: pass-through on Z, voxel grid, DBSCAN, statistical outlier removal."""
    c = passthrough(cloud, z_range[0], z_range[1], T_frame_cloud)
    c = voxel_downsample(c, voxel)
    c = remove_small_clusters(c, eps=5.0 * voxel, min_points=6, cluster_voxel=2.0 * voxel)
    return remove_statistical_outliers(c)


@dataclass(frozen=True)
class Registration:
    """Result of :func:`register_views`."""

    T_target_source: NDArray[np.float64]
    fitness: float
    """ICP inlier fraction of the source."""
    rmse: float
    """ICP inlier RMSE (m)."""
    used_ransac: bool
    """False when the RANSAC result was rejected (flip or poor fit) and ICP started from the prior."""
    ransac_prior_angle: float
    """Rotation between the RANSAC result and the prior (rad)."""


def _fpfh(c: Cloud, voxel: float) -> tuple[Cloud, o3d.pipelines.registration.Feature]:
    d = c.voxel_down_sample(voxel)
    d.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
    f = o3d.pipelines.registration.compute_fpfh_feature(  # type: ignore[call-arg]
        d, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
    )
    return d, f


def _angle(R1: NDArray[np.float64], R2: NDArray[np.float64]) -> float:
    return float(np.arccos(np.clip((np.trace(R1.T @ R2) - 1.0) / 2.0, -1.0, 1.0)))


def prior_from_keypoints(source_keypoints: ArrayLike, target_keypoints: ArrayLike) -> NDArray[np.float64]:
    """Kabsch fit ``T_target_source`` of the same keypoints (K×3, K ≥ 3) seen in two views."""
    s = points3(source_keypoints, "source_keypoints", 3)
    t = points3(target_keypoints, "target_keypoints", 3)
    if s.shape != t.shape:
        raise ValueError(f"source_keypoints {s.shape} and target_keypoints {t.shape} must match")
    cs, ct = s.mean(0), t.mean(0)
    H = (s - cs).T @ (t - ct)
    U, S, Vt = np.linalg.svd(H)
    if S[1] < 1e-9:
        raise DegenerateInputError("keypoints are collinear; no rigid prior")
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = ct - R @ cs
    return T


@dataclass(frozen=True, eq=False)
class RegistrationTarget:
    """A target cloud prepared once (FPFH features, normals) for several :func:`register_views` calls."""

    cloud: Cloud
    """The target with normals (for point-to-plane ICP)."""
    down: Cloud
    features: o3d.pipelines.registration.Feature
    voxel: float
    feature_voxel: float

    @classmethod
    def prepare(cls, target: ArrayLike | Cloud, voxel: float = 0.005, feature_voxel: float = 0.015
                ) -> RegistrationTarget:
        tgt = o3d.geometry.PointCloud(to_cloud(target, "target"))
        tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
        down, feats = _fpfh(tgt, feature_voxel)
        return cls(tgt, down, feats, float(voxel), float(feature_voxel))


def register_views(
    source: ArrayLike | Cloud,
    target: ArrayLike | Cloud | RegistrationTarget,
    prior: ArrayLike | None = None,
    voxel: float = 0.005,
    feature_voxel: float = 0.015,
    max_prior_angle: float = float(np.deg2rad(30.0)),
    seed: int = 0,
    icp: str = "point_to_plane",
) -> Registration:
    """Tang 2.2.2 iv: FPFH + RANSAC global registration, then ICP (Eq. 5); ``T_target_source`` maps source
    points onto the target. ``prior`` (identity if omitted: views already in one frame from calibrated
    camera poses) rules out the symmetric 180° solution — see the module docstring. ``seed`` fixes open3d's
    RANSAC. A :class:`RegistrationTarget` as ``target`` reuses its features (its voxels then apply)."""
    check_choice("icp", icp, ("point_to_plane", "point_to_point"))
    prep = (
        target if isinstance(target, RegistrationTarget)
        else RegistrationTarget.prepare(target, voxel, feature_voxel)
    )
    voxel, feature_voxel = prep.voxel, prep.feature_voxel
    src = to_cloud(source, "source")
    T0 = np.eye(4) if prior is None else as_transform(prior, "prior")
    with single_threaded_open3d():
        return _register(src, prep, T0, voxel, feature_voxel, max_prior_angle, int(seed), icp)


@contextlib.contextmanager
def single_threaded_open3d() -> Iterator[None]:
    """Run open3d on one thread inside the block: its parallel RANSAC draws its samples in thread order, so
    with several threads the same seed gives a different registration from run to run. One thread makes a
    plan bit-reproducible for a given input (the registration costs about twice as long)."""
    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)


def _register(src: o3d.geometry.PointCloud, prep: RegistrationTarget, T0: NDArray[np.float64], voxel: float,
              feature_voxel: float, max_prior_angle: float, seed: int, icp: str) -> Registration:
    o3d.utility.random.seed(seed)
    reg = o3d.pipelines.registration
    sd, sf = _fpfh(src, feature_voxel)
    td, tf = prep.down, prep.features
    dist = 1.5 * feature_voxel
    ransac = reg.registration_ransac_based_on_feature_matching(
        sd, td, sf, tf, True, dist,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(20000, 0.99),
    )
    T_r = np.asarray(ransac.transformation)
    ang = _angle(T0[:3, :3], T_r[:3, :3])
    use_ransac = bool(ransac.fitness > 0 and ang <= max_prior_angle)
    init = T_r if use_ransac else T0
    tgt = prep.cloud
    if icp == "point_to_plane":  # needs the target's normals only
        est: o3d.pipelines.registration.TransformationEstimation = (
            reg.TransformationEstimationPointToPlane()
        )
    else:
        est = reg.TransformationEstimationPointToPoint(False)
    result = reg.registration_icp(
        src, tgt, 2.0 * voxel, init, est,
        reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=30),
    )
    return Registration(
        T_target_source=np.asarray(result.transformation).copy(),
        fitness=float(result.fitness),
        rmse=float(result.inlier_rmse),
        used_ransac=use_ransac,
        ransac_prior_angle=ang,
    )


def fuse_views(
    views: Sequence[ArrayLike | Cloud],
    priors: Sequence[ArrayLike | None] | None = None,
    voxel: float = 0.005,
) -> tuple[Cloud, list[NDArray[np.float64]]]:
    """Register views 1… onto view 0 (:func:`register_views`) and merge them, voxel-downsampled again.

    Returns the merged cloud (view 0's frame) and ``T_view0_viewk`` for every view (identity for view 0).
    """
    if len(views) == 0:
        raise DegenerateInputError("views is empty; allowed: at least one cloud")
    if priors is not None and len(priors) != len(views):
        raise ValueError(f"priors has {len(priors)} entries for {len(views)} views; allowed: one per view")
    clouds = [to_cloud(v, f"views[{k}]") for k, v in enumerate(views)]
    merged = o3d.geometry.PointCloud(clouds[0])
    transforms = [np.eye(4)]
    target = RegistrationTarget.prepare(clouds[0], voxel)
    for k in range(1, len(clouds)):
        pr = None if priors is None else priors[k]
        r = register_views(clouds[k], target, pr)
        transforms.append(r.T_target_source)
        moved = o3d.geometry.PointCloud(clouds[k])
        moved.transform(r.T_target_source)
        merged += moved
    return merged.voxel_down_sample(voxel), transforms
