"""rus_gym.pipeline — the papers' scripted planning steps on plain arrays and open3d clouds (no MuJoCo).

Tang et al. 2024 (cardiac): :mod:`.camera_adjust` (2.2.1), :mod:`.cloud` (2.2.2), :mod:`.roi` (2.2.3),
:mod:`.paths` (2.3.1), :mod:`.poses` (2.3.2) and the whole stage in :func:`plan_cardiac` (:mod:`.tang`).
Huang et al. (3-D sweep): :mod:`.huang` (Kinect deprojection and calibration chain, the R > G > B range, the
single-sweep rule, poses from triangle normals) and :mod:`.reconstruct` (tracked B-scans → volume, Bezier and
pixel nearest-neighbour).
MORUSS (forensic): :mod:`.moruss` (exploration: couch RANSAC, body segmentation and frame; atlas registration;
ASSD), :mod:`.csa` (UR3 capability map, configuration-space analysis, base-pose LUT), :mod:`.boustrophedon`
(target ROI on the skin, boustrophedon B-spline path) and :mod:`.forensic_metrics`.
ARUS (muscle): :mod:`.arus` (hand-eye AX = XB, sphere-phantom US calibration, RANSAC table ROI, N × 7 trajectory)
and :mod:`.muscle_metrics`. These are imported by module name (``from rus_gym.pipeline import csa``).
CLI: ``python -m rus_gym.pipeline plan-cardiac …``, ``… isc …``, ``… reconstruct …``, ``… csa …``,
``… explore …``, ``… handeye …``, ``… us-calib …`` and ``… arus-plan …``.
"""

from rus_gym.pipeline.camera_adjust import (
    CameraAdjustResult,
    KeypointsNotSeenError,
    PosturePlane,
    adjust_camera,
    camera_target_pose,
    complete_keypoints,
    deproject_keypoints,
    find_keypoint_view,
    pose_difference,
    posture_plane,
)
from rus_gym.pipeline.cloud import (
    Registration,
    RegistrationTarget,
    fuse_views,
    passthrough,
    preprocess,
    prior_from_keypoints,
    register_views,
    remove_small_clusters,
    remove_statistical_outliers,
    to_cloud,
    to_points,
    voxel_downsample,
)
from rus_gym.pipeline.paths import (
    FitErrors,
    NurbsPath,
    PathSlice,
    equal_arc_points,
    fit_errors,
    fit_nurbs_path,
    path_slices,
)
from rus_gym.pipeline.poses import ProbePoses, probe_poses, surface_normals
from rus_gym.pipeline.roi import roi_corners, roi_mask
from rus_gym.pipeline.tang import CardiacPlan, PlannedPath, PlanParams, plan_cardiac

__all__ = [
    "CameraAdjustResult",
    "CardiacPlan",
    "FitErrors",
    "KeypointsNotSeenError",
    "NurbsPath",
    "PathSlice",
    "PlanParams",
    "PlannedPath",
    "PosturePlane",
    "ProbePoses",
    "Registration",
    "RegistrationTarget",
    "adjust_camera",
    "camera_target_pose",
    "complete_keypoints",
    "deproject_keypoints",
    "equal_arc_points",
    "find_keypoint_view",
    "fit_errors",
    "fit_nurbs_path",
    "fuse_views",
    "passthrough",
    "path_slices",
    "plan_cardiac",
    "pose_difference",
    "posture_plane",
    "preprocess",
    "prior_from_keypoints",
    "probe_poses",
    "register_views",
    "remove_small_clusters",
    "remove_statistical_outliers",
    "roi_corners",
    "roi_mask",
    "surface_normals",
    "to_cloud",
    "to_points",
    "voxel_downsample",
]
