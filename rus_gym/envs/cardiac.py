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
``obs_mode="features"``: ``Box(FEATURE_LOW, FEATURE_HIGH, (45,), float32)``, entries named by :data:`FEATURE_NAMES`:
the 24 sub-region means μ_j and μ0 of Tang's annulus Ω (Eq. 14, grey values in [0, 1]); the probe's
force/torque in its own frame (N/10, N·m); the accumulated in-plane and out-of-plane tilts and the depth
offset (each divided by its limit); path progress in [0, 1]; the paper's law for this step — the ISC
steering increment and the admittance Δz, both expressed in action units — and the force error
(F − F_ref)/F_ref; then a short memory, so that a memoryless policy can tell which way a tilt moved the
image: the change of μ0 over the last step and over the last 5 steps, the change of both tilts over the
last 5 steps (in units of ``max_tilt``; both changes restart at each path) and the previous action
(zeros after reset).
``obs_mode="dict"``: ``{"image": …, "features": …}``.

## Rewards
Per step ``r = Σ_k r_k``, each term in ``info["reward_<k>"]``:

* ``quality = w_quality · μ0`` — Tang's mean grey value in Ω (the quantity of Fig. 13B);
* ``visibility = w_visibility · v`` — fraction of the heart's true cross-section in the frame that is imaged
  and not shadowed (from the ground-truth label image);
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
``subjects`` (``"train" | "val" | "test" | [ids]``), ``obs_mode``, ``action_mode``, ``paths``, ``scan_speed``
(m/s, default 0.01), ``f_ref`` (N, 5), ``max_tilt_step_deg`` (2), ``max_tilt_deg`` (15), ``max_depth_mm``
(5), ``isc_gain`` (K of Eq. 15, 0.5: the paper gives no value; half of each correction per step keeps the
iterative law from overshooting on speckle-driven jumps of a − b), reward weights ``w_quality, w_visibility,
w_centring, w_force, w_action, w_jerk``, ``render_mode``, ``task_cache_size`` (subjects whose scene,
simulator and plan are kept in memory per process, 8; about 110 MB each). Fixed choices: tissue damping
ratio 0.1, admittance M_d = 1 kg, B_d = 250 N·s/m, K_d = 100 N/m (see the code comments for why), ISC dead
band |a − b| ≤ 1.

## Version History
* v0: initial release.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.tissues import label
from rus_gym.control.coordination import coordinate
from rus_gym.control.isc import MU0_GATE
from rus_gym.envs.base import CONTROL_HZ, ActionMode, ObsMode, RewardBook, RusEnv
from rus_gym.errors import check_choice
from rus_gym.geometry import interpolate_transform, quat_from_matrix, rotx, roty

N_REGIONS = 24
FEATURE_NAMES: tuple[str, ...] = (
    *(f"mu_{j}" for j in range(N_REGIONS)),
    "mu0",
    "force_x", "force_y", "force_z", "torque_x", "torque_y", "torque_z",
    "tilt_inplane", "tilt_outplane", "depth_offset",
    "progress",
    "law_steer", "law_depth",
    "force_error",
    "mu0_change_1", "mu0_change_5", "tilt_inplane_change_5", "tilt_outplane_change_5",
    "prev_action_0", "prev_action_1", "prev_action_2",
)
"""Names of the ``features`` observation entries, in order (see the module docstring)."""
FEATURE_INDEX = {n: i for i, n in enumerate(FEATURE_NAMES)}
TISSUE_DAMPING_RATIO = 0.1
# Bounds of the features (values are clipped into them): grey means in [0, 1]; force / 10 N and torque
# (N·m) in ±10; tilts, depth and the law's commands in action units (±1); progress in [0, 1]; force error
# (F − F_ref)/F_ref in [−1, 20]; changes of μ0 in ±1, of the tilts (action units) in ±2; the previous
# action in ±1.
HISTORY = 5
"""Steps over which the ``*_change_5`` features are taken (1/6 s at 30 Hz)."""
FEATURE_LOW = np.array([0.0] * 25 + [-10.0] * 6 + [-1.0] * 3 + [0.0] + [-1.0] * 2 + [-1.0]
                       + [-1.0] * 2 + [-2.0] * 2 + [-1.0] * 3, np.float32)
FEATURE_HIGH = np.array([1.0] * 25 + [10.0] * 6 + [1.0] * 3 + [1.0] + [1.0] * 2 + [20.0]
                        + [1.0] * 2 + [2.0] * 2 + [1.0] * 3, np.float32)


@dataclass
class CardiacTask:
    """Everything built once per subject: its scene, simulator, ISC window and the plan (the subject itself
    is not kept: its volumes live on in the simulator, and its lazily built windows do not pickle)."""

    subject_id: int
    scene: Any
    sim: Any
    isc: Any
    paths: list[NDArray[np.float64]]  # each (N, 4, 4) T_world_probe along the path, equal arc length
    path_lengths: list[float]
    heart_labels: NDArray[np.uint8]
    heart_lut: NDArray[np.bool_] = field(init=False, repr=False)  # (256,) True at the heart's labels
    apex_px: tuple[float, float] = field(init=False)  # the probe's image apex (constant, costly per step)

    def __post_init__(self) -> None:
        self.heart_lut = np.zeros(256, bool)  # ``np.isin(labels, heart_labels)`` as one lookup
        self.heart_lut[self.heart_labels] = True
        self.apex_px = self.sim.probe.apex_px


class CardiacEnv(RusEnv):
    """RusCardiac-v0; see the module docstring for the full specification."""

    def __init__(
        self,
        *,
        subjects: str | int | Sequence[int] = "train",
        obs_mode: str | ObsMode = ObsMode.DICT,
        action_mode: str | ActionMode = ActionMode.RESIDUAL,
        paths: str = "one",
        scan_speed: float = 0.01,
        f_ref: float = 5.0,
        max_tilt_step_deg: float = 2.0,
        max_tilt_deg: float = 15.0,
        max_depth_mm: float = 5.0,
        isc_gain: float = 0.5,
        w_quality: float = 1.0,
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
        for name, v in {"scan_speed": scan_speed, "f_ref": f_ref, "max_tilt_step_deg": max_tilt_step_deg,
                        "max_tilt_deg": max_tilt_deg, "max_depth_mm": max_depth_mm}.items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r}; allowed: a positive finite number")
        for name, v in {"w_quality": w_quality, "w_visibility": w_visibility, "w_centring": w_centring,
                        "w_force": w_force, "w_action": w_action, "w_jerk": w_jerk}.items():
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r}; allowed: a finite weight >= 0")
        if not (np.isfinite(isc_gain) and isc_gain >= 0):
            raise ValueError(f"isc_gain={isc_gain!r}; allowed: a finite gain >= 0 (K of Tang Eq. 15)")
        self.isc_gain = float(isc_gain)
        self.scan_speed = float(scan_speed)
        self.f_ref = float(f_ref)
        self.max_tilt_step = float(np.deg2rad(max_tilt_step_deg))
        self.max_tilt = float(np.deg2rad(max_tilt_deg))
        self.max_depth = float(max_depth_mm) * 1e-3
        self.w = {"quality": w_quality, "visibility": w_visibility, "centring": w_centring,
                  "force": w_force, "action": w_action, "jerk": w_jerk}
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        image_space = gym.spaces.Box(0, 255, (1, 128, 128), np.uint8)
        feat_space = gym.spaces.Box(FEATURE_LOW, FEATURE_HIGH, (len(FEATURE_NAMES),), np.float32)
        if self.obs_mode is ObsMode.IMAGE:
            self.observation_space: gym.Space[Any] = image_space
        elif self.obs_mode is ObsMode.FEATURES:
            self.observation_space = feat_space
        else:
            self.observation_space = gym.spaces.Dict({"image": image_space, "features": feat_space})
        self.dt = 1.0 / CONTROL_HZ

    # ------------------------------------------------------------------------------------------------------
    # per-subject task
    @property
    def feature_names(self) -> tuple[str, ...]:
        return FEATURE_NAMES

    def _build_task(self, subject_id: int) -> CardiacTask:
        from rus_gym.anatomy import make_subject
        from rus_gym.envs.tang_plan import cached_probe_paths
        from rus_gym.ultrasound import Simulator, phased_probe
        from rus_gym.ultrasound.metrics import ObservationRegion
        from rus_gym.world import build_scene

        subject = make_subject(subject_id)
        # Tissue damping ζ = 0.1 (of the arm's apparent mass at the probe): with ζ = 1 the contact behaves like
        # ~500 N·s/m of viscosity, so a 2° steering step of the ISC alone swings the force by ±10 N; soft tissue
        # under a probe is far less viscous.
        scene = build_scene(subject.heightmap, robot="ur5", probe="phased", camera="eye_in_hand",
                            keypoints=subject.keypoints, tissue_damping_ratio=TISSUE_DAMPING_RATIO)
        probe = phased_probe(out_size=128)
        sim = Simulator(subject.volumes_for("cardiac"), probe, seed=subject_id)
        # Ω between the skin-fat layer and the poor deep field (Tang 2.4.2): 4–12 cm of the 16 cm sector
        region = ObservationRegion.for_probe(probe, r_min=0.04, r_max=0.12, m=N_REGIONS, margin=np.deg2rad(2.0))
        # the planning stage's sensor noise is a property of the subject's session, not of the episode
        paths = cached_probe_paths(subject_id, scene)
        lengths = [float(np.sum(np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1))) for P in paths]
        heart = np.array([label("myocardium"), label("blood")], dtype=np.uint8)
        return CardiacTask(subject_id=subject_id, scene=scene, sim=sim, isc=region, paths=paths, path_lengths=lengths,
                           heart_labels=heart)

    # ------------------------------------------------------------------------------------------------------
    # episode
    def _path_pose(self, s: float) -> NDArray[np.float64]:
        """Planned probe pose at arc length ``s`` of the current path (linear in position, slerp in rotation)."""
        P = self._path
        cum = self._cum
        s = _clip(s, 0.0, cum[-1])
        i = min(max(int(np.searchsorted(cum, s, side="right")) - 1, 0), len(cum) - 2)
        seg = cum[i + 1] - cum[i]
        u = 0.0 if seg <= 0 else (s - cum[i]) / seg
        q = self._path_quats.get(i)
        if q is None:  # the segment's end quaternions, computed once per path (consecutive steps share them)
            q = self._path_quats[i] = (quat_from_matrix(P[i][:3, :3]), quat_from_matrix(P[i + 1][:3, :3]))
        return interpolate_transform(P[i], P[i + 1], u, q0=q[0], q1=q[1])

    def _command_pose(self) -> NDArray[np.float64]:
        """Eq. 13/16 in the probe frame: planned pose, tilted in and out of plane about the face centre, then
        pushed along the (tilted) beam by the nominal indentation plus the depth offset."""
        T = self._path_pose(self._s)
        R = T[:3, :3] @ roty(self._tilt_in) @ rotx(self._tilt_out)
        T[:3, :3] = R
        T[:3, 3] = T[:3, 3] + R[:, 2] * (self._d0 + self._depth)
        return T

    def _start_path(self, k: int) -> None:
        task: CardiacTask = self.task
        self._path_index = k
        self._path = task.paths[k]
        self._path_quats: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        steps = np.linalg.norm(np.diff(self._path[:, :3, 3], axis=0), axis=1)
        self._cum = np.concatenate([[0.0], np.cumsum(steps)])
        self._s = 0.0
        self._tilt_in = 0.0
        self._tilt_out = 0.0
        self._depth = 0.0
        self._memory: list[tuple[float, float, float]] = []  # (μ0, tilt_in, tilt_out) of the last frames
        self._adm.reset()
        sc = task.scene
        # the initial point: the probe placed on the planned pose at the nominal indentation F_ref / k
        # (Tang 2.4.3: admittance fixes the compensated position at the initial point), robot at rest there.
        T0 = self._command_pose()
        sc.reset()
        res = sc.set_probe_target(T0, max_iter=200)
        sc.reset(q=res.q)
        sc.set_probe_target(T0)
        for _ in range(3):  # settle contact (not agent time)
            sc.step_control_period()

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
        self._order = order
        self._order_pos = 0
        self._prev_actions = np.zeros((2, 3))
        self._history: list[tuple[float, float, float]] = []
        self._start_path(order[0])
        self._sense()
        return self._info(reward_free=True)

    def _sense(self) -> None:
        """Read force, render the frame at the probe's actual pose, run the paper's laws on it."""
        from rus_gym.control.isc import invalid_edge_counts, steering_angle
        from rus_gym.ultrasound import coupling_from_gaps

        task: CardiacTask = self.task
        sc = task.scene
        self._wrench = sc.probe_wrench()
        self._force = sc.contact_force_normal()
        T_body_probe = sc.T_body_world @ sc.T_world_probe()
        gaps = sc.face_gap(task.sim.probe.n_lines)
        coupling = coupling_from_gaps(gaps)
        self._frame = task.sim.render(T_body_probe, coupling, force=self._force, t=sc.time)
        mu, mu0 = task.isc.means(self._frame.bmode)
        self._mu, self._mu0 = mu, mu0
        self._memory.append((float(mu0), self._tilt_in, self._tilt_out))
        del self._memory[: -(HISTORY + 1)]
        active = mu0 > MU0_GATE
        if active:
            a, b = invalid_edge_counts(mu, mu0)
            self._phi = steering_angle(a, b, task.isc.alpha, self.isc_gain)
        else:
            self._phi = 0.0
        self._isc_active = bool(active)
        self._in_contact = bool(coupling.mean() > 0.5 or self._force > 0.5)
        # the paper's law for the next step (2.4.3): force first, image second
        # |a − b| <= 1 (one sub-region of imbalance, |Φ| <= α/2) counts as "image at standard": speckle alone
        # flips a single border sub-region between frames, and steering on it would only dither.
        self._law = coordinate(self._force, self._adm.delta_z, self._phi, self._isc_active,
                               max_steer_step=self.max_tilt_step, phi_tolerance=0.5 * task.isc.alpha + 1e-9)

    def _step_task(self, action: NDArray[np.float64], book: RewardBook) -> dict[str, Any]:
        task: CardiacTask = self.task
        sc = task.scene
        law = self._law
        residual = self.action_mode is ActionMode.RESIDUAL
        steer = (law.delta_phi if residual else 0.0) + action[0] * self.max_tilt_step
        self._tilt_in = _clip(self._tilt_in + steer, -self.max_tilt, self.max_tilt)
        self._tilt_out = _clip(self._tilt_out + action[1] * self.max_tilt_step, -self.max_tilt, self.max_tilt)
        # admittance Δz > 0 retracts; the depth offset > 0 presses (along the beam)
        self._depth = (-law.delta_z if residual else 0.0) + action[2] * self.max_depth
        self._s += self.scan_speed * self.dt
        q_from = sc.q_target
        q_to = sc.set_probe_target(self._command_pose()).q
        # Robot target at 30 Hz, interpolated in joint space over the period as an industrial controller's
        # servo loop does (a jump would excite the joint servos); force read at ~200 Hz: the admittance filter
        # integrates each force sample.
        for c, n in enumerate(_FORCE_CHUNKS):
            sc.set_joint_target(q_from + (c + 1) / len(_FORCE_CHUNKS) * (q_to - q_from))
            sc.step_control_period(n_substeps=n)
            self._adm.step(sc.contact_force_normal(), n * sc.model.opt.timestep)
        path_end = False
        if self._s >= self._cum[-1]:
            self._order_pos += 1
            if self._order_pos < len(self._order):
                self._start_path(self._order[self._order_pos])
            else:
                path_end = True
        self._sense()
        # reward terms
        fr = self._frame
        heart = task.heart_lut[fr.labels]
        rows = heart.sum(axis=1)  # heart pixels per row (and below per column): the centroid without np.nonzero
        n_heart = int(rows.sum())
        vis = float((heart & fr.visible).sum() / n_heart) if n_heart else 0.0
        if n_heart:
            cols = heart.sum(axis=0)
            # exact integer moments over the count: the same float64 means as those of np.nonzero's indices
            r_mean = float(int(rows @ np.arange(rows.size))) / n_heart
            c_mean = float(int(cols @ np.arange(cols.size))) / n_heart
            apex = task.apex_px
            theta_c = float(np.arctan2(c_mean - apex[1], r_mean - apex[0]))
            centring = max(0.0, 1.0 - abs(theta_c) / (task.sim.probe.sector / 2))
        else:
            theta_c, centring = 0.0, 0.0
        self._visibility, self._theta_c = vis, theta_c
        f_err = (self._force - self.f_ref) / self.f_ref
        a2 = self._prev_actions
        jerk = action - 2 * a2[1] + a2[0]
        self._prev_actions = np.stack([a2[1], action])
        w = self.w
        book.add("quality", w["quality"] * self._mu0)
        book.add("visibility", w["visibility"] * vis)
        book.add("centring", w["centring"] * vis * centring)
        book.add("force", -w["force"] * f_err**2)
        book.add("action", -w["action"] * float(action @ action) / 3.0)
        book.add("jerk", -w["jerk"] * float(jerk @ jerk) / 3.0)
        self._history.append((self._force, self._tilt_in, self._mu0))
        info = self._info()
        info["path_end"] = path_end
        return info

    def _progress(self) -> float:
        """Fraction of the episode's path length (all its paths) scanned so far, in [0, 1]."""
        lengths = self.task.path_lengths
        total = float(sum(lengths[k] for k in self._order))
        done = sum(lengths[k] for k in self._order[: self._order_pos])
        return _clip((done + min(self._s, self._cum[-1])) / max(total, 1e-9), 0.0, 1.0)

    def _info(self, reward_free: bool = False) -> dict[str, Any]:
        progress = self._progress()
        T = self.task.scene.T_world_probe()
        info: dict[str, Any] = {
            "mu0": self._mu0,
            "image_quality": self._mu0,
            "steering_angle": self._phi,
            "isc_active": self._isc_active,
            "force": self._force,
            "force_error": self._force - self.f_ref,
            "in_contact": self._in_contact,
            "tilt_inplane": self._tilt_in,
            "tilt_outplane": self._tilt_out,
            "depth_offset": self._depth,
            "progress": progress,
            "path_index": self._path_index,
            "probe_position": T[:3, 3].copy(),
            "coordination": self._law.mode.value,
        }
        if not reward_free:
            info["target_visibility"] = self._visibility
            info["target_angle"] = self._theta_c
        return info

    def _observe(self) -> Any:
        img = self._frame.bmode[None].copy()
        if self.obs_mode is ObsMode.IMAGE:
            return img
        info_law = self._law
        f = np.empty(len(FEATURE_NAMES), np.float32)
        f[:N_REGIONS] = self._mu
        f[N_REGIONS] = self._mu0
        w = self._wrench
        f[25:28] = w[:3] / 10.0
        f[28:31] = w[3:]
        f[31] = self._tilt_in / self.max_tilt
        f[32] = self._tilt_out / self.max_tilt
        f[33] = self._depth / self.max_depth
        f[34] = self._progress()
        f[35] = info_law.delta_phi / self.max_tilt_step
        f[36] = -info_law.delta_z / self.max_depth
        f[37] = (self._force - self.f_ref) / self.f_ref
        mem = self._memory
        f[38] = mem[-1][0] - mem[-2][0] if len(mem) > 1 else 0.0
        f[39] = mem[-1][0] - mem[0][0]
        f[40] = (mem[-1][1] - mem[0][1]) / self.max_tilt
        f[41] = (mem[-1][2] - mem[0][2]) / self.max_tilt
        f[42:45] = self._prev_actions[1]  # the previous action (the jerk term's history)
        np.clip(f, FEATURE_LOW, FEATURE_HIGH, out=f)
        if self.obs_mode is ObsMode.FEATURES:
            return f
        return {"image": img, "features": f}

    def body_surface_points(self, step: int = 4) -> NDArray[np.float64]:
        """World points (N×3) of the subject's skin around the scan paths (for reports' 3D path plots)."""
        if self.task is None:
            raise RuntimeError("body_surface_points() called before reset()")
        sc = self.task.scene
        hm = sc.heightmap
        pts_w = np.concatenate([P[:, :3, 3] for P in self.task.paths])
        pb = pts_w @ sc.T_body_world[:3, :3].T + sc.T_body_world[:3, 3]
        lo, hi = pb.min(axis=0) - 0.06, pb.max(axis=0) + 0.06
        ny, nx = hm.shape
        X, Y = np.meshgrid(hm.x0 + np.arange(0, nx, step) * hm.dx, hm.y0 + np.arange(0, ny, step) * hm.dy)
        Z = hm.z[::step, ::step]
        sel = (lo[0] <= X) & (hi[0] >= X) & (lo[1] <= Y) & (hi[1] >= Y) & (Z > 0)
        body = np.stack([X[sel], Y[sel], Z[sel]], axis=-1)
        return body @ sc.T_world_body[:3, :3].T + sc.T_world_body[:3, 3]

    # ------------------------------------------------------------------------------------------------------
    # pictures
    def _render_frame(self) -> NDArray[np.uint8]:
        """B-mode frame (left), force and steering strip (bottom), scene view (right)."""
        import cv2

        size = 256
        bm = cv2.resize(self._frame.bmode, (size, size), interpolation=cv2.INTER_LINEAR)
        left = cv2.cvtColor(bm, cv2.COLOR_GRAY2RGB)
        path = self._path[:, :3, 3]
        scene_img = self.task.scene.render_rgb(320, 240, path=path)
        right = cv2.resize(scene_img, (int(size * 320 / 240), size))
        top = np.concatenate([left, right], axis=1)
        strip = np.full((96, top.shape[1], 3), 255, np.uint8)
        hist = self._history[-top.shape[1]:]
        if len(hist) > 1:
            h = np.array(hist)
            xs = np.linspace(0, top.shape[1] - 1, len(h)).astype(np.int32)
            fy = (90 - np.clip(h[:, 0] / (2 * self.f_ref), 0, 1) * 84).astype(np.int32)
            ty = (48 - np.clip(h[:, 1] / self.max_tilt, -1, 1) * 42).astype(np.int32)
            cv2.polylines(strip, [np.stack([xs, fy], 1)], False, (200, 40, 40), 1)
            cv2.polylines(strip, [np.stack([xs, ty], 1)], False, (40, 90, 200), 1)
        cv2.putText(strip, f"F {self._force:4.1f} N", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (200, 40, 40), 1)
        cv2.putText(strip, f"tilt {np.rad2deg(self._tilt_in):+5.1f} deg", (90, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (40, 90, 200), 1)
        cv2.putText(strip, f"mu0 {self._mu0:.3f}", (210, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
        return np.concatenate([top, strip], axis=0)


def _clip(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` of a scalar without numpy's call overhead, with numpy's rules for NaN
    (kept) and ties (``x`` is kept, so ``-0.0`` clipped at ``0.0`` stays ``-0.0``)."""
    if x != x:
        return float(x)
    m = x if x >= lo else lo
    return float(m if m <= hi else hi)


# 17 physics substeps of a 30 Hz period in 6 force samples (≈ 180 Hz; the paper reads force at 200 Hz)
_FORCE_CHUNKS = (3, 3, 3, 3, 3, 2)
