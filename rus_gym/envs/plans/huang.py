"""Huang et al.'s planning stage on a simulated scene: Kinect capture → scan range → single sweep → probe poses.

Steps (001_42faa4cbf2bf5233.txt, II-A to II-D, with :mod:`rus_gym.pipeline.huang`):

1. one RGB-D capture with the Kinect preset (f ≈ 525 px) from a pose 0.6 m above the scanned part, looking
   down — Huang's camera looks down at it from a fixed bracket. On a subject: above the middle of the left
   forearm, the image x axis along it (elbow → wrist keypoints). On a bench phantom (no keypoints): above the
   centre of the phantom's extent on the table (its heightfield cells higher than the camera's
   ``SKIN_MIN_HEIGHT``), 0.6 m above its top, the image x axis along the phantom's long axis (its body y; the
   phantoms' convention in :mod:`rus_gym.anatomy.phantoms`);
2. the scan range: skin pixels by the R > G > B rule *and* with tissue of the scanned window under them.
   The CIRS phantoms are skin-toned (the camera colours every heightfield point above ``SKIN_MIN_HEIGHT`` with
   the skin tone, R > G > B; the blue table fails the rule), so the rule runs on them unchanged. Huang's
   camera sees the phantom or forearm alone; ours also sees a subject's torso, so the range is restricted to
   the scanned part (a named departure), then cleaned to one region (closing, largest component, no sliver
   rows: :func:`_clean_range`);
3. the single-sweep rule with the probe width in pixels at the surface's depth, shortened by half a probe
   width at each end. A forearm is narrower than 2w, so the path is the range's midline, along the forearm;
   the phantoms are wider than 2w across (the image y), so the path is the row at αL (α = 0.5, the default:
   the phantom's middle), along its long axis;
4. the path pixels and the range are lifted to world points with the depth image; the probe poses come from
   triangle normals (:func:`rus_gym.pipeline.huang.sweep_poses`), positions and beam directions smoothed over
   25 points (about 25 mm; the paper smooths the surface around the path, and depth noise would otherwise
   make the path jitter), then spaced at equal arc length.

The plan is cached per subject (:func:`rus_gym.envs.plans.cached_paths`, keyed by :func:`plan_key`). The arm
is parked out of the camera's view while it captures.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.volume import LabelVolume
from rus_gym.envs.plans.tang import park_arm
from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import transform
from rus_gym.pipeline.huang import kinect_deproject, skin_mask, sweep_line, sweep_poses
from rus_gym.world.camera import RGBDCamera
from rus_gym.world.scene import Scene

__all__ = ["PLAN_VERSION", "cached_sweep", "plan_key", "plan_sweep"]

PLAN_VERSION = "huang-plan-4"
"""Bump with any change of the planning stage that changes its output."""
CAMERA_HEIGHT = 0.6
"""Camera height above the forearm (m): the Kinect's 0.5 m near range plus a margin."""
PROBE_WIDTH = 0.038
"""The L9-4/38 linear array's width (m), w of the single-sweep rule."""
SMOOTH = 25
"""Moving-average window (points) of the path's positions and normals."""
SPACING = 0.001
"""Arc-length spacing of the planned poses (m)."""
ELBOW, WRIST = 7, 9
CLOSING_PX = 5
"""Closing kernel of the scan range (px; about 6 mm at the camera's distance): fills depth dropouts."""
"""COCO indices of the left elbow and wrist."""


def camera_pose(scene: Scene) -> NDArray[np.float64]:
    """The capture pose (OpenCV axes) above the left forearm, or above a phantom (no elbow/wrist keypoints:
    see the module docstring)."""
    kp = scene.keypoints_world()
    up = scene.T_world_body[:3, 2]
    if np.all(np.isfinite(kp[[ELBOW, WRIST]])):
        a, b = kp[ELBOW], kp[WRIST]
    else:
        a, b = _phantom_axis(scene)
    x = (b - a) - ((b - a) @ up) * up
    x /= np.linalg.norm(x)
    z = -up
    y = np.cross(z, x)
    return transform(np.stack([x, y, z], axis=1), 0.5 * (a + b) + up * CAMERA_HEIGHT)


def _phantom_axis(scene: Scene) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """World points at the two ends of a phantom's extent along its body y, at its top's height, through the
    centre of its extent in x (the stand-ins of the elbow and wrist for :func:`camera_pose`)."""
    from rus_gym.world.camera import SKIN_MIN_HEIGHT

    hm = scene.heightmap
    rows, cols = np.nonzero(hm.z > SKIN_MIN_HEIGHT)
    if rows.size == 0:
        raise DegenerateInputError(f"the heightmap has no point above {SKIN_MIN_HEIGHT} m; allowed: a phantom "
                                   "on the table")
    x = hm.x0 + hm.dx * np.array([cols.min(), cols.max()])
    y = hm.y0 + hm.dy * np.array([rows.min(), rows.max()])
    top = float(hm.z.max())
    ends_b = np.array([[x.mean(), y[0], top], [x.mean(), y[1], top]])
    ends_w = ends_b @ scene.T_world_body[:3, :3].T + scene.T_world_body[:3, 3]
    return ends_w[0], ends_w[1]


def _clean_range(mask: NDArray[np.bool_], kernel: int = CLOSING_PX, min_row_share: float = 0.25) -> NDArray[np.bool_]:
    """The scan range as one clean region (Huang's "segmented contours", Fig. 5b): a morphological closing fills
    the depth camera's dropouts, the largest connected component is kept, and rows holding less than
    ``min_row_share`` of the fullest row are dropped — thin slivers (the upper arm's rim at the elbow) would
    otherwise stretch the range's extent L and move the sweep rule's row off the forearm."""
    import cv2

    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel, kernel))
    closed = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, k)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    if n <= 1:
        return closed.astype(bool)
    region = labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    counts = region.sum(axis=1)
    region[counts < min_row_share * counts.max()] = False
    return np.asarray(region)


def _smooth(a: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    if len(a) < k:
        return a
    pad = np.concatenate([np.repeat(a[:1], k // 2, axis=0), a, np.repeat(a[-1:], k // 2, axis=0)])
    kernel = np.ones(k) / k
    return np.stack([np.convolve(pad[:, d], kernel, mode="valid") for d in range(a.shape[1])], axis=1)


def _equal_arc(T: NDArray[np.float64], spacing: float) -> NDArray[np.float64]:
    """Poses resampled at equal arc length (positions linear, orientations of the nearest original pose)."""
    p = T[:, :3, 3]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if s[-1] < 2 * spacing:
        raise DegenerateInputError(
            f"the sweep is {s[-1] * 1e3:.1f} mm long; allowed: at least {2 * spacing * 1e3:.0f} mm"
        )
    t = np.arange(0.0, s[-1] + 1e-12, spacing)
    out = np.empty((len(t), 4, 4))
    for d in range(3):
        out[:, d, 3] = np.interp(t, s, p[:, d])
    idx = np.clip(np.searchsorted(s, t), 0, len(s) - 1)
    out[:, :3, :3] = T[idx, :3, :3]
    out[:, 3] = [0.0, 0.0, 0.0, 1.0]
    return out


def plan_sweep(scene: Scene, forearm: LabelVolume, rng: np.random.Generator,
               camera: RGBDCamera | None = None) -> NDArray[np.float64]:
    """Huang's planning stage on ``scene`` (see the module docstring): the probe poses (N×4×4, world) of the
    sweep. ``forearm``: the scanned window's label volume (body frame; the forearm, or a phantom's
    ``"phantom"`` window); the scan range keeps the skin pixels with its tissue 3 mm under them."""
    cam = camera or RGBDCamera(preset="kinect")
    park_arm(scene)
    T_cam = camera_pose(scene)
    depth, rgb = cam.capture(scene, T_cam, rng)
    K = cam.K
    if K.fx != K.fy:
        raise ValueError(f"camera fx={K.fx} != fy={K.fy}; allowed: square pixels (Eq. 1 has one focal length f)")
    pc, _, px = kinect_deproject(depth, f=K.fx, centre=(K.cx, K.cy))  # Eq. 1
    cols, rows = px[:, 0], px[:, 1]
    pw = pc @ T_cam[:3, :3].T + T_cam[:3, 3]
    pb = pw @ scene.T_body_world[:3, :3].T + scene.T_body_world[:3, 3]
    inside = forearm.sample(pb - scene.T_body_world[:3, :3] @ (scene.T_world_body[:3, 2] * 0.003)) != 0
    roi = np.zeros(depth.shape, bool)
    roi[rows[inside], cols[inside]] = True
    mask = _clean_range(skin_mask(rgb, depth) & roi)
    if mask.sum() < 100:
        raise DegenerateInputError(f"the scan range holds {int(mask.sum())} pixels; allowed: a forearm or phantom "
                                   "in view")
    z_mean = float(depth[mask].mean())
    line = sweep_line(mask, probe_width_px=PROBE_WIDTH * K.fx / z_mean)
    point_of = np.full(depth.shape, -1, np.int64)  # pixel -> index of its point (−1: no depth)
    point_of[rows, cols] = np.arange(len(rows))
    path_idx = point_of[line.pixels[:, 1], line.pixels[:, 0]]
    path_idx = path_idx[path_idx >= 0]
    cloud = pw[mask[rows, cols]]
    path = _smooth(pw[path_idx], SMOOTH)
    up = scene.T_world_body[:3, 2]
    poses = sweep_poses(path, cloud, radius=0.012, up=up)
    T = poses.T_ref_probe
    # smooth the beam directions too, then rebuild orthonormal frames with the array across the sweep
    zs = _smooth(T[:, :3, 2], SMOOTH)
    zs /= np.linalg.norm(zs, axis=1, keepdims=True)
    for k in range(len(T)):
        x = T[k, :3, 0] - (T[k, :3, 0] @ zs[k]) * zs[k]
        x /= np.linalg.norm(x)
        T[k, :3, :3] = np.stack([x, np.cross(zs[k], x), zs[k]], axis=1)
    return _equal_arc(T, SPACING)


def plan_key(subject_id: int, scene: Scene, camera: RGBDCamera | None = None,
             window: LabelVolume | None = None) -> str:
    """:func:`rus_gym.envs.plans.plan_key` with :data:`PLAN_VERSION` and this planner's settings.

    A bench phantom (:data:`rus_gym.anatomy.PHANTOM_IDS`) has no anatomy cache key
    (:func:`rus_gym.anatomy.imported.subject_key` takes virtual and imported subjects only), so its key hashes
    what the plan is made of instead: the phantom's name, its heightmap and its scanned ``window``'s labels,
    with the same scene, camera and settings."""
    from rus_gym.anatomy import PHANTOM_IDS
    from rus_gym.envs.plans import plan_key as key

    cam = camera or RGBDCamera(preset="kinect")
    settings = [CAMERA_HEIGHT, PROBE_WIDTH, SMOOTH, SPACING, CLOSING_PX]
    if int(subject_id) not in PHANTOM_IDS.values():
        return key(PLAN_VERSION, subject_id, scene, cam, settings=settings)
    import hashlib
    import json
    from dataclasses import asdict

    h = hashlib.sha256(np.ascontiguousarray(scene.heightmap.z).tobytes())
    if window is not None:
        h.update(np.ascontiguousarray(window.labels).tobytes())
        h.update(np.asarray([*window.origin, *np.ravel(window.spacing)], np.float64).tobytes())
    name = next(n for n, i in PHANTOM_IDS.items() if i == int(subject_id))
    payload = {"version": PLAN_VERSION, "subject": f"phantom:{name}:{h.hexdigest()[:24]}",
               "T_world_body": np.round(scene.T_world_body, 9).tolist(), "robot": scene.robot.name,
               "camera": {"preset": cam.preset, "skin_tone": cam.skin_tone, "intrinsics": asdict(cam.K),
                          "noise": asdict(cam.noise)}, "settings": settings}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:24]


def cached_sweep(subject_id: int, scene: Scene, forearm: LabelVolume) -> NDArray[np.float64]:
    """:func:`plan_sweep` of a subject, planned once (sensor noise seeded by the subject id) and cached."""
    from rus_gym.anatomy.imported import subject_seed
    from rus_gym.envs.plans import cached_paths

    def plan() -> list[NDArray[np.float64]]:
        return [plan_sweep(scene, forearm, np.random.default_rng([subject_seed(subject_id), 15]))]

    return cached_paths("huang", subject_id, plan_key(subject_id, scene, window=forearm), plan)[0]
