"""RusForensic-v0 — MORUSS (Grube et al. 2026, 002_0b90136ebd219552.txt): a UR3 on a mobile base places its base
for a target organ, then covers the organ with a boustrophedon ultrasound scan.

## Description
Per episode a subject and one target structure (``targets``: liver, right/left kidney, right/left femur; one
drawn per episode). The planning stage runs once per subject and target (:mod:`rus_gym.envs.plans.moruss`,
cached): the target is estimated by registering the atlas to the body cloud of the base camera's exploration
(``registration="atlas"``, section II-C-2) or taken from the subject (``"oracle"``, an ablation); the base pose
b* comes from the configuration-space analysis's look-up table (II-B-2) and the scan path is a boustrophedon
of B-splines over the target's ROI on the skin, the probe orthogonal to the skin (II-C-3,
:mod:`rus_gym.pipeline.boustrophedon`). At reset the base is driven from a random spot in the room to its
goal with :class:`~rus_gym.world.BaseNavigator` (``base_placement``: b*, or the paper's stationary bases at the
couch's longitudinal midpoint, III-A) and lands with the platform's localisation error; then the probe scans
the path at ``scan_speed`` with the convex abdominal probe (3.5 MHz, 15 cm depth, R = 45 mm, 60°; the
Cephasonics CPC12835R5P class of the paper) while MORUSS's proportional force law holds 2.5 N (III-B,
:class:`~rus_gym.control.hybrid_force.PIForceController` ``(f_desired=2.5, k_i=0)``: each control period the
depth offset moves by ``k_p (2.5 N − f)``, ``k_p = 0.2 mm/N``). The episode scans the part of the plan the
arm reaches from the placed base: the plan's lines are followed with IK from the goal base pose, the
reachable stretches kept and joined by lifts the arm can follow
(:func:`~rus_gym.envs.plans.moruss.scan_from_base`, once per target and placement; the run-time IK is
warm-started on that IK branch and solves from the true base). Between stretches the probe lifts straight up
20 mm and moves over (no force law there, except backing off an unplanned contact; lost contact does not
end the episode). The agent fans the probe in
and out of plane and offsets its depth on top of the law (``action_mode="residual"``) or instead of it
(``"absolute"``) — the paper's outlook (IV-C: "adaptive probe orientation to optimize acoustic windows") — on the
path's lines. A lift is the plan's: its clearance was checked for the upright probe
(:func:`~rus_gym.envs.plans.moruss.scan_from_base`), so there the tilts return to zero at the tilt rate limit and the
agent's depth offset is not applied (a probe held at −13°/−15° through a lift landed its face edge on the next
line's skin and hit the 15 N abort).

## Action Space
``Box(-1, 1, (3,), float32)``, scaled inside the env:

| index | meaning | min | max | unit |
|---|---|---|---|---|
| 0 | in-plane tilt increment (about probe y: rocking) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 1 | out-of-plane tilt increment (about probe x: fanning) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 2 | depth offset along the beam (positive presses) | −max_depth_mm | +max_depth_mm | mm |

Accumulated tilts are limited to ±``max_tilt_deg``. In residual mode the force law's accumulated depth offset
is added to index 2. On a lift between lines (``on_line`` 0) the action is not applied: the tilts return towards
zero by ``max_tilt_step_deg`` per step and the depth is the law's.

## Observation Space
``"image"``: ``Box(0, 255, (1, 128, 128), uint8)`` (the B-mode frame); ``"features"``: :data:`FEATURES`
(coverage so far, force, force error, tilts, depth, the law's depth, progress, on-a-line and contact flags, the
bearing and distance of the *estimated* target centroid (the registered atlas, not the ground truth) in the
probe frame, the face's coupling in 8 bins, the tilts' last change: without it a policy of the observation could
not tell fanning out from fanning back, so it could not sweep); ``"dict"``: both.

## Rewards
``r = Σ_k r_k``, each in ``info["reward_<k>"]``:

* ``coverage = w_coverage · 100 · n_new / n_target`` — voxels (2 mm, body frame) of the *true* target newly
  imaged by this frame, coupled and unshadowed (the frame's ground-truth labels and visibility), in
  percentage points of the target's voxels;
* ``quality = w_quality · q`` — ``q`` (``info["image_quality"]``) the share of the field of view's pixels that
  show the *true* target visibly (coupled, above the noise floor, not behind bone or gas): the target seen, not
  merely a clear frame (``info["visible_fov"]``, the share of all visible pixels, is reported beside it);
* ``force = −w_force · min(e², 4)``, ``e = (f − 2.5 N) / 2.5 N``, on the path's lines (0 on a lift): quadratic,
  as the force RMSE the scan is judged by (a linear term capped at 2.5 N let an agent trade large force errors
  for coverage);
* ``action = −w_action · ‖a‖²/3``;
* ``abort = −w_abort`` on the step the 15 N abort ends the episode (0 otherwise). The capped force term and the
  coverage already gained make an early end cheap near the path's end: without it an agent tilting the face's
  edge into the skin at 80 % of the path lost only the force penalty of the remaining steps, which it would
  otherwise have paid.

## Starting State
The base at its goal (b* or a fixed base) plus the localisation error (``base_error_mm`` per axis,
``base_yaw_error_deg``, Gaussian; the paper's lab: ≈ 5 mm), the probe on the path's first pose pressed by the
indentation of 2.5 N.

## Episode End
Termination: contact force above ``force_abort`` (15 N). Truncation: the end of the path (or the time limit).
The last step's ``info`` carries ``final_coverage`` (the share of the true target's voxels imaged visibly,
the reward's measure), ``final_fov_coverage`` (the scan's coverage of section IV: target voxels inside the field
of view of the coupled scanlines, attenuation and shadows aside; the frames are < 1 mm apart, denser than half a
coverage voxel, so the running count equals the interpolated-scan coverage of
:func:`rus_gym.pipeline.forensic_metrics.imaged_volume`), ``esf`` (the ROI's encompassment of the true target),
``atlas_assd`` (m, estimated vs true structure) and ``reachable_path`` (the share of the planned lines the arm
reaches from its base). The paper's Table 3 measure, the *reachable* coverage C_i(b) — the true target inside the
US windows the arm reaches from the base, whatever the path — is :meth:`ForensicEnv.reachable_coverage`.

## Arguments
``subjects``, ``targets`` (a name or names of :data:`~rus_gym.envs.plans.moruss.TARGETS`; default the
abdominal ones), ``base_placement`` (``"csa"`` | ``"fixed_left"`` | ``"fixed_right"``), ``registration``
(``"atlas"`` | ``"oracle"``), ``obs_mode``, ``action_mode``, ``scan_speed`` (m/s, 0.025), ``f_target`` (N,
2.5), ``k_p`` (m/N per period, 2e-4), ``max_tilt_step_deg`` (1), ``max_tilt_deg`` (15), ``max_depth_mm`` (10),
``base_error_mm`` (5), ``base_yaw_error_deg`` (1), weights ``w_coverage, w_quality, w_force, w_action,
w_abort`` (1, 0.01, 0.1, 0.005, 20), ``record_frames`` (keep the frames for :meth:`ForensicEnv.tracked_frames`),
``render_mode``, ``force_abort``, ``task_cache_size``.

## Version History
* v0: initial release.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.envs._coverage import mark_frame
from rus_gym.envs.base import RANDOM_BASELINE, ActionMode, Baseline, Metric, ObsMode, RewardBook, RusEnv, Signal
from rus_gym.envs.features import Feature, FeatureTable
from rus_gym.envs.render import Label, Trace, composite_frame
from rus_gym.envs.scan import PathFollower, ProbeCommand, bearing, clip_scalar
from rus_gym.envs.sensing import ProbeReading
from rus_gym.errors import check_choice

__all__ = ["BASE_PLACEMENTS", "FEATURES", "ForensicEnv"]

N_COLUMN_BINS = 8
VOXEL = 0.002
"""Edge of the coverage grid's voxels (m)."""
BASE_PLACEMENTS = ("csa", "fixed_left", "fixed_right")
WINDOWS = {"liver": "liver", "kidney_right": "kidney", "kidney_left": "kidney", "femur_right": "body",
           "femur_left": "body"}
"""The subject's label-volume window each target is imaged in (femurs: the whole-body 3 mm volume)."""
TARGET_TISSUES = {"liver": ("liver",), "kidney_right": ("kidney",), "kidney_left": ("kidney",),
                  "femur_right": ("bone",), "femur_left": ("bone",)}
TISSUE_DAMPING_RATIO = 0.1
"""Damping ratio of the probe–tissue contact (:func:`rus_gym.world.build_scene`; see ``_build_task``)."""
ROOM_START = ((1.1, 1.6), (-1.6, 0.4))
"""Where the base starts in the room (body frame): |x| and y ranges (m), on either side of the couch."""

FEATURES = FeatureTable([
    Feature("coverage", 0.0, 1.0, lambda e: e._coverage_fraction(), "share of the target's voxels imaged so far"),
    Feature("force", -1.0, 3.0, lambda e: e._reading.force / 10.0, "contact force along the beam, N/10"),
    Feature("force_error", -1.0, 4.0, lambda e: (e._reading.force - e.f_target) / e.f_target,
            "(f − f_target) / f_target"),
    Feature("tilt_in", -1.0, 1.0, lambda e: e._cmd.tilt_in / e.max_tilt, "in-plane tilt / max_tilt"),
    Feature("tilt_out", -1.0, 1.0, lambda e: e._cmd.tilt_out / e.max_tilt, "out-of-plane tilt / max_tilt"),
    Feature("depth_offset", -2.0, 2.0, lambda e: e._cmd.depth / e.max_depth, "depth offset / max_depth"),
    Feature("law_depth", -1.0, 1.0, lambda e: e._law_depth / e.max_depth,
            "the force law's accumulated depth offset, action units"),
    Feature("progress", 0.0, 1.0, lambda e: e._follower.progress(), "fraction of the path scanned"),
    Feature("on_line", 0.0, 1.0, lambda e: float(e._on_line), "1 on a path line, 0 on a lift between lines"),
    Feature("in_contact", 0.0, 1.0, lambda e: float(e._reading.in_contact), "probe in contact"),
    Feature("target_bearing", -1.0, 1.0, lambda e: e._bearing[:3],
            "unit vector to the estimated target centroid in the probe frame", size=3),
    Feature("target_distance", 0.0, 5.0, lambda e: e._bearing[3], "distance to the estimated centroid / 0.2 m"),
    Feature("coupling", 0.0, 1.0, lambda e: e._column_coupling, "per-column coupling of the face", size=N_COLUMN_BINS),
    Feature("tilt_rate", -1.0, 1.0, lambda e: e._cmd.tilt_rate / e.max_tilt_step,
            "the last step's change of the in-plane and out-of-plane tilts / max_tilt_step", size=2),
])
"""The ``features`` observation, declared once."""
FEATURE_NAMES = FEATURES.names


CSA_SKIN_STEP = 0.01
"""Skin resolution (m) of the windows of :meth:`ForensicTask.reachable_coverage`: the paper's CSA's 1 cm."""


@dataclass
class CoverageGrid:
    """The true target's voxels (body frame) of one target on one subject."""

    origin: NDArray[np.float64]
    shape: tuple[int, int, int]
    target: NDArray[np.bool_]
    lut: NDArray[np.bool_]
    """Label → is the target's tissue."""


@dataclass
class ForensicTask:
    """Built once per subject: scene, the plans and simulators and coverage grids per target (lazily)."""

    subject_id: int
    scene: Any
    registration: str
    T_probe_image: NDArray[np.float64]
    pixel: float
    fov_pixels: int
    fov_lines: NDArray[np.int64]
    """Per image pixel: its scanline, −1 outside the sector."""
    plans: dict[str, Any] = field(default_factory=dict)
    sims: dict[str, Any] = field(default_factory=dict)
    grids: dict[str, CoverageGrid] = field(default_factory=dict)
    scans: dict[tuple[str, str], Any] = field(default_factory=dict)
    skin: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None = None
    """For :meth:`reachable_coverage` (lazily): the subject's oracle skin at the CSA's 10 mm and its normals
    (world; the windows), and at 4 mm (the body's surface for the through-tissue test)."""

    @property
    def subject(self) -> Any:
        """The subject (kept in memory by :mod:`rus_gym.anatomy`; not held here, so that the task pickles)."""
        from rus_gym.anatomy import make_subject

        return make_subject(self.subject_id)

    def plan(self, target: str) -> Any:
        from rus_gym.envs.plans.moruss import cached_plan

        if target not in self.plans:
            self.plans[target] = cached_plan(self.subject_id, self.scene, self.subject, target, self.registration)
        return self.plans[target]

    def sim(self, target: str) -> Any:
        from rus_gym.anatomy.imported import subject_seed
        from rus_gym.ultrasound import Simulator

        w = WINDOWS[target]
        if w not in self.sims:
            self.sims[w] = Simulator(self.subject.volumes_for(w), _probe(), seed=subject_seed(self.subject_id))
        return self.sims[w]

    def base_scan(self, target: str, placement: str, q_base: NDArray[np.float64], indentation: float) -> Any:
        """The reachable part of ``target``'s plan from the ``placement``'s goal base pose and the arm's
        configurations along it (:func:`rus_gym.envs.plans.moruss.scan_from_base`), once per target and
        placement: the episode's base error moves the base by millimetres, the IK at run time solves from the
        true base."""
        from rus_gym.envs.plans.moruss import face_clearance, face_fits, scan_from_base

        key = (target, placement)
        if key not in self.scans:
            sc = self.scene
            q = sc.q_home.copy()
            q[:3] = q_base
            plan = self.plan(target)
            self.scans[key] = scan_from_base(sc.kin, q, plan.poses, plan.line, sc.T_world_body[:3, 2], indentation,
                                             fits=face_fits(sc, plan.poses),
                                             clearance=lambda P: face_clearance(sc, P))
        return self.scans[key]

    def grid(self, target: str) -> CoverageGrid:
        from rus_gym.anatomy.tissues import label
        from rus_gym.envs.plans.moruss import true_structure_points
        from rus_gym.ultrasound.metrics import target_lut

        if target not in self.grids:
            pts = true_structure_points(self.subject, target)
            lo = pts.min(axis=0) - 0.006
            hi = pts.max(axis=0) + 0.006
            shape = tuple(int(np.ceil((h - l) / VOXEL)) + 1 for l, h in zip(lo, hi))
            ax = [lo[d] + VOXEL * np.arange(shape[d]) for d in range(3)]
            centres = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)
            lut = target_lut([label(n) for n in TARGET_TISSUES[target]])
            inside = lut[self.subject.label_at(centres, window=WINDOWS[target])]
            if target.startswith("femur"):  # both femurs are bone: keep this side's shaft (its points' box)
                inside &= (centres[:, 0] > 0) == (target == "femur_left")
            self.grids[target] = CoverageGrid(lo, shape, inside.reshape(shape), lut)  # type: ignore[arg-type]
        return self.grids[target]

    def reachable_coverage(self, target: str, base_pose: NDArray[np.float64]) -> float:
        """MORUSS's ``C_i(b)`` on this subject (:func:`rus_gym.pipeline.csa.reachable_coverage`): the share of the
        true target's voxels inside the union of the US windows of the subject's skin (the oracle cloud, couch
        excluded) that the arm reaches from world base pose ``base_pose`` (x, y, yaw)."""
        from rus_gym.envs.plans.moruss import oracle_skin
        from rus_gym.pipeline.csa import capability_map, reachable_coverage

        if self.skin is None:
            skin, normals = oracle_skin(self.scene, CSA_SKIN_STEP)
            self.skin = (skin, normals, oracle_skin(self.scene)[0])
        skin, normals, surface = self.skin
        g = self.grid(target)
        idx = np.argwhere(g.target)
        T = self.scene.T_world_body
        pts = (np.asarray(g.origin) + VOXEL * idx) @ T[:3, :3].T + T[:3, 3]
        return reachable_coverage(capability_map(self.scene.robot.name), base_pose, skin, normals, pts,
                                  surface=surface)


def _probe() -> Any:
    """The convex abdominal probe of MORUSS with the scene's face radius (45 mm, chord 45 mm)."""
    from rus_gym.ultrasound import convex_probe
    from rus_gym.world import PROBE_SHAPES

    return convex_probe(radius=PROBE_SHAPES["convex"].radius, out_size=128)


def _fov_lines(probe: Any) -> NDArray[np.int64]:
    """Per pixel of the scan-converted image: the scanline it lies on (nearest by angle), −1 outside the convex
    sector."""
    n = probe.out_size
    rows, cols = np.meshgrid(np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64), indexing="ij")
    x, z = probe.pixel_to_probe(rows.ravel(), cols.ravel())
    r = np.hypot(x, z + probe.radius)
    ang = np.arctan2(x, z + probe.radius)
    inside = (r >= probe.radius) & (r <= probe.radius + probe.depth) & (np.abs(ang) <= probe.sector / 2)
    line_ang = np.arctan2(probe.directions[:, 0], probe.directions[:, 2])
    k = np.clip(np.searchsorted(line_ang, ang), 1, len(line_ang) - 1)
    k -= (ang - line_ang[k - 1]) < (line_ang[k] - ang)
    return np.where(inside, k, -1).reshape(n, n).astype(np.int64)


class ForensicEnv(RusEnv):
    """RusForensic-v0; see the module docstring."""

    signals: ClassVar[tuple[Signal, ...]] = (
        Signal("coverage", "", "higher", "share of the true target's voxels imaged so far"),
        Signal("new_target_voxels", "", "higher", "target voxels this frame added"),
        Signal("image_quality", "", "higher", "share of the field of view showing the true target visibly"),
        Signal("visible_fov", "", "higher", "share of the field of view that is visible (any tissue)"),
        Signal("force", "N", None, "contact force along the beam"),
        Signal("force_error", "N", "lower", "f − f_target on the path's lines (0 on a lift)"),
        Signal("tilt_in", "rad", None, "in-plane tilt"),
        Signal("tilt_out", "rad", None, "out-of-plane tilt (fanning)"),
        Signal("depth_offset", "m", None, "depth offset along the beam"),
        Signal("progress", "", None, "fraction of the path scanned"),
        Signal("on_line", "", None, "1 on a path line, 0 on a lift"),
        Signal("in_contact", "", None, "probe in contact with the skin"),
        Signal("base_error", "m", "lower", "distance of the base from its planned pose"),
    )
    key_metrics: ClassVar[tuple[Metric, ...]] = (
        Metric("mean_final_coverage", "target coverage C_i", "", "higher",
               "share of the true target's voxels imaged by the end of the scan (MORUSS Table 3)"),
        Metric("mean_final_fov_coverage", "C_i (paper)", "", "higher",
               "share of the true target's voxels inside the coupled field of view of the scan (MORUSS's C_i: the "
               "imaged region, without attenuation or shadows)"),
        Metric("mean_image_quality", "visible target in view", "", "higher",
               "share of the sector showing the true target visibly"),
        Metric("force_rmse", "force error", "N", "lower", "RMS of f − 2.5 N on the path's lines"),
        Metric("mean_esf", "ESF", "", "lower", "ROI encompassment of the true target (≤ 1: enclosed; Table 2)"),
    )
    baselines: ClassVar[tuple[Baseline, ...]] = (
        Baseline("moruss", "the paper's system: base at b*, orthogonal probe, P force law at 2.5 N", ("law_depth",)),
        Baseline("fixed_left", "the stationary base at the couch's left midpoint (III-A), the paper's scan",
                 ("law_depth",), env_kwargs={"base_placement": "fixed_left"}),
        Baseline("fixed_right", "the stationary base at the couch's right midpoint (III-A), the paper's scan",
                 ("law_depth",), env_kwargs={"base_placement": "fixed_right"}),
        RANDOM_BASELINE,
    )
    law_components: ClassVar[Mapping[str, int]] = {"law_depth": 2}
    features: ClassVar[FeatureTable] = FEATURES

    def __init__(
        self,
        *,
        subjects: str | int | Sequence[int] = "train",
        targets: str | Sequence[str] = ("liver", "kidney_right", "kidney_left"),
        base_placement: str = "csa",
        registration: str = "atlas",
        obs_mode: str | ObsMode = ObsMode.DICT,
        action_mode: str | ActionMode = ActionMode.RESIDUAL,
        scan_speed: float = 0.025,
        f_target: float = 2.5,
        k_p: float = 2e-4,
        max_tilt_step_deg: float = 1.0,
        max_tilt_deg: float = 15.0,
        max_depth_mm: float = 10.0,
        base_error_mm: float = 5.0,
        base_yaw_error_deg: float = 1.0,
        w_coverage: float = 1.0,
        w_quality: float = 0.01,
        w_force: float = 0.1,
        w_action: float = 0.005,
        w_abort: float = 20.0,
        record_frames: bool = False,
        render_mode: str | None = None,
        force_abort: float = 15.0,
        task_cache_size: int = 4,
    ):
        from rus_gym.envs.plans.moruss import REGISTRATIONS, TARGETS

        names = (targets,) if isinstance(targets, str) else tuple(targets)
        if not names:
            raise ValueError(f"targets={targets!r} is empty; allowed: one or more of {list(TARGETS)}")
        for t in names:
            check_choice("targets", t, TARGETS)
        self.targets = names
        self.base_placement = check_choice("base_placement", base_placement, BASE_PLACEMENTS)
        self.registration = check_choice("registration", registration, REGISTRATIONS)
        super().__init__(subjects=subjects, obs_mode=obs_mode, action_mode=action_mode, render_mode=render_mode,
                         force_abort=force_abort, contact_loss_s=None, task_cache_size=task_cache_size)
        self._positive(scan_speed=scan_speed, f_target=f_target, k_p=k_p)
        for name, v in (("base_error_mm", base_error_mm), ("base_yaw_error_deg", base_yaw_error_deg)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r}; allowed: a finite number >= 0")
        self.w = self._weights(w_coverage=w_coverage, w_quality=w_quality, w_force=w_force, w_action=w_action,
                               w_abort=w_abort)
        self.scan_speed, self.f_target, self.k_p = float(scan_speed), float(f_target), float(k_p)
        self.base_error = float(base_error_mm) * 1e-3
        self.base_yaw_error = float(np.deg2rad(base_yaw_error_deg))
        self.record_frames = bool(record_frames)
        self._setup_probe_scan(max_tilt_step_deg, max_tilt_deg, max_depth_mm, FEATURES.space())

    # ------------------------------------------------------------------------------------------------------
    def _build_task(self, subject_id: int) -> ForensicTask:
        from rus_gym.anatomy import make_subject
        from rus_gym.world import build_scene

        subject = make_subject(subject_id)
        # Tissue damping ζ = 0.1 of the arm's apparent mass at the probe, as RusCardiac-v0 and RusSweep3D-v0 use:
        # with build_scene's ζ = 1 the face meeting steep flank skin at scan speed rang (0 → 9 → 0 → 17 N over
        # consecutive periods, 8 N per contact at 0.2 mm depth: the damping term) and 5 of 12 `moruss` episodes
        # on test 1100-1105 ended in the 15 N abort; with ζ = 0.1 none did (coverage 0.26 → 0.36).
        scene = build_scene(subject.heightmap, robot="ur3_mobile", probe="convex", camera="joint4",
                            keypoints=subject.keypoints, tissue_damping_ratio=TISSUE_DAMPING_RATIO)
        probe = _probe()
        x0, z0, px = probe.image_extent()
        T_pi = np.eye(4)
        T_pi[:3, :3] = np.stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], axis=1)
        T_pi[:3, 3] = [x0 + 0.5 * px, 0.0, z0 + 0.5 * px]
        lines = _fov_lines(probe)
        task = ForensicTask(subject_id, scene, self.registration, T_pi, px, max(int((lines >= 0).sum()), 1), lines)
        for t in self.targets:  # plan every target now: a subject whose pipeline fails is skipped as a whole
            task.plan(t)
        return task

    def _goal(self, plan: Any) -> NDArray[np.float64]:
        from rus_gym.envs.plans.moruss import fixed_base_pose

        if self.base_placement == "csa":
            return np.asarray(plan.b_star, np.float64)
        return fixed_base_pose(self.task.scene, self.base_placement.removeprefix("fixed_"))

    def _drive_base(self, goal: NDArray[np.float64]) -> NDArray[np.float64]:
        """Drive from a random spot in the room to ``goal`` (:class:`BaseNavigator`, kinematic, 0.1 s steps, at
        most 120 s), then add the localisation error; returns the base's true world pose."""
        from rus_gym.world import BaseNavigator

        sc = self.task.scene
        rng = self.np_random
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        p = np.array([side * rng.uniform(*ROOM_START[0]), rng.uniform(*ROOM_START[1]), 0.0])
        T = sc.T_world_body
        w = p @ T[:3, :3].T + T[:3, 3]
        pose = np.array([w[0], w[1], rng.uniform(-np.pi, np.pi)])
        nav = BaseNavigator()
        for _ in range(1200):
            dyaw = (goal[2] - pose[2] + np.pi) % (2 * np.pi) - np.pi
            if np.hypot(*(goal[:2] - pose[:2])) < nav.tol and abs(dyaw) < np.deg2rad(0.5):
                break
            pose = nav.step(pose, goal, 0.1)
        err = rng.normal(0.0, 1.0, 3) * np.array([self.base_error, self.base_error, self.base_yaw_error])
        return pose + err

    def _base_joints(self, pose_world: NDArray[np.float64]) -> NDArray[np.float64]:
        """World (x, y, yaw) → the base joints (the URDF root stands under the body frame, on the floor)."""
        T = self.task.scene.T_world_body
        d = np.array([pose_world[0], pose_world[1], 0.0]) - T[:3, 3]
        loc = T[:3, :3].T @ d
        yaw0 = float(np.arctan2(T[1, 0], T[0, 0]))
        return np.array([loc[0], loc[1], float((pose_world[2] - yaw0 + np.pi) % (2 * np.pi) - np.pi)])

    def _reset_task(self, options: dict[str, Any]) -> dict[str, Any]:
        from rus_gym.control.hybrid_force import PIForceController

        task: ForensicTask = self.task
        if "target" in options:
            self.target = check_choice("options['target']", options.pop("target"), self.targets)
        else:
            self.target = self.targets[int(self.np_random.integers(len(self.targets)))]
        plan = self._plan = task.plan(self.target)
        self._sim = task.sim(self.target)
        self._sim.rng = np.random.default_rng(int(self.np_random.integers(2**63 - 1)))
        self._grid = task.grid(self.target)
        self._goal_pose = self._goal(plan)
        self._base_pose = self._drive_base(self._goal_pose)
        self._base_offset = float(np.hypot(*(self._base_pose[:2] - self._goal_pose[:2])))
        sc = task.scene
        self._d0 = self.f_target / sc.tissue_stiffness
        self._qb = self._base_joints(self._base_pose)
        self._scan = task.base_scan(self.target, self.base_placement, self._base_joints(self._goal_pose), self._d0)
        self._path, self._line = self._scan.poses, self._scan.line
        self._reach_share = self._scan.reachable_share
        self._follower = PathFollower([self._path], self.scan_speed, self.dt)
        self._follower.begin([0])
        self._cmd = ProbeCommand(self.max_tilt_step, self.max_tilt, self.max_depth)
        self._law = PIForceController(f_desired=self.f_target, k_p=self.k_p, k_i=0.0, max_offset=self.max_depth)
        self._law_depth = 0.0
        self._filled = np.zeros(self._grid.shape, bool)
        self._n_filled = 0
        self._filled_fov = np.zeros(self._grid.shape, bool)
        self._n_fov = 0
        self._n_target = max(int(self._grid.target.sum()), 1)
        self._frames: list[NDArray[np.uint8]] = []
        self._poses: list[NDArray[np.float64]] = []
        self._history: list[tuple[float, float]] = []
        self._on_line = True
        T0 = self._cmd.pose(self._follower.pose(), self._d0)
        sc.reset(q=self._q_ref(0))
        res = sc.set_probe_target(T0, max_iter=200)
        sc.reset(q=res.q)
        sc.set_probe_target(T0)
        for _ in range(3):
            sc.step_control_period()
        self._sense()
        info = self._info()
        info["target"] = self.target
        return info

    def _index(self) -> int:
        f = self._follower
        return max(min(int(np.searchsorted(f.cum, f.s, side="right")) - 1, len(f.cum) - 1), 0)

    def _line_at(self) -> bool:
        return bool(self._line[self._index()] >= 0)

    def _q_ref(self, i: int) -> NDArray[np.float64]:
        """The arm's reference configuration at path index ``i`` with this episode's base joints."""
        q = self._scan.q_at(i)
        q[:3] = self._qb
        return q

    def _sense(self) -> None:
        task: ForensicTask = self.task
        sc = task.scene
        self._reading = reading = ProbeReading.read(sc, self._sim.probe.n_lines)
        T_world_probe = sc.T_world_probe()
        T_body_probe = sc.T_body_world @ T_world_probe
        self._frame = fr = self._sim.render(T_body_probe, reading.coupling, force=reading.force, t=sc.time)
        if self.record_frames:
            self._frames.append(fr.bmode.copy())
            self._poses.append(T_world_probe @ task.T_probe_image)
        self._column_coupling = reading.coupling.reshape(N_COLUMN_BINS, -1).mean(axis=1)
        self._new = self._mark_coverage(T_body_probe)
        self._n_filled += self._new
        # the estimated target centroid (registered atlas) in the probe frame
        self._bearing = bearing(T_world_probe, self._plan.centroid)
        # MORUSS's P force law: on the lines it holds f_target (pressing until it feels the skin); on a lift it
        # only backs off a contact the lift runs into, and its offset returns to zero otherwise
        self._on_line = self._line_at()
        if self._on_line or reading.in_contact:
            inc = self._law.step(reading.force, self.dt, True)
            if not self._on_line:
                inc = min(inc, 0.0)
            self._law_depth = clip_scalar(self._law_depth + inc, -self.max_depth, self.max_depth)
        else:
            self._law_depth *= 0.8

    def _mark_coverage(self, T_body_probe: NDArray[np.float64]) -> int:
        """Mark the true target's voxels this frame images — visible (coupled, above the noise floor, unshadowed),
        and, for the scan's C_i (``final_fov_coverage``), inside the field of view of the coupled scanlines — in
        one compiled pass (:func:`~rus_gym.envs._coverage.mark_frame`); sets the frame's quality and visible
        share, returns how many visible voxels are new."""
        g = self._grid
        fr = self._frame
        task = self.task
        new, new_fov, seen, visible = mark_frame(
            fr.labels, g.lut, fr.visible, task.fov_lines, self._reading.coupling, T_body_probe @ task.T_probe_image,
            task.pixel, np.asarray(g.origin, np.float64), VOXEL, g.target, self._filled, self._filled_fov)
        self._n_fov += new_fov
        self._quality = seen / task.fov_pixels
        self._visible_fov = visible / task.fov_pixels
        return int(new)

    def _coverage_fraction(self) -> float:
        return float(self._n_filled / self._n_target)

    def _step_task(self, action: NDArray[np.float64], book: RewardBook) -> dict[str, Any]:
        residual = self.action_mode is ActionMode.RESIDUAL
        if self._on_line:
            self._cmd.apply(action, 0.0, -self._law_depth, residual)
        else:  # a lift: the plan's upright probe (its clearance was checked for it), back at the tilt rate limit
            self._cmd.return_upright(self._law_depth)
        self._follower.advance()
        sc = self.task.scene
        # seed the period's IK on the branch the planned configurations follow (a DLS step from wherever the arm
        # is could wander onto another branch and run into the elbow's reach limit); the servos still move from
        # the last period's target
        self._loop.run(sc, self._cmd.pose(self._follower.pose(), self._d0), ik_seed=self._q_ref(self._index()))
        path_end = self._follower.path_done()
        self._sense()
        w = self.w
        f = self._reading.force
        book.add("coverage", w["coverage"] * 100.0 * self._new / self._n_target)
        book.add("quality", w["quality"] * self._quality)
        e = (f - self.f_target) / self.f_target if self._on_line else 0.0
        book.add("force", -w["force"] * min(e * e, 4.0))
        book.add("action", -w["action"] * float(action @ action) / 3.0)
        book.add("abort", -w["abort"] if f > self.termination.force_abort else 0.0)
        self._history.append((f, self._coverage_fraction()))
        info = self._info()
        info["path_end"] = path_end
        return info

    def _end_info(self) -> dict[str, Any]:
        return {"final_coverage": self._coverage_fraction(), "final_fov_coverage": self._n_fov / self._n_target,
                "esf": float(self._plan.esf),
                "atlas_assd": float(self._plan.assd), "reachable_path": self._reach_share}

    def _info(self) -> dict[str, Any]:
        f = self._reading.force
        return {
            "coverage": self._coverage_fraction(),
            "new_target_voxels": float(self._new),
            "image_quality": self._quality,
            "visible_fov": self._visible_fov,
            "force": f,
            "force_error": (f - self.f_target) if self._on_line else 0.0,
            "tilt_in": self._cmd.tilt_in,
            "tilt_out": self._cmd.tilt_out,
            "depth_offset": self._cmd.depth,
            "progress": self._follower.progress(),
            "on_line": float(self._on_line),
            "in_contact": self._reading.in_contact,
            "base_error": self._base_offset,
            "probe_position": self.task.scene.T_world_probe()[:3, 3].copy(),
        }

    def _observe(self) -> Any:
        return self._compose_observation(self._frame.bmode, lambda: FEATURES.vector(self))

    # --- for reports and users --------------------------------------------------------------------------
    @property
    def base_pose(self) -> NDArray[np.float64]:
        """The base's true world pose (x, y, yaw) this episode."""
        return self._base_pose.copy()

    @property
    def goal_pose(self) -> NDArray[np.float64]:
        """The base pose the navigator drove to (b* or the fixed base), world (x, y, yaw)."""
        return self._goal_pose.copy()

    def tracked_frames(self) -> Any:
        """The episode's B-scans with the world poses of their image planes (``record_frames=True``), for
        :mod:`rus_gym.pipeline.reconstruct` and :mod:`rus_gym.pipeline.forensic_metrics`."""
        from rus_gym.pipeline.reconstruct import TrackedFrames

        if self.task is None:
            raise RuntimeError("tracked_frames() called before reset()")
        if not self.record_frames:
            raise RuntimeError("tracked_frames() needs ForensicEnv(record_frames=True)")
        px = self.task.pixel
        return TrackedFrames(np.stack(self._frames), np.stack(self._poses), (px, px))

    def reachable_coverage(self, base_pose: ArrayLike | None = None) -> float:
        """The paper's reachable target coverage ``C_i(b)`` of this episode's target on this subject (its Table 3):
        the share of the true target inside the US windows the arm reaches from ``base_pose`` (world x, y, yaw;
        default the pose the base was sent to, b* or the fixed base, without the navigation error). The scan's
        own coverage is ``info["final_fov_coverage"]``."""
        if self.task is None:
            raise RuntimeError("reachable_coverage() called before reset()")
        b = self._goal_pose if base_pose is None else np.asarray(base_pose, np.float64)
        return self.task.reachable_coverage(self.target, b)

    def body_surface_points(self, step: int = 4) -> NDArray[np.float64]:
        """World points (N×3) of the subject's skin around the scan path (for reports' 3D path plots)."""
        if self.task is None:
            raise RuntimeError("body_surface_points() called before reset()")
        return self._surface_points_around(self._plan.poses[:, :3, 3], 0.04, step)

    def _render_frame(self) -> NDArray[np.uint8]:
        hist = np.array(self._history).reshape(-1, 2)
        scene_img = self.task.scene.render_rgb(320, 240, path=self._plan.poses[:, :3, 3])
        traces = [Trace(hist[:, 0], 0.0, 6.0, 90, 84, (200, 40, 40)),
                  Trace(hist[:, 1], 0.0, 1.0, 90, 84, (40, 160, 40))]
        labels = [Label(f"F {self._reading.force:4.1f} N", 4, (200, 40, 40)),
                  Label(f"cover {100 * self._coverage_fraction():4.1f} %", 90, (40, 160, 40)),
                  Label(self.target, 200, (0, 0, 0))]
        return composite_frame(self._frame.bmode, scene_img, traces, labels)
