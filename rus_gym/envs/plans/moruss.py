"""MORUSS's planning stage per subject (002_0b90136ebd219552.txt, section II-C): where the target is, where the
base goes, which path the probe scans. Cached per subject, target and registration mode.

Per target structure ``i`` (:data:`TARGETS`):

1. **Target estimate** ``world O_i`` — ``registration="atlas"`` (the paper): the exploration of the body on
   the couch from the base-mounted RGB-D camera and the scaled-then-ICP registration of the atlas to its
   body cloud (:func:`rus_gym.pipeline.moruss.explore_body`, :func:`~rus_gym.pipeline.moruss.register_atlas`,
   Eq. of II-C-2), the atlas's structure mapped into the world. ``registration="oracle"`` (an ablation):
   the subject's true structure (what a perfect atlas would give).
2. **Base pose** ``world b_i*`` — ``"atlas"``: the configuration-space analysis's look-up table on the atlas
   (:func:`rus_gym.pipeline.csa.csa_lut`, computed once and kept in the cache under ``moruss/``) mapped into
   the world with the registration (:func:`~rus_gym.pipeline.csa.base_pose_in_world`). ``"oracle"``: a simple
   rule — beside the couch on the target's side (the liver, on the midline-right, from the right), the
   platform as close to the couch as the CSA allows (:data:`BASE_CLEARANCE`), level with the target's
   centroid, facing the couch.
3. **ROI and path** (II-C-3, :mod:`rus_gym.pipeline.boustrophedon`): the skin points from whose convex-probe
   window (the 60° sector swept about the beam, 15 cm deep: the CSA's window) the estimated target is
   visible, their bounding box along the transversal scan direction, the boustrophedon of cubic B-splines,
   lines 36 mm apart (the 45 mm convex face with 20 % overlap). With :data:`REACH_FILTER` (default) the path
   covers only the part of that ROI whose orthogonal probe pose the arm reaches from b* (the CSA's capability
   map): the windows the CSA counted in ``C_i(b*)``, so the whole path is scanned (it was a third of the
   liver's poses, in broken runs) — and, since plan 16, where the probe can also be lifted off (the pose
   20 mm higher reachable too). Skin: ``"atlas"`` — the exploration's body cloud (the paper re-scans the
   local surface at b*; the exploration cloud stands in for that scan); ``"oracle"`` — the subject's skin
   surface on a 4 mm grid; either without the skin on the arms (within 55 mm of the keypoints' arm axes,
   :func:`rus_gym.pipeline.boustrophedon.off_arms`: an arm lying against the trunk "saw" the liver
   geometrically, and the paths planned over it imaged nothing).

Also stored: the ESF of the (paper's, unfiltered) ROI against the true target (III-A) and the ASSD between the
estimated and the true structure.

4. **What a base reaches** (:func:`scan_from_base`, not cached on disk: it depends on the base): the plan's
   line poses followed with damped least-squares IK from the base (:func:`track_path`, warm-started along the
   path: one IK branch), where the convex face sits on the skin (:func:`face_fits`: not across the gap
   between trunk and arm), the reachable stretches kept in order, each ending where the probe can still be
   lifted off, and joined by lifts the arm can follow that back off along the beam first and keep the face
   off the skin (:func:`face_clearance`), with the arm's configurations along the result for the
   environment's run-time IK.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import check_choice

__all__ = ["ABDOMINAL", "BASE_CLEARANCE", "FACE_FIT_TOL", "IMAGING_DEPTH", "LIFT_RETREAT", "PLAN_VERSION",
           "REACH_FILTER", "REGISTRATIONS", "TARGETS", "BaseScan", "TargetPlan", "cached_plan", "face_clearance",
           "face_fits", "fixed_base_pose", "oracle_base_pose", "plan_target", "reachable_skin", "scan_from_base",
           "track_path", "true_structure_points"]

PLAN_VERSION = "moruss-plan-16"
"""Bump with any change of the planning stage that changes its output."""
TARGETS = ("liver", "kidney_right", "kidney_left", "femur_right", "femur_left")
"""The paper's simulation targets (III-A)."""
ABDOMINAL = ("liver", "kidney_right", "kidney_left")
REGISTRATIONS = ("atlas", "oracle")
IMAGING_DEPTH = 0.15
"""Δ_depth: the convex probe's imaging depth (m)."""
HALF_ANGLE = float(np.deg2rad(30.0))
"""Half the convex probe's 60° sector: the visible region uses its swept window (as the CSA does)."""
FACE_RADIUS = 0.045
"""The convex face's radius (m), the apex offset of the window."""
PROBE_WIDTH = 0.045
"""The convex face's chord (m): :data:`rus_gym.world.PROBE_SHAPES` ``"convex"``."""
BASE_CLEARANCE = 0.05 + 0.30 + 0.03
"""Distance (m) of the platform centre from the body's outline for the oracle and fixed bases: the couch
reaches 5 cm beyond the body, the platform's half length is 0.30 m, and it keeps 3 cm from the couch — the
feasibility rule of the CSA (:func:`rus_gym.pipeline.csa.csa`)."""
SKIN_STEP = 0.004
"""Grid step (m) of the oracle skin cloud."""
MAX_NORMAL_ANGLE = float(np.deg2rad(65.0))
"""Skin leaning more than this from the couch normal is not scanned (rad): the probe's contact on steeper flanks
is unreliable in the scene's contact model (plane proxies under the face), and a UR3 from a base beside the
couch presses there nearly sideways."""
REACH_FILTER = True
"""Plan over the skin the arm reaches from ``b*`` (step 3 of the module docstring): the ROI is drawn from the skin
points whose orthogonal probe pose the UR3's capability map (the CSA's, :func:`rus_gym.pipeline.csa.capability_map`)
says the arm reaches from the planned base — the windows the CSA counted in ``C_i(b*)``. ``False``: the ROI of all
skin that sees the target (the arm then scans the part it reaches, one third of the liver's poses)."""

FloatArray = NDArray[np.float64]


def true_structure_points(subject: Any, name: str) -> FloatArray:
    """The subject's true points of target ``name`` (N×3, body frame): its coarse-volume voxels of the
    structure (:func:`rus_gym.anatomy.atlas.structure_points`, the same definition the atlas uses)."""
    from rus_gym.anatomy.atlas import structure_points

    check_choice("target", name, TARGETS)
    return np.asarray(structure_points(subject, name), np.float64)


def _world(scene: Any, p_body: FloatArray) -> FloatArray:
    T = scene.T_world_body
    return np.asarray(p_body @ T[:3, :3].T + T[:3, 3])


def _body_yaw(scene: Any) -> float:
    R = scene.T_world_body[:3, :3]
    return float(np.arctan2(R[1, 0], R[0, 0]))


def _pose_beside(scene: Any, side: float, y_body: float) -> FloatArray:
    """World base pose (x, y, yaw) beside the couch on ``side`` (+1 the subject's left, body x > 0), level with
    body ``y``, facing the couch, :data:`BASE_CLEARANCE` from the body's outline."""
    hm = scene.heightmap
    cols = np.flatnonzero((hm.z > 0.005).any(axis=0))
    xs = hm.x0 + cols * hm.dx
    edge = float(xs.max()) if side > 0 else float(xs.min())
    p = _world(scene, np.array([[edge + side * BASE_CLEARANCE, y_body, 0.0]]))[0]
    yaw = _body_yaw(scene) + (np.pi if side > 0 else 0.0)
    return np.array([p[0], p[1], float((yaw + np.pi) % (2 * np.pi) - np.pi)])


def oracle_base_pose(scene: Any, target_points_world: FloatArray) -> FloatArray:
    """The oracle rule of the module docstring: beside the couch on the target centroid's side, level with it."""
    c = (target_points_world - scene.T_world_body[:3, 3]) @ scene.T_world_body[:3, :3]
    mean = c.mean(axis=0)
    return _pose_beside(scene, 1.0 if mean[0] > 0 else -1.0, float(mean[1]))


def fixed_base_pose(scene: Any, side: str) -> FloatArray:
    """The paper's stationary bases (III-A): at the longitudinal midpoint of the couch's ``"left"`` or
    ``"right"`` side (the couch spans the subject's skin height map)."""
    check_choice("side", side, ("left", "right"))
    hm = scene.heightmap
    y_mid = hm.y0 + 0.5 * hm.size_xy[1]
    return _pose_beside(scene, 1.0 if side == "left" else -1.0, float(y_mid))


def oracle_skin(scene: Any, step: float = SKIN_STEP) -> tuple[FloatArray, FloatArray]:
    """World skin points and outward normals of the subject's surface on a ``step`` grid (the couch excluded)."""
    hm = scene.heightmap
    s = max(round(step / hm.dx), 1)
    gy, gx = np.gradient(hm.z, hm.dy, hm.dx)
    X, Y = np.meshgrid(hm.x0 + np.arange(0, hm.shape[1], s) * hm.dx, hm.y0 + np.arange(0, hm.shape[0], s) * hm.dy)
    Z = hm.z[::s, ::s]
    ok = Z > 0.005
    n = np.stack([-gx[::s, ::s][ok], -gy[::s, ::s][ok], np.ones(int(ok.sum()))], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = np.stack([X[ok], Y[ok], Z[ok]], axis=1)
    R = scene.T_world_body[:3, :3]
    return _world(scene, p), n @ R.T


@dataclass(frozen=True)
class TargetPlan:
    """The plan of one target on one subject (world frame)."""

    target: str
    registration: str
    estimate: FloatArray
    """Estimated target points ``world O_i`` (M×3)."""
    b_star: FloatArray
    """Planned base pose (x, y, yaw), world."""
    poses: FloatArray
    """Scan path probe poses (N×4×4), lines and lifts (:class:`~rus_gym.pipeline.boustrophedon.ScanPath`)."""
    line: NDArray[np.int64]
    """Per pose: its line, −1 on a lift."""
    n_lines: int
    esf: float
    """ESF of the ROI against the true target's box (couch-plane axes): the paper's ROI (the skin that sees the
    target), not its reachable part the path covers (:data:`REACH_FILTER`)."""
    assd: float
    """ASSD (m) between the estimated and the true structure (0 for the oracle)."""

    @cached_property
    def centroid(self) -> FloatArray:
        """Mean of :attr:`estimate` (world), computed once: the env's bearing feature reads it every step."""
        return np.asarray(self.estimate.mean(axis=0))


def reachable_skin(scene: Any, base_pose: FloatArray, skin: FloatArray, normals: FloatArray) -> NDArray[np.bool_]:
    """Mask of the world ``skin`` points (outward ``normals``) whose orthogonal probe pose the scene's mobile arm
    reaches from world ``base_pose`` (x, y, yaw) by its capability map
    (:func:`rus_gym.pipeline.csa.reachable_from_base`; 98.6–99.2 % the same verdicts as per-pose IK on the liver
    plans of test subjects 1100–1101) — and also lifted by the lift's height (:data:`~rus_gym.pipeline.
    boustrophedon.LIFT` along the couch normal, plan 16): a line at the rim of the arm's reach cannot be lifted
    off, and every later line is then left out of the scan (train subject 1: 8 of 11 lines)."""
    from rus_gym.pipeline.boustrophedon import LIFT
    from rus_gym.pipeline.csa import capability_map, reachable_from_base

    cmap = capability_map(scene.robot.name)
    ok, _ = reachable_from_base(cmap, base_pose, skin, -normals)
    lifted, _ = reachable_from_base(cmap, base_pose, skin + LIFT * scene.T_world_body[:3, 2], -normals)
    return ok & lifted


def _point_assd(a: FloatArray, b: FloatArray) -> float:
    from scipy.spatial import cKDTree

    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float((da.sum() + db.sum()) / (len(da) + len(db)))


def _atlas_inputs(scene: Any, targets: tuple[str, ...]) -> tuple[Any, dict[str, FloatArray], FloatArray]:
    """(registration, {target: world b*}, world skin cloud) of the paper's pipeline (H1's modules)."""
    from rus_gym.anatomy.atlas import atlas
    from rus_gym.pipeline import moruss

    exploration = moruss.explore_body(scene)
    reg = moruss.register_atlas(atlas(), exploration)
    lut = cached_lut(targets)
    b = {t: np.asarray(moruss.base_pose_in_world(lut[t], reg), np.float64) for t in targets}
    return reg, b, np.asarray(exploration.body_points, np.float64)


LIFT_RETREAT = 0.01
"""How far (m) the episode's lifts back the probe off along its beam before rising and land along it
(:func:`rus_gym.pipeline.boustrophedon.lift_transition`'s ``retreat``): the flank's lines end on skin sloping
50-65°, where a vertical lift pressed the face into the flank's bulge above it."""
SHIPPED_LUT = Path(__file__).with_name("moruss_lut.json")
"""The CSA look-up table of the atlas for :data:`TARGETS`, computed once (``python -m rus_gym.pipeline csa
--robot ur3_mobile``, the paper's 50 mm floor and 10 mm skin) and shipped: the paper computes it once per
system configuration. Its ``meta`` names the capability-map version it was computed with; a table of another
version is recomputed into the cache."""


def cached_lut(targets: tuple[str, ...]) -> dict[str, Any]:
    """The CSA look-up table of the atlas for ``targets``: the shipped table (:data:`SHIPPED_LUT`) when it is
    current and holds them, else computed once (:func:`rus_gym.pipeline.csa.csa_lut`) and kept under the cache
    root."""
    from rus_gym.anatomy.atlas import atlas
    from rus_gym.anatomy.cache import cache_dir
    from rus_gym.pipeline import csa

    def current(path: Path) -> dict[str, Any] | None:
        try:
            lut: dict[str, Any] = dict(csa.load_lut(path))
            meta = json.loads(path.read_text()).get("meta", {})
        except (FileNotFoundError, ValueError):  # CorruptFileError is a ValueError
            return None
        if meta.get("capability") != csa.CAPABILITY_VERSION or not all(t in lut for t in targets):
            return None
        return lut

    for path in (SHIPPED_LUT, cache_dir() / "moruss" / f"lut_{'-'.join(sorted(targets))}.json"):
        lut = current(path)
        if lut is not None:
            return lut
    lut = dict(csa.csa_lut(atlas(), list(targets)))
    path.parent.mkdir(parents=True, exist_ok=True)
    csa.save_lut(path, lut, meta={"capability": csa.CAPABILITY_VERSION})
    return lut


def plan_target(scene: Any, subject: Any, target: str, registration: str,
                atlas_inputs: tuple[Any, dict[str, FloatArray], FloatArray] | None = None) -> TargetPlan:
    """Steps 1-3 of the module docstring for one target."""
    from rus_gym.errors import DegenerateInputError
    from rus_gym.pipeline.boustrophedon import (
        boustrophedon_path,
        off_arms,
        outward_normals,
        target_roi,
    )
    from rus_gym.pipeline.forensic_metrics import esf

    check_choice("target", target, TARGETS)
    check_choice("registration", registration, REGISTRATIONS)
    truth = _world(scene, true_structure_points(subject, target))
    up = scene.T_world_body[:3, 2]
    d_scan = scene.T_world_body[:3, 0]
    if registration == "oracle":
        estimate = truth
        b_star = oracle_base_pose(scene, truth)
        skin, normals = oracle_skin(scene)
        err = 0.0
    else:
        reg, b, skin = atlas_inputs if atlas_inputs is not None else _atlas_inputs(scene, (target,))
        estimate = np.asarray(reg.structure(target), np.float64)
        b_star = b[target]
        normals = outward_normals(skin, up)
        err = _point_assd(estimate, truth)
    # windows on an arm are no ROI (plan 16): sound entering the arm meets the humerus
    if scene.keypoints is not None:
        clear = off_arms(skin, scene.keypoints_world())
        if clear.sum() >= 3:
            skin, normals = skin[clear], normals[clear]
    kw = dict(d_scan=d_scan, up=up, max_normal_angle=MAX_NORMAL_ANGLE, half_angle=HALF_ANGLE,
              face_radius=FACE_RADIUS)
    roi = paper_roi = target_roi(skin, estimate, IMAGING_DEPTH, skin_normals=normals, **kw)
    if REACH_FILTER:
        ok = reachable_skin(scene, b_star, skin, normals)
        if ok.sum() >= 3:
            try:
                roi = target_roi(skin[ok], estimate, IMAGING_DEPTH, skin_normals=normals[ok], **kw)
            except DegenerateInputError:  # nothing reachable sees the target: the full ROI (scanned in part)
                roi = paper_roi
    path = boustrophedon_path(roi, PROBE_WIDTH)
    # the ESF (III-A) of the paper's ROI: the skin that sees the target, whatever the arm reaches
    uv = np.stack([truth @ paper_roi.d_scan, truth @ paper_roi.d_across], axis=1)
    e = esf(paper_roi.lo, paper_roi.hi, uv.min(axis=0), uv.max(axis=0))
    return TargetPlan(target, registration, estimate, np.asarray(b_star, np.float64), path.poses, path.line,
                      path.n_lines, e, err)


def plan_key(subject_id: int, scene: Any, target: str, registration: str) -> str:
    """The cache key: :data:`PLAN_VERSION`, the subject's body, where the scene puts it, the robot, the target,
    the registration mode and the planner's settings."""
    from rus_gym.anatomy.imported import subject_key

    payload = {"version": PLAN_VERSION, "subject": subject_key(subject_id),
               "T_world_body": np.round(scene.T_world_body, 9).tolist(), "robot": scene.robot.name,
               "target": target, "registration": registration,
               "settings": [IMAGING_DEPTH, PROBE_WIDTH, BASE_CLEARANCE, SKIN_STEP, MAX_NORMAL_ANGLE, HALF_ANGLE,
                            FACE_RADIUS, REACH_FILTER]}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()[:24]


def track_path(kin: Any, q_start: FloatArray, poses: FloatArray, indentation: float = 0.0, stride: int = 10,
               tol_position: float = 2e-3, tol_rotation: float = np.deg2rad(2.0)
               ) -> tuple[NDArray[np.bool_], FloatArray, NDArray[np.int64]]:
    """Follow a pose path (pressed by ``indentation`` along the beam) with the arm, its base held where
    ``q_start`` puts it: damped least-squares IK (:func:`rus_gym.world.ik_dls`) every ``stride`` poses,
    each warm-started from the last reached configuration (as the arm follows the path: one IK branch, no
    jumps to another one that a real arm would have to swing through). Returns which poses are
    reachable (a pose between two checked ones when both are), the configuration at each checked pose (the
    last reached one where a check failed) and the checked indices."""
    from rus_gym.world import ik_dls

    n = len(poses)
    idx = np.unique(np.append(np.arange(0, n, max(int(stride), 1)), n - 1))
    active = np.ones(kin.nq, bool)
    active[:3] = False
    q = np.asarray(q_start, np.float64).copy()
    ok = np.zeros(len(idx), bool)
    qs = np.empty((len(idx), kin.nq))
    for j, i in enumerate(idx):
        T = poses[i].copy()
        T[:3, 3] += T[:3, 2] * indentation
        r = ik_dls(kin, T, q, max_iter=25 if ok[j - 1] or j == 0 else 60, tol_position=tol_position,
                   tol_rotation=tol_rotation, active=active)
        ok[j] = r.converged
        if r.converged:
            q = r.q
        qs[j] = q
    pos = np.searchsorted(idx, np.arange(n))
    hi = np.clip(pos, 0, len(idx) - 1)
    lo = np.clip(np.where(idx[hi] == np.arange(n), hi, hi - 1), 0, len(idx) - 1)
    return np.asarray(ok[lo] & ok[hi]), qs, idx


@dataclass(frozen=True)
class BaseScan:
    """What an episode scans from one base pose: the reachable part of a plan and the arm's configurations
    along it (the IK branch the runtime IK is warm-started on)."""

    poses: FloatArray
    line: NDArray[np.int64]
    q_ref: FloatArray
    """Arm configurations (K×nq) at the poses ``q_index``."""
    q_index: NDArray[np.int64]
    reachable_share: float
    """Share of the plan's line poses the arm reaches."""

    def q_at(self, i: int) -> FloatArray:
        """The reference configuration at path index ``i`` (linear between the checked poses)."""
        k = int(np.searchsorted(self.q_index, i, side="right")) - 1
        k = min(max(k, 0), len(self.q_index) - 1)
        if k + 1 >= len(self.q_index):
            return self.q_ref[k].copy()
        a, b = self.q_index[k], self.q_index[k + 1]
        u = (i - a) / max(b - a, 1)
        return np.asarray(self.q_ref[k] + u * (self.q_ref[k + 1] - self.q_ref[k]))


def _runs(line: NDArray[np.int64], good: NDArray[np.bool_], min_run: int) -> list[tuple[int, int]]:
    """``[start, end)`` of the maximal stretches of ``good`` poses on one line, at least ``min_run`` long."""
    out = []
    start = None
    for i in range(len(line) + 1):
        on = i < len(line) and bool(good[i]) and (start is None or line[i] == line[start])
        if on and start is None:
            start = i
        elif not on and start is not None:
            if i - start >= min_run:
                out.append((start, i))
            start = i if (i < len(line) and good[i]) else None
    return out


FACE_FIT_TOL = 0.008
"""Largest vertical deviation (m) of the skin under the convex face's footprint from its least-squares plane for
the face to sit on it (:func:`face_fits`)."""


def _skin_under(scene: Any, poses: FloatArray, local: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Probe-frame points ``local`` (M×3) under each world pose (N×4×4) in the body frame (N×M×3), and the skin
    height at each one's x, y (N×M)."""
    P = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    hom = np.vstack([np.asarray(local, np.float64).T, np.ones(len(local))])  # 4×M
    pts = np.einsum("ij,njk,km->nmi", scene.T_body_world, P, hom)[..., :3]
    h, _, _ = scene.surface.sample(pts[..., 0], pts[..., 1])
    return pts, h


def face_fits(scene: Any, poses: FloatArray, elevation: float = 0.02) -> NDArray[np.bool_]:
    """Which probe poses (N×4×4, world) put the convex face on skin it can sit on: the skin heights under the
    face's footprint (5 points along the 45 mm chord × 3 across its ``elevation``) within :data:`FACE_FIT_TOL`
    of their least-squares plane, and skin (not the couch) under all of them. A smooth flank at the plans'
    steepest 65° deviates by about 4 mm over the footprint; the gap between trunk and arm, or the body's edge
    above the couch, by 20-100 mm: a face there straddles the gap and its end presses into the far side (lifts
    and line ends there reached the 15 N abort)."""
    u, v = np.meshgrid(np.linspace(-PROBE_WIDTH / 2, PROBE_WIDTH / 2, 5), np.linspace(-elevation / 2,
                                                                                     elevation / 2, 3))
    _, h = _skin_under(scene, poses, np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], axis=1))
    A = np.stack([np.ones(u.size), u.ravel(), v.ravel()], axis=1)  # the plane in the footprint's coordinates
    coef, *_ = np.linalg.lstsq(A, h.T, rcond=None)
    resid = np.abs(h - (A @ coef).T).max(axis=1)
    return np.asarray((resid <= FACE_FIT_TOL) & (h > 0.005).all(axis=1))


def face_clearance(scene: Any, poses: FloatArray, elevation: float = 0.02) -> FloatArray:
    """Per probe pose (N×4×4, world): the least height (m) of the convex face above the skin — over 9 points
    along its arc (:func:`rus_gym.world.probes.face_points`) × 3 across its ``elevation``, each against the
    skin height at its x, y (body frame); negative where the face is in the skin."""
    from rus_gym.world.probes import face_points

    local = np.array([p + np.array([0.0, y, 0.0]) for y in np.linspace(-elevation / 2, elevation / 2, 3)
                      for p in face_points("convex", 9)])
    pts, h = _skin_under(scene, poses, local)
    return np.asarray((pts[..., 2] - h).min(axis=1))


def _liftable_end(kin: Any, seg: FloatArray, qs: FloatArray, idx: NDArray[np.int64], cut: int, up: FloatArray,
                  indentation: float, min_run: int) -> int:
    """The run ``seg[:cut]`` shortened to end at its last checked pose (``idx``, configurations ``qs``) from
    which the arm lifts the probe a quarter of :data:`~rus_gym.pipeline.boustrophedon.LIFT` along ``up``: a
    line that runs out to the rim of the reach, the elbow straight, cannot be lifted off, and every later line
    would be left out of the scan for want of a lift (train subject 1: 8 of 11 lines). 0 when no such pose
    leaves ``min_run`` poses."""
    from rus_gym.pipeline.boustrophedon import LIFT
    from rus_gym.world import ik_dls

    active = np.ones(kin.nq, bool)
    active[:3] = False
    for j in range(len(idx) - 1, -1, -1):
        i = int(idx[j])
        if i >= cut:
            continue
        if i + 1 < min_run:
            break
        T = seg[i].copy()
        T[:3, 3] += T[:3, 2] * indentation + np.asarray(up, np.float64) * (LIFT / 4)
        if ik_dls(kin, T, qs[j], max_iter=60, tol_position=2e-3, tol_rotation=np.deg2rad(2.0),
                  active=active).converged:
            return i + 1
    return 0


def scan_from_base(kin: Any, q_start: FloatArray, poses: FloatArray, line: NDArray[np.int64], up: FloatArray,
                   indentation: float = 0.0, min_run: int = 10, spacing: float = 0.001,
                   fits: NDArray[np.bool_] | None = None,
                   clearance: Callable[[FloatArray], FloatArray] | None = None) -> BaseScan:
    """What an episode scans from the base of ``q_start``: the plan's reachable runs (:func:`track_path` over the
    plan), in order, each joined to the last by a lift (:func:`rus_gym.pipeline.boustrophedon.lift_transition`,
    clearing the path's skin points, backing off along the beam by :data:`LIFT_RETREAT` first) that the arm can
    follow from where the last run left it — 20 mm, else 10 mm, else 5 mm high; a run no lift reaches is left
    out, a run is cut where the arm stops following it — and the arm's configurations along the result. With
    nothing reachable: the first pose lifted, as a 2-pose hover (the scan images nothing).

    ``fits``: which poses the face can sit on (:func:`face_fits`; default all); the others are left out as the
    unreachable ones are. ``clearance``: the face's height above the skin per pose (:func:`face_clearance`);
    with it a lift must keep the face off the skin once it is :data:`LIFT_RETREAT` from either end."""
    from rus_gym.pipeline.boustrophedon import LIFT, lift_transition

    reach, _, _ = track_path(kin, q_start, poses, indentation)
    if fits is not None:
        reach &= np.asarray(fits, bool)
    skin = poses[line >= 0, :3, 3][::5]
    pieces: list[FloatArray] = []
    labels: list[NDArray[np.int64]] = []
    qrefs: list[FloatArray] = []
    qidx: list[NDArray[np.int64]] = []
    n = 0
    q_last = np.asarray(q_start, np.float64)

    def add(P: FloatArray, lab: int, qs: FloatArray, idx: NDArray[np.int64]) -> None:
        nonlocal n, q_last
        pieces.append(P)
        labels.append(np.full(len(P), lab, np.int64))
        qrefs.append(qs)
        qidx.append(idx + n)
        n += len(P)
        q_last = qs[-1]

    for a, b in _runs(line, (line >= 0) & reach, min_run):
        seg = poses[a:b]
        if pieces:
            for lift in (LIFT, LIFT / 2, LIFT / 4):
                tr = lift_transition(pieces[-1][-1], seg[0], lift, spacing, obstacles=skin, up=up,
                                     retreat=LIFT_RETREAT)
                if clearance is not None and len(tr):
                    far = np.minimum(np.linalg.norm(tr[:, :3, 3] - pieces[-1][-1][:3, 3], axis=1),
                                     np.linalg.norm(tr[:, :3, 3] - seg[0][:3, 3], axis=1)) > LIFT_RETREAT
                    if far.any() and clearance(tr[far]).min() < 0.0:
                        continue
                ok_t, qs_t, idx_t = track_path(kin, q_last, tr, indentation) if len(tr) else (
                    np.ones(0, bool), np.zeros((0, kin.nq)), np.zeros(0, np.int64))
                if ok_t.all():
                    break
            else:
                continue
        ok_s, qs_s, idx_s = track_path(kin, q_last if not pieces else (qs_t[-1] if len(tr) else q_last), seg,
                                       indentation)
        cut = int(np.argmin(ok_s)) if not ok_s.all() else len(seg)
        cut = _liftable_end(kin, seg, qs_s, idx_s, cut, up, indentation, min_run)
        if cut < min_run:
            continue
        if pieces and len(tr):
            add(tr, -1, qs_t, idx_t)
        keep = idx_s < cut
        add(seg[:cut], int(line[a]), qs_s[keep] if keep.any() else qs_s[:1], idx_s[keep] if keep.any() else
            idx_s[:1])
    share = float(reach[line >= 0].mean()) if np.any(line >= 0) else 0.0
    if not pieces:
        T = poses[0].copy()
        T[:3, 3] += np.asarray(up, np.float64) * LIFT
        T2 = T.copy()
        T2[:3, 3] += np.asarray(up, np.float64) * spacing
        q = np.asarray(q_start, np.float64)[None]
        return BaseScan(np.stack([T, T2]), np.full(2, -1, np.int64), q, np.zeros(1, np.int64), share)
    return BaseScan(np.concatenate(pieces), np.concatenate(labels), np.concatenate(qrefs), np.concatenate(qidx),
                    share)


_MEMO: dict[tuple[int, str, str, str], TargetPlan] = {}


def cached_plan(subject_id: int, scene: Any, subject: Any, target: str, registration: str) -> TargetPlan:
    """:func:`plan_target`, planned once per (subject, target, registration) and kept in memory and on disk."""
    from rus_gym.anatomy.cache import cache_dir, load_arrays, save_arrays
    from rus_gym.errors import CorruptFileError

    key = plan_key(subject_id, scene, target, registration)
    memo = _MEMO.get((subject_id, target, registration, key))
    if memo is not None:
        return memo
    path = cache_dir() / "plans" / f"moruss_{subject_id}_{target}_{registration}_{key}.npz"
    try:
        a = load_arrays(path)
        meta = a["meta"]
        plan = TargetPlan(target, registration, a["estimate"], a["b_star"], a["poses"], a["line"].astype(np.int64),
                          int(meta[0]), float(meta[1]), float(meta[2]))
    except (FileNotFoundError, CorruptFileError, KeyError):
        plan = plan_target(scene, subject, target, registration)
        save_arrays(path, {"estimate": plan.estimate, "b_star": plan.b_star, "poses": plan.poses, "line": plan.line,
                           "meta": np.array([plan.n_lines, plan.esf, plan.assd], np.float64)})
    _MEMO[(subject_id, target, registration, key)] = plan
    return plan
