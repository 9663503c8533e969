"""RusCardiac-v0 — autonomous cardiac ultrasound scanning after Tang et al. 2024 (000_53a12383734bd41e.txt).

## Description
A UR5 with a phased-array probe scans the left chest of a virtual subject lying supine on a couch. At reset
the paper's scripted pipeline runs on the subject (camera pose adjustment on the shoulder and hip keypoints,
point-cloud chain, ROI G1–G4, slice + NURBS paths, probe poses from the surface normals; section 2.2–2.3),
cached per subject. During the episode the probe advances along the planned path at ``scan_speed``; the
paper's admittance law (Eq. 11–13) keeps the contact force and its image steering control (ISC, Eq. 14–16,
Table 1) corrects the in-plane tilt, merged by the coordination rule of section 2.4.3. The agent acts on the
probe's tilt and depth — on top of the paper's law (``action_mode="residual"``) or instead of it
(``"absolute"``; the force safety rule stays in force either way).

## Action Space
``Box(-1, 1, (3,), float32)``, scaled inside the env:

| index | meaning | min | max | unit |
|---|---|---|---|---|
| 0 | in-plane tilt increment (about probe y, the ISC axis of Eq. 16) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 1 | out-of-plane tilt increment (about probe x, along the array) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 2 | depth offset along the beam (positive presses into the skin) | −max_depth_mm | +max_depth_mm | mm |

The accumulated tilts are limited to ±``max_tilt_deg`` (15°: at F_ref = 5 N the 1.5 N/mm tissue is indented
3.3 mm, and tilting the 20 mm phased face about its centre by more than ~19° lifts an edge off the skin, which
darkens that side of the sector — a runaway the ISC would chase). In residual mode the ISC's steering increment
(clipped to the same per-step limit) is added to index 0 and the admittance compensation Δz to index 2.

## Observation Space
``obs_mode="image"``: ``Box(0, 255, (1, 128, 128), uint8)`` — the scan-converted B-mode frame.
``obs_mode="features"``: ``Box(FEATURE_LOW, FEATURE_HIGH, (97,), float32)``, declared once in :data:`FEATURES`
(names :data:`FEATURE_NAMES`):
the 24 sub-region means μ_j and μ0 of Tang's annulus Ω (Eq. 14, grey values in [0, 1]); the probe's
force/torque in its own frame (N/10, N·m); the accumulated in-plane and out-of-plane tilts and the depth
offset (each divided by its limit); path progress in [0, 1]; the paper's law for this step — the ISC
steering increment and the admittance Δz, both expressed in action units — and the force error
(F − F_ref)/F_ref; then a short memory, so that a memoryless policy can tell which way a tilt moved the
image: the change of μ0 over the last step and over the last 5 steps, the change of both tilts over the
last 5 steps (in units of ``max_tilt``; both changes restart at each path) and the previous action
(zeros after reset); last a coarse picture of the frame, the mean grey of a 6 × 8 polar grid over the sector
(:data:`GRID_RINGS`), so that a policy on features can tell where the dark blood pools lie; and the bearing
(unit vector in the probe frame) and distance (/ 0.2 m) of the plan's heart prior (:func:`heart_prior`: the
planned positions' centroid plus a mean offset fitted on training subjects — what the pipeline knows, not the
subject's true heart), so that a policy can tell which way to steer.
``obs_mode="dict"``: ``{"image": …, "features": …}``.

## Rewards
Per step ``r = Σ_k r_k``, each term in ``info["reward_<k>"]``:

* ``quality = w_quality · q`` — the env's image quality ``q = A · (1 + c)/2`` (``info["image_quality"]``): the
  visible heart area ``A`` as a fraction of the sector (``info["heart_area"]``: heart pixels of the true label
  image that are imaged, not shadowed and coupled — :attr:`rus_gym.ultrasound.simulator.Frame.visible`) weighted
  by how centred the heart is (``c`` below). It rises when more of the heart is seen and when it moves to the
  sector's centre. Tang's mean grey value μ0 in Ω (Eq. 14, Fig. 13B) stays in ``info["mu0"]`` as the paper's
  measure, but it is not the reward: blood pools darken Ω, so μ0 rewards bright tissue rather than the heart;
* ``mu0 = w_mu0 · μ0`` — the paper's measure as an optional term (default weight 0);
* ``visibility = w_visibility · v`` — fraction of the heart's imaged cross-section that is seen unshadowed;
* ``centring = w_centring · v · (1 − |θ_c| / θ_half)`` — heart centroid angle θ_c in the sector;
* ``force = −w_force · ((F − F_ref)/F_ref)²``;
* ``action = −w_action · ‖a‖²/3`` and ``jerk = −w_jerk · ‖a_t − 2a_{t−1} + a_{t−2}‖²/3``.

## Starting State
The probe starts at the first pose of a planned path (``paths="one"``: a path drawn with the env's
``np_random``; ``"all"``: all eight in boustrophedon order), in contact, tilts and depth offset zero.

## Episode End
Termination: contact force above ``force_abort`` (15 N, ARUS's abort level) or contact lost for longer
than ``contact_loss_s`` (0.5 s). Truncation: the end of the path(s) (and the registered
``max_episode_steps``).

## Arguments
``subjects`` (``"train" | "val" | "test" | [ids]``), ``obs_mode``, ``action_mode``, ``paths``, ``roi``
(``"parasternal"``, Tang's ROI construction on the left parasternal windows, or ``"tang2024"``, the paper's
exact ratios; :data:`rus_gym.pipeline.roi.ROI_PRESETS`), ``scan_speed``
(m/s, default 0.01), ``f_ref`` (N, 5), ``max_tilt_step_deg`` (2), ``max_tilt_deg`` (15), ``max_depth_mm``
(5), ``isc_gain`` (K of Eq. 15, 0.5: the paper gives no value; half of each correction per step keeps the
iterative law from overshooting on speckle-driven jumps of a − b), ``harmonic`` (True: the probe images in
tissue harmonic mode, the adult-echo default; False: the fundamental; :func:`rus_gym.ultrasound.phased_probe`),
reward weights ``w_quality, w_mu0, w_visibility, w_centring, w_force, w_action, w_jerk``, ``render_mode``,
``task_cache_size`` (subjects whose scene, simulator and plan are kept in memory per process, 8; about 110 MB
each). Fixed choices: tissue damping ratio 0.1, admittance M_d = 1 kg, B_d = 250 N·s/m, K_d = 100 N/m (see the
code comments for why), ISC dead band |a − b| ≤ 1.

## Signals and baselines
``CardiacEnv.signals`` declares the ``info`` scalars (unit, which way is better), ``CardiacEnv.key_metrics`` the
episode metrics an evaluation report opens with, ``CardiacEnv.baselines`` the paper's system and its ablations
(``policies.baselines`` builds them from these declarations).

## Version History
* v0: initial release.
* v0, revised with issue #14 (the id kept while the suite is pre-1.0): heart and lungs from adult anatomy, the
  ``parasternal`` ROI by default, visibility after TGC, echo appearance, the heart-area image quality and a
  93-entry ``features`` vector (the 6 × 8 sector grid). Agents trained before it do not load on it (their
  observation has 45 entries); the shipped agent was retrained.
* v0, revised again (issue #14 item 6): the ``features`` gained the plan's heart prior (bearing and distance,
  97 entries); agents on the 93-entry vector do not load on it, and the shipped agent was retrained.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.tissues import label
from rus_gym.control.coordination import coordinate
from rus_gym.control.isc import MU0_GATE
from rus_gym.envs.base import RANDOM_BASELINE, ActionMode, Baseline, Metric, ObsMode, RewardBook, RusEnv, Signal
from rus_gym.envs.features import Feature, FeatureTable
from rus_gym.envs.render import Label, Trace, composite_frame
from rus_gym.envs.scan import PathFollower, ProbeCommand, bearing, place_probe
from rus_gym.envs.sensing import ProbeReading
from rus_gym.errors import check_bool, check_choice
from rus_gym.geometry import apply, invert

N_REGIONS = 24
GRID_RINGS = ((0.01, 0.035), (0.035, 0.06), (0.06, 0.085), (0.085, 0.11), (0.11, 0.135), (0.135, 0.16))
"""Range bands (m) of the coarse sector grid of the ``features`` observation, each split into :data:`GRID_SECTORS`
angular cells: a 6 × 8 picture of the B-mode (grey means), from which a policy can tell where the dark blood
pools and the bright pericardium lie — the image, not the ground truth."""
GRID_SECTORS = 8
TISSUE_DAMPING_RATIO = 0.1
HISTORY = 5
"""Steps over which the ``*_change_5`` features are taken (1/6 s at 30 Hz)."""


def _memory_change(e: CardiacEnv, k: int, scale: float = 1.0) -> float:
    """Change of entry ``k`` of the (μ0, tilt_in, tilt_out) memory over the kept frames, / ``scale``."""
    mem = e._memory
    return (mem[-1][k] - mem[0][k]) / scale if scale != 1.0 else mem[-1][k] - mem[0][k]


# Bounds (values are clipped into them): grey means in [0, 1]; force / 10 N and torque (N·m) in ±10; tilts,
# depth and the law's commands in action units (±1); progress in [0, 1]; force error (F − F_ref)/F_ref in
# [−1, 20]; changes of μ0 in ±1, of the tilts (action units) in ±2; the previous action in ±1.
FEATURES = FeatureTable([
    Feature("mu", 0.0, 1.0, lambda e: e._mu, "sub-region mean grey μ_j of Tang's annulus Ω (Eq. 14)", size=N_REGIONS),
    Feature("mu0", 0.0, 1.0, lambda e: e._mu0, "mean grey μ0 of Ω (Eq. 14)"),
    Feature("force_x", -10.0, 10.0, lambda e: e._reading.wrench[0] / 10.0, "F/T force x, probe frame, N/10"),
    Feature("force_y", -10.0, 10.0, lambda e: e._reading.wrench[1] / 10.0, "F/T force y, N/10"),
    Feature("force_z", -10.0, 10.0, lambda e: e._reading.wrench[2] / 10.0, "F/T force z, N/10"),
    Feature("torque_x", -10.0, 10.0, lambda e: e._reading.wrench[3], "F/T torque x about the face centre, N·m"),
    Feature("torque_y", -10.0, 10.0, lambda e: e._reading.wrench[4], "F/T torque y, N·m"),
    Feature("torque_z", -10.0, 10.0, lambda e: e._reading.wrench[5], "F/T torque z, N·m"),
    Feature("tilt_inplane", -1.0, 1.0, lambda e: e._cmd.tilt_in / e.max_tilt, "in-plane tilt / max_tilt"),
    Feature("tilt_outplane", -1.0, 1.0, lambda e: e._cmd.tilt_out / e.max_tilt, "out-of-plane tilt / max_tilt"),
    Feature("depth_offset", -1.0, 1.0, lambda e: e._cmd.depth / e.max_depth, "depth offset / max_depth"),
    Feature("progress", 0.0, 1.0, lambda e: e._follower.progress(), "fraction of the episode's paths scanned"),
    Feature("law_steer", -1.0, 1.0, lambda e: e._law.delta_phi / e.max_tilt_step,
            "the paper's steering increment for this step (ISC after 2.4.3), action units"),
    Feature("law_depth", -1.0, 1.0, lambda e: -e._law.delta_z / e.max_depth,
            "the admittance compensation for this step (Eq. 12), action units"),
    Feature("force_error", -1.0, 20.0, lambda e: (e._reading.force - e.f_ref) / e.f_ref, "(F − F_ref) / F_ref"),
    Feature("mu0_change_1", -1.0, 1.0,
            lambda e: e._memory[-1][0] - e._memory[-2][0] if len(e._memory) > 1 else 0.0, "μ0 change, last step"),
    Feature("mu0_change_5", -1.0, 1.0, lambda e: _memory_change(e, 0), "μ0 change over the last 5 steps"),
    Feature("tilt_inplane_change_5", -2.0, 2.0, lambda e: _memory_change(e, 1, e.max_tilt),
            "in-plane tilt change over the last 5 steps / max_tilt (restarts at each path)"),
    Feature("tilt_outplane_change_5", -2.0, 2.0, lambda e: _memory_change(e, 2, e.max_tilt),
            "out-of-plane tilt change over the last 5 steps / max_tilt (restarts at each path)"),
    Feature("prev_action", -1.0, 1.0, lambda e: e._prev_actions[1], "the previous action (zeros after reset)",
            size=3),
    Feature("grid", 0.0, 1.0, lambda e: e._grid, "mean grey of a 6 × 8 polar grid over the sector (range bands "
            "1–16 cm, near to far; angular cells −θ to +θ)", size=len(GRID_RINGS) * GRID_SECTORS),
    Feature("heart_prior_bearing", -1.0, 1.0, lambda e: e._bearing[:3],
            "unit vector to the plan's heart prior (:func:`heart_prior`, not the ground truth), probe frame", size=3),
    Feature("heart_prior_distance", 0.0, 5.0, lambda e: e._bearing[3], "distance to the heart prior / 0.2 m"),
])
"""The ``features`` observation, declared once: names, bounds and how each entry is computed."""
FEATURE_NAMES: tuple[str, ...] = FEATURES.names
"""Names of the ``features`` observation entries, in order (see the module docstring)."""
FEATURE_INDEX = FEATURES.index
FEATURE_LOW = FEATURES.low
FEATURE_HIGH = FEATURES.high


HEART_PRIOR_OFFSET: Mapping[str, tuple[float, float, float]] = {
    "parasternal": (-0.0115, 0.0259, -0.0549),  # train 0–95: sd 8.1, 14.8, 11.7 mm; 19.0 mm from the heart on average
    "tang2024": (-0.0114, 0.0939, -0.0543),  # train 0–19: sd 10.1, 23.6, 13.6 mm; 27.1 mm on average
}
"""Per ROI preset, the mean offset (body frame, m) from the centroid of the planned probe positions to the heart's
centre (``landmarks["heart"]``) over training subjects:
``python -m eval.cardiac_views --heart-prior --subjects 0-95 [--roi tang2024 --subjects 0-19]``. Only training
subjects enter it, so on val, test and ood subjects it is a prior, not the answer."""


def plan_centroid(paths: Sequence[NDArray[np.float64]], T_body_world: NDArray[np.float64]) -> NDArray[np.float64]:
    """Centroid of all planned probe positions (``paths``: N×4×4 ``T_world_probe`` each) in the body frame."""
    return apply(T_body_world, np.concatenate([np.asarray(p)[:, :3, 3] for p in paths]).mean(axis=0))


def heart_prior(paths: Sequence[NDArray[np.float64]], T_body_world: NDArray[np.float64],
                roi: str) -> NDArray[np.float64]:
    """Where the plan expects the heart (world frame): the planned probe positions' centroid plus the ``train``
    split's mean offset for the ROI preset (:data:`HEART_PRIOR_OFFSET`). It uses only what the pipeline has —
    the plan from the camera and keypoints — like the forensic env's registered atlas: a policy on ``features``
    learns where to steer from it without seeing the subject's true anatomy."""
    c_body = plan_centroid(paths, T_body_world) + np.asarray(HEART_PRIOR_OFFSET[roi])
    return apply(invert(T_body_world), c_body)


class SectorGrid:
    """Disjoint rings of :class:`~rus_gym.ultrasound.metrics.ObservationRegion` read as one index map: the
    cell means of all rings, ring by ring, from one ``np.bincount`` per frame (the same sums as each ring's
    ``means``)."""

    def __init__(self, rings: Sequence[Any]):
        offsets = np.cumsum([0, *(r.m for r in rings[:-1])])
        self._sel = np.concatenate([r._sel for r in rings])
        self._idx = np.concatenate([r._sel_idx + o for r, o in zip(rings, offsets, strict=True)])
        self._counts = np.concatenate([r.counts for r in rings])
        self.size = int(self._counts.size)

    def means(self, image: NDArray[np.uint8]) -> NDArray[np.float64]:
        """Mean grey per cell in [0, 1] (uint8 image)."""
        sums = np.bincount(self._idx, weights=image.ravel()[self._sel], minlength=self.size)
        return np.asarray(sums / self._counts * (1.0 / 255.0))


@dataclass
class CardiacTask:
    """Everything built once per subject: its scene, simulator, ISC window and the plan (the subject itself
    is not kept: its volumes live on in the simulator, and its lazily built windows do not pickle)."""

    subject_id: int
    scene: Any
    sim: Any
    isc: Any
    paths: list[NDArray[np.float64]]  # each (N, 4, 4) T_world_probe along the path, equal arc length
    heart_labels: NDArray[np.uint8]
    grid: Any  # the coarse sector grid (GRID_RINGS × GRID_SECTORS cells) as one ObservationRegion-like index map
    heart_prior: NDArray[np.float64]  # (3,) world: where the plan expects the heart (:func:`heart_prior`)
    heart_lut: NDArray[np.bool_] = field(init=False, repr=False)  # (256,) True at the heart's labels
    apex_px: tuple[float, float] = field(init=False)  # the probe's image apex (constant, costly per step)
    sector_px: int = field(init=False)  # pixels of the field of view (the heart area's denominator)

    def __post_init__(self) -> None:
        from rus_gym.ultrasound.metrics import target_lut

        self.heart_lut = target_lut(self.heart_labels)
        self.apex_px = self.sim.probe.apex_px
        self.sector_px = int(np.count_nonzero(self.sim.fov))


class CardiacEnv(RusEnv):
    """RusCardiac-v0; see the module docstring for the full specification."""

    signals: ClassVar[tuple[Signal, ...]] = (
        Signal("mu0", "", "higher", "Tang's mean grey value μ0 in Ω (Eq. 14; Fig. 13B)"),
        Signal("image_quality", "", "higher", "the env's image quality: visible heart area × (1 + centring)/2"),
        Signal("heart_area", "", "higher", "visible heart area as a fraction of the sector"),
        Signal("at_tilt_limit", "", "lower", "1 when either accumulated tilt is within 5 % of its limit"),
        Signal("target_visibility", "", "higher", "share of the heart's imaged cross-section seen unshadowed"),
        Signal("target_angle", "rad", None, "heart centroid angle in the sector"),
        Signal("steering_angle", "rad", None, "the ISC's desired steering angle Φ (Eq. 15)"),
        Signal("force", "N", None, "contact force along the beam"),
        Signal("force_error", "N", None, "F − F_ref"),
        Signal("tilt_inplane", "rad", None, "accumulated in-plane tilt"),
        Signal("tilt_outplane", "rad", None, "accumulated out-of-plane tilt"),
        Signal("depth_offset", "m", None, "depth offset along the beam (positive presses)"),
        Signal("progress", "", None, "fraction of the episode's paths scanned"),
        Signal("isc_active", "", None, "whether the ISC acted (μ0 above its gate)"),
        Signal("in_contact", "", None, "probe in contact with the skin"),
    )
    key_metrics: ClassVar[tuple[Metric, ...]] = (
        Metric("mean_heart_area", "visible heart area", "", "higher",
               "heart imaged unshadowed, as a fraction of the sector (the success measure)"),
        Metric("mean_target_visibility", "heart visibility", "", "higher",
               "share of the heart's imaged cross-section seen unshadowed"),
        Metric("mean_mu0", "μ0", "", "higher", "Tang's image-quality measure (Eq. 14)"),
        Metric("force_rmse", "force RMSE", "N", "lower", "RMS of F − F_ref"),
        Metric("mean_at_tilt_limit", "at tilt limit", "", "lower", "share of steps with a tilt at its limit"),
    )
    baselines: ClassVar[tuple[Baseline, ...]] = (
        Baseline("isc_admittance", "the paper's system: ISC + admittance (2.4.3)", ("law_steer", "law_depth")),
        Baseline("admittance", "ISC off: admittance force control only", ("law_depth",)),
        Baseline("none", "the visual plan alone: no ISC, no admittance", ()),
        RANDOM_BASELINE,
    )
    law_components: ClassVar[Mapping[str, int]] = {"law_steer": 0, "law_depth": 2}
    features: ClassVar[FeatureTable] = FEATURES

    def __init__(
        self,
        *,
        subjects: str | int | Sequence[int] = "train",
        obs_mode: str | ObsMode = ObsMode.DICT,
        action_mode: str | ActionMode = ActionMode.RESIDUAL,
        paths: str = "one",
        roi: str = "parasternal",
        scan_speed: float = 0.01,
        f_ref: float = 5.0,
        max_tilt_step_deg: float = 2.0,
        max_tilt_deg: float = 15.0,
        max_depth_mm: float = 5.0,
        isc_gain: float = 0.5,
        harmonic: bool = True,
        w_quality: float = 1.0,
        w_mu0: float = 0.0,
        w_visibility: float = 0.5,
        w_centring: float = 0.25,
        w_force: float = 0.25,
        w_action: float = 0.01,
        w_jerk: float = 0.01,
        render_mode: str | None = None,
        force_abort: float = 15.0,
        contact_loss_s: float = 0.5,
        task_cache_size: int = 8,
    ):
        super().__init__(subjects=subjects, obs_mode=obs_mode, action_mode=action_mode,
                         render_mode=render_mode, force_abort=force_abort, contact_loss_s=contact_loss_s,
                         task_cache_size=task_cache_size)
        self.paths_mode = check_choice("paths", paths, ["one", "all"])
        from rus_gym.pipeline.roi import ROI_PRESETS

        self.roi = check_choice("roi", roi, list(ROI_PRESETS))
        self._positive(scan_speed=scan_speed, f_ref=f_ref)
        self.w = self._weights(w_quality=w_quality, w_mu0=w_mu0, w_visibility=w_visibility, w_centring=w_centring,
                               w_force=w_force, w_action=w_action, w_jerk=w_jerk)
        if not (np.isfinite(isc_gain) and isc_gain >= 0):
            raise ValueError(f"isc_gain={isc_gain!r}; allowed: a finite gain >= 0 (K of Tang Eq. 15)")
        self.isc_gain = float(isc_gain)
        self.harmonic = check_bool("harmonic", harmonic)
        self.scan_speed = float(scan_speed)
        self.f_ref = float(f_ref)
        self._setup_probe_scan(max_tilt_step_deg, max_tilt_deg, max_depth_mm, FEATURES.space())

    # ------------------------------------------------------------------------------------------------------
    # per-subject task
    def _build_task(self, subject_id: int) -> CardiacTask:
        from rus_gym.anatomy import make_subject
        from rus_gym.anatomy.imported import subject_seed
        from rus_gym.envs.plans.tang import cached_probe_paths
        from rus_gym.ultrasound import Simulator, phased_probe
        from rus_gym.ultrasound.metrics import ObservationRegion
        from rus_gym.world import build_scene

        subject = make_subject(subject_id)
        # Tissue damping ζ = 0.1 (of the arm's apparent mass at the probe): with ζ = 1 the contact behaves like
        # ~500 N·s/m of viscosity, so a 2° steering step of the ISC alone swings the force by ±10 N; soft tissue
        # under a probe is far less viscous.
        scene = build_scene(subject.heightmap, robot="ur5", probe="phased", camera="eye_in_hand",
                            keypoints=subject.keypoints, tissue_damping_ratio=TISSUE_DAMPING_RATIO)
        probe = phased_probe(out_size=128, harmonic=self.harmonic)
        sim = Simulator(subject.volumes_for("cardiac"), probe, seed=subject_seed(subject_id))
        # Ω between the skin-fat layer and the poor deep field (Tang 2.4.2): 4–12 cm of the 16 cm sector
        region = ObservationRegion.for_probe(probe, r_min=0.04, r_max=0.12, m=N_REGIONS, margin=np.deg2rad(2.0))
        # the planning stage's sensor noise is a property of the subject's session, not of the episode
        paths = cached_probe_paths(subject_id, scene, self.roi)
        heart = np.array([label("myocardium"), label("blood")], dtype=np.uint8)
        grid = SectorGrid([ObservationRegion.for_probe(probe, r0, r1, m=GRID_SECTORS) for r0, r1 in GRID_RINGS])
        return CardiacTask(subject_id=subject_id, scene=scene, sim=sim, isc=region, paths=paths, heart_labels=heart,
                           grid=grid, heart_prior=heart_prior(paths, scene.T_body_world, self.roi))

    # ------------------------------------------------------------------------------------------------------
    # episode
    def _start_path(self) -> None:
        """Start the follower's current path: the probe placed on its first pose at the nominal indentation
        F_ref / k (Tang 2.4.3: admittance fixes the compensated position at the initial point), at rest."""
        self._cmd.reset()
        self._memory: list[tuple[float, float, float]] = []  # (μ0, tilt_in, tilt_out) of the last frames
        self._adm.reset()
        place_probe(self.task.scene, self._cmd.pose(self._follower.pose(), self._d0))

    def _reset_task(self, options: dict[str, Any]) -> dict[str, Any]:
        from rus_gym.control.admittance import AdmittanceController

        task: CardiacTask = self.task
        # B_d is set for the loop the robot closes here: targets at 30 Hz, interpolated over the period, plus
        # the joint servos' lag — about 60 ms of delay. With the tissue's ~1.5 N/mm the force loop crosses over
        # near k_tissue / B_d ≈ 6 rad/s, where that delay costs ~20° of phase (a 200 Hz-tuned B_d = 60 N·s/m
        # would cross over at ~25 rad/s and oscillate); breathing (0.25 Hz) is still attenuated ~4×.
        self._adm = AdmittanceController(m_d=1.0, b_d=250.0, k_d=100.0, f_ref=self.f_ref,
                                         max_offset=self.max_depth)
        self._d0 = self.f_ref / task.scene.tissue_stiffness
        # receiver noise of the simulator comes from the episode's generator (reset(seed) → the same frames)
        task.sim.rng = np.random.default_rng(int(self.np_random.integers(2**63 - 1)))
        order = list(range(len(task.paths)))
        if self.paths_mode == "one":
            order = [int(self.np_random.integers(len(order)))]
        self._follower = PathFollower(task.paths, self.scan_speed, self.dt)
        self._cmd = ProbeCommand(self.max_tilt_step, self.max_tilt, self.max_depth)
        self._follower.begin(order)
        self._prev_actions = np.zeros((2, 3))
        self._history: list[tuple[float, float, float]] = []
        self._start_path()
        self._sense()
        return self._info()

    def _sense(self) -> None:
        """Read the probe, render the frame at its actual pose, run the paper's laws on it."""
        from rus_gym.control.isc import invalid_edge_counts, steering_angle
        from rus_gym.ultrasound.metrics import target_view

        task: CardiacTask = self.task
        sc = task.scene
        self._reading = reading = ProbeReading.read(sc, task.sim.probe.n_lines)
        T_world_probe = sc.T_world_probe()
        T_body_probe = sc.T_body_world @ T_world_probe
        self._frame = task.sim.render(T_body_probe, reading.coupling, force=reading.force, t=sc.time)
        # the plan's heart prior in the probe frame (where to steer; not the ground truth)
        self._bearing = bearing(T_world_probe, task.heart_prior)
        mu, mu0 = task.isc.means(self._frame.bmode)
        self._mu, self._mu0 = mu, mu0
        self._grid = task.grid.means(self._frame.bmode)
        # how the frame shows the heart (ground-truth labels; for the reward and info, never the observation)
        view = target_view(self._frame.labels, self._frame.visible, task.heart_lut, task.apex_px,
                           task.sim.probe.sector / 2)
        self._visibility = view.visibility
        self._centring = view.centring
        self._theta_c = view.angle if view.area_px else 0.0
        self._heart_area = view.visible_px / task.sector_px
        self._quality = self._heart_area * 0.5 * (1.0 + view.centring)
        self._memory.append((float(mu0), self._cmd.tilt_in, self._cmd.tilt_out))
        del self._memory[: -(HISTORY + 1)]
        active = mu0 > MU0_GATE
        if active:
            a, b = invalid_edge_counts(mu, mu0)
            self._phi = steering_angle(a, b, task.isc.alpha, self.isc_gain)
        else:
            self._phi = 0.0
        self._isc_active = bool(active)
        # the paper's law for the next step (2.4.3): force first, image second
        # |a − b| <= 1 (one sub-region of imbalance, |Φ| <= α/2) counts as "image at standard": speckle alone
        # flips a single border sub-region between frames, and steering on it would only dither.
        self._law = coordinate(reading.force, self._adm.delta_z, self._phi, self._isc_active,
                               max_steer_step=self.max_tilt_step, phi_tolerance=0.5 * task.isc.alpha + 1e-9)

    def _step_task(self, action: NDArray[np.float64], book: RewardBook) -> dict[str, Any]:
        task: CardiacTask = self.task
        law = self._law
        self._cmd.apply(action, law.delta_phi, law.delta_z, self.action_mode is ActionMode.RESIDUAL)
        self._follower.advance()
        # robot target at 30 Hz interpolated over the period; the admittance filter integrates each ~200 Hz
        # force sample
        self._loop.run(task.scene, self._cmd.pose(self._follower.pose(), self._d0), self._adm.step)
        path_end = False
        if self._follower.path_done():
            if self._follower.next_path():
                self._start_path()
            else:
                path_end = True
        self._sense()
        # reward terms
        vis = self._visibility
        f_err = (self._reading.force - self.f_ref) / self.f_ref
        a2 = self._prev_actions
        jerk = action - 2 * a2[1] + a2[0]
        self._prev_actions = np.stack([a2[1], action])
        w = self.w
        book.add("quality", w["quality"] * self._quality)
        book.add("mu0", w["mu0"] * self._mu0)
        book.add("visibility", w["visibility"] * vis)
        book.add("centring", w["centring"] * vis * self._centring)
        book.add("force", -w["force"] * f_err**2)
        book.add("action", -w["action"] * float(action @ action) / 3.0)
        book.add("jerk", -w["jerk"] * float(jerk @ jerk) / 3.0)
        self._history.append((self._reading.force, self._cmd.tilt_in, self._mu0))
        info = self._info()
        info["path_end"] = path_end
        return info

    def _info(self) -> dict[str, Any]:
        T = self.task.scene.T_world_probe()
        force = self._reading.force
        info: dict[str, Any] = {
            "mu0": self._mu0,
            "steering_angle": self._phi,
            "isc_active": self._isc_active,
            "force": force,
            "force_error": force - self.f_ref,
            "in_contact": self._reading.in_contact,
            "tilt_inplane": self._cmd.tilt_in,
            "tilt_outplane": self._cmd.tilt_out,
            "depth_offset": self._cmd.depth,
            "progress": self._follower.progress(),
            "path_index": self._follower.index,
            "probe_position": T[:3, 3].copy(),
            "coordination": self._law.mode.value,
        }
        info["image_quality"] = self._quality
        info["heart_area"] = self._heart_area
        info["target_visibility"] = self._visibility
        info["target_angle"] = self._theta_c
        lim = 0.95 * self.max_tilt
        info["at_tilt_limit"] = float(abs(self._cmd.tilt_in) >= lim or abs(self._cmd.tilt_out) >= lim)
        return info

    def _observe(self) -> Any:
        return self._compose_observation(self._frame.bmode, lambda: FEATURES.vector(self))

    def body_surface_points(self, step: int = 4) -> NDArray[np.float64]:
        """World points (N×3) of the subject's skin around the scan path(s) (for reports' 3D path plots)."""
        if self.task is None:
            raise RuntimeError("body_surface_points() called before reset()")
        return self._surface_points_around(np.concatenate([P[:, :3, 3] for P in self.task.paths]), 0.06, step)

    # ------------------------------------------------------------------------------------------------------
    # pictures
    def _render_frame(self) -> NDArray[np.uint8]:
        """B-mode frame (left), scene view with the path (right), force and in-plane tilt strip (bottom)."""
        hist = np.array(self._history).reshape(-1, 3)
        scene_img = self.task.scene.render_rgb(320, 240, path=self._follower.path[:, :3, 3])
        traces = [Trace(hist[:, 0], 0.0, 2 * self.f_ref, 90, 84, (200, 40, 40)),
                  Trace(hist[:, 1], -self.max_tilt, self.max_tilt, 90, 84, (40, 90, 200))]
        labels = [Label(f"F {self._reading.force:4.1f} N", 4, (200, 40, 40)),
                  Label(f"tilt {np.rad2deg(self._cmd.tilt_in):+5.1f} deg", 90, (40, 90, 200)),
                  Label(f"mu0 {self._mu0:.3f}", 210, (0, 0, 0))]
        return composite_frame(self._frame.bmode, scene_img, traces, labels)
