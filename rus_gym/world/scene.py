"""The MuJoCo scene of one scan: floor, couch, the subject's skin, robot, probe, F/T sensor, cameras.

Built in code with :class:`mujoco.MjSpec` by :func:`build_scene`; the robot comes from the processed
example-robot-data URDF of :mod:`rus_gym.world.robots`, which pinocchio loads too.

Frames: the world is the room, z up, origin on the floor. The subject's body frame
(``rus_gym.anatomy.volume``) sits on the couch top; ``T_world_body`` defaults to the couch top
:data:`COUCH_HEIGHT` above the world origin. The probe frame has its origin at the face centre, z along the
beam, x along the array.

The world is split by concern: :mod:`rus_gym.world.build` builds and compiles the scene
(:func:`~rus_gym.world.build.build_scene`), :mod:`rus_gym.world.contact` holds the probe–skin contact
(proxies, calibration, respiration, with the contact equation), :mod:`rus_gym.world.surface` the one
skin-surface kernel shared by contact and camera, :mod:`rus_gym.world.sensors` the F/T, edge and face
readings, :mod:`rus_gym.world.rendering` the pictures; this module is the runtime scene — its state, its
stepping, poses and control.

Speed: explicit contact pairs only (no broadphase: robot links do not collide with anything), joint position
servos with implicit damping (``implicitfast``), gravity compensation on the robot bodies (the UR and Franka
controllers compensate gravity internally). Position-servoed robots step at 1/510 s: one 30 Hz control period is
``mj_step(nstep=17)`` after one warm-started DLS IK solve. The torque-controlled Panda steps at 1/1020 s (34 steps
per period, the Franka's 1 kHz torque loop) with the Cartesian impedance law evaluated at every step in compiled
code (:mod:`rus_gym.world.torque`: ``mj_step1`` → law → ``mj_step2``, no Python between the steps) and no IK: its
probe target is the impedance set-point.
"""

from __future__ import annotations

from typing import Final

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.volume import HeightMap
from rus_gym.errors import check_range
from rus_gym.geometry import as_transform, invert
from rus_gym.world.contact import place_proxies, respiration_offset, respiration_scale
from rus_gym.world.controllers import (
    CartesianImpedanceController,
    IKResult,
    _ik_dls,
    checked_transform,
    ik_dls,
)
from rus_gym.world.kinematics import RobotKinematics
from rus_gym.world.probes import ProbeShape, face_points
from rus_gym.world.rendering import SceneRenderer
from rus_gym.world.robots import RobotSpec
from rus_gym.world.sensors import ProbeSensors
from rus_gym.world.surface import SkinSurface, face_gaps
from rus_gym.world.torque import TORQUE_SUBSTEPS, TorqueLoop

__all__ = ["CAMERA_MOUNTS", "CONTROL_PERIOD", "N_SUBSTEPS", "TORQUE_SUBSTEPS", "Scene", "substeps_of"]

FloatArray = NDArray[np.float64]

CONTROL_PERIOD: Final = 1.0 / 30.0
"""Robot target update period, s (Tang section 3: 30 Hz)."""
N_SUBSTEPS: Final = 17
"""Physics steps per control period of a position-servoed robot: 17 × 30 Hz = 510 Hz ≥ the 500 Hz DESIGN.md asks
for. Torque robots take :data:`~rus_gym.world.torque.TORQUE_SUBSTEPS` (34: 1020 Hz)."""
_JOINT_PD_KP: Final = (200.0, 200.0, 200.0, 200.0, 60.0, 60.0, 30.0)
"""Joint PD gains (N·m/rad) of a torque robot without a Cartesian target."""


def substeps_of(actuation: str) -> int:
    """Physics steps per 30 Hz control period for a robot's ``actuation`` ("position" or "torque")."""
    return TORQUE_SUBSTEPS if actuation == "torque" else N_SUBSTEPS


CAMERA_MOUNTS: Final = ("eye_in_hand", "bracket", "joint4", "none")
"""Where the scene's RGB-D camera can be mounted."""


class Scene:
    """A compiled scan scene. Build it with :func:`build_scene`; see the module docstring for the physics."""

    def __init__(
        self,
        *,
        model: mujoco.MjModel,
        robot: RobotSpec,
        probe: ProbeShape,
        kin: RobotKinematics,
        heightmap: HeightMap,
        T_world_body: FloatArray,
        keypoints: FloatArray | None,
        q_home: FloatArray,
        camera: str,
        tissue_stiffness: float,
        respiration_amplitude: float,
        respiration_rate: float,
        T_flange_probe: FloatArray,
        T_mount_camera: FloatArray | None,
        camera_body: str | None,
    ):
        self.model = model
        self.data = mujoco.MjData(model)
        self.robot = robot
        self.probe = probe
        self.kin = kin
        self.heightmap = heightmap
        self.T_world_body = T_world_body
        self.T_body_world = invert(T_world_body)
        self.keypoints = keypoints
        self.q_home = q_home
        self.camera = camera
        self.tissue_stiffness = tissue_stiffness
        self.respiration_amplitude = respiration_amplitude
        self.respiration_rate = respiration_rate
        self.T_flange_probe = T_flange_probe
        self.T_mount_camera = T_mount_camera
        self.camera_body = camera_body
        self.control_period = CONTROL_PERIOD
        self.n_substeps = substeps_of(robot.actuation)
        """Physics steps per control period (17 at 510 Hz; 34 at 1020 Hz for a torque robot)."""
        self.surface = SkinSurface.of(heightmap)
        """The skin and its one bilinear kernel (shared by contact, coupling and the camera)."""
        self._surface_args = self.surface.args
        self._zmax = self.surface.zmax
        self._zmin = self.surface.zmin
        m = model
        self._nq = kin.nq
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in kin.joint_names()])
        self._vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in kin.joint_names()])
        self.sensors = ProbeSensors(m, self.data, probe)
        self._probe_body = self.sensors.probe_body
        self._proxy_mocap = np.array(
            [m.body_mocapid[m.body(f"skin_proxy_{i}").id] for i in range(len(probe.segments))]
        )
        ids = self._proxy_mocap
        self._proxy_slice = (slice(int(ids[0]), int(ids[-1]) + 1)
                             if len(ids) and np.array_equal(ids, np.arange(ids[0], ids[0] + len(ids))) else None)
        self._seg_centres = np.array([[(a + b) / 2, 0.0, 0.0] for a, b in probe.segments])
        # skin samples under each flat segment (5 along the array × 2 across); the convex face uses its centre
        if np.isfinite(probe.radius):
            self._seg_samples = self._seg_centres[:, None, :].copy()
        else:
            el = probe.elevation / 2
            self._seg_samples = np.array(
                [[[x, y, 0.0] for x in np.linspace(a, b, 5) for y in (-el, el)] for a, b in probe.segments]
            )
        # each segment's face points, for the proxies' touching test: the flat samples; the convex arc
        # (face_points, 9 along it) on both edges across
        if np.isfinite(probe.radius):
            el = probe.elevation / 2
            arc = face_points(probe, 9)
            self._seg_face = np.array([
                [p + np.array([0.0, y, 0.0]) for p in arc if a - 1e-12 <= p[0] <= b + 1e-12 for y in (-el, el)]
                for a, b in probe.segments])
        else:
            self._seg_face = self._seg_samples
        self._proxy_pos = np.zeros((len(probe.segments), 3))
        self._proxy_quat = np.zeros((len(probe.segments), 4))
        self._hfield = m.hfield("skin").id
        self._hfield_elev0 = float(m.hfield_size[self._hfield, 2])
        self._q_target = q_home.copy()
        self._position_servos = robot.actuation == "position"
        self._T_target: FloatArray | None = None
        self._impedance = (
            CartesianImpedanceController(kin, q_null=q_home) if robot.actuation == "torque" else None
        )
        self._torque_loop: TorqueLoop | None = None
        if self._impedance is not None:
            c = self._impedance
            self._torque_loop = TorqueLoop(model, self.data, kin.joint_names(), self.sensors.probe_body, c.K, c.D,
                                           c.k_null, c.q_null, np.array(_JOINT_PD_KP[: self._nq]), c.torque_limit)
        self._renderer = SceneRenderer(model)
        self._geom_classes: NDArray[np.int8] | None = None  # colour classes, filled by the RGB-D camera
        self.reset()

    # --- state -----------------------------------------------------------------------------------------
    def reset(self, q: ArrayLike | None = None, *, time: float = 0.0) -> None:
        """Reset physics to rest at joint configuration ``q`` (default the scene's home pose).

        ``time`` (s) sets the clock, and with it the respiration phase: an env draws it from its own generator
        to start episodes at random points of the breathing cycle.
        """
        qa = self.q_home if q is None else np.asarray(q, dtype=np.float64)
        if qa.shape != (self._nq,) or not np.all(np.isfinite(qa)):
            raise ValueError(
                f"q must be {self._nq} finite joint positions for robot {self.robot.name!r}, "
                f"got shape {qa.shape}"
            )
        check_range("time", time, 0.0, 1e6, "s")
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = float(time)
        self.data.qpos[self._qadr] = qa
        self._q_target = qa.copy()
        self._T_target = None
        if self.robot.actuation == "position":
            self.data.ctrl[:] = qa
        mujoco.mj_forward(self.model, self.data)
        self._update_surface()
        mujoco.mj_forward(self.model, self.data)

    def reset_to_probe_pose(self, T_world_probe: ArrayLike, *, time: float = 0.0) -> IKResult:
        """Reset with the probe at ``T_world_probe`` (IK from the home pose); raises if it is unreachable."""
        T = as_transform(T_world_probe, "T_world_probe")
        active = None
        if self.robot.mobile:
            active = np.ones(self._nq, dtype=bool)
            active[:3] = False
        res = ik_dls(self.kin, T, self.q_home, max_iter=300, active=active)
        if not res.converged:
            raise ValueError(
                f"T_world_probe is out of reach of robot {self.robot.name!r} (IK residual "
                f"{res.position_error * 1e3:.1f} mm, {np.degrees(res.rotation_error):.1f}°); "
                "allowed: poses in the arm's workspace"
            )
        self.reset(res.q, time=time)
        return res

    @property
    def time(self) -> float:
        """Simulated time since the last reset, s."""
        return float(self.data.time)

    @property
    def q(self) -> FloatArray:
        """Joint positions in the kinematics' order (mobile base x, y, yaw first for ``ur3_mobile``)."""
        return self.data.qpos[self._qadr].copy()

    @property
    def torque_controlled(self) -> bool:
        """True for a torque robot (the Panda): its probe target is the Cartesian impedance set-point."""
        return self._impedance is not None

    @property
    def q_target(self) -> FloatArray:
        """The joint target the servos currently track."""
        return self._q_target.copy()

    def respiration_offset(self, t: float | None = None) -> float:
        """Peak skin rise a(t) = A (1 − cos 2πft)/2 in metres at time ``t`` (default: now)."""
        tt = self.time if t is None else float(t)
        return respiration_offset(self.respiration_amplitude, self.respiration_rate, tt)

    def skin_scale(self) -> float:
        """Current respiration factor of the skin height above its minimum (1 at exhalation)."""
        return respiration_scale(self.respiration_offset(), self._zmin, self._zmax)

    def skin_height(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Current skin height above the couch (body frame, m) including respiration."""
        h, _, _ = self.surface.sample(np.asarray(x, np.float64), np.asarray(y, np.float64))
        return self._zmin + self.skin_scale() * (h - self._zmin) if self.respiration_amplitude else h

    def skin_surface(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Body-frame skin points (…×3) and upward unit normals (…×3) at body (x, y), with respiration."""
        xa, ya = np.asarray(x, np.float64), np.asarray(y, np.float64)
        h, gx, gy = self.surface.sample(xa, ya)
        s = self.skin_scale()
        h = self._zmin + s * (h - self._zmin)
        n = np.stack([-s * gx, -s * gy, np.ones_like(h)], axis=-1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        return np.stack([xa, ya, h], axis=-1), n

    def _update_surface(self) -> None:
        """Place each face segment's skin-plane proxy under it; apply respiration to the heightfield."""
        m, d = self.model, self.data
        s = self.skin_scale()
        m.hfield_size[self._hfield, 2] = self._hfield_elev0 * s
        place_proxies(
            d.xpos[self._probe_body],
            d.xmat[self._probe_body],
            self._seg_centres,
            self._seg_samples,
            self._seg_face,
            self.T_body_world,
            self.T_world_body,
            self._surface_args,
            s,
            self._proxy_pos,
            self._proxy_quat,
        )
        sl = self._proxy_slice
        if sl is None:
            d.mocap_pos[self._proxy_mocap] = self._proxy_pos
            d.mocap_quat[self._proxy_mocap] = self._proxy_quat
        else:  # consecutive mocap ids (every built scene): two slice copies instead of fancy indexing
            d.mocap_pos[sl] = self._proxy_pos
            d.mocap_quat[sl] = self._proxy_quat

    # --- poses and control ---------------------------------------------------------------------------
    def T_world_probe(self) -> FloatArray:
        """Pose of the probe frame (face centre, z along the beam) in the world, from the MuJoCo state."""
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[self._probe_body].reshape(3, 3)
        T[:3, 3] = self.data.xpos[self._probe_body]
        return T

    def T_world_flange(self) -> FloatArray:
        """Pose of the flange in the world, from the MuJoCo state."""
        return self.T_world_probe() @ invert(self.T_flange_probe)

    def set_probe_target(self, T_world_probe_target: ArrayLike, *, max_iter: int = 8,
                         ik: bool | None = None) -> IKResult:
        """Cartesian control: set the probe pose the robot moves to.

        Position-servoed robots: one damped least-squares IK solve (warm-started from the current target, so a
        few iterations suffice at 30 Hz), joint limits respected; the joint servos track the solution during
        the following control period(s). For ``ur3_mobile`` the base joints are held. Torque robots (Panda): the
        target becomes the set-point of the Cartesian impedance controller, evaluated every physics step, and no
        IK is solved (the law needs none) — the result then holds the current joint positions with
        ``iterations=0``, ``converged=False`` and NaN errors. ``ik=True`` solves it for any robot (e.g. to reset
        the arm onto a pose: :func:`rus_gym.envs.scan.place_probe`) without changing the joint target of a
        torque robot.
        """
        T = checked_transform(T_world_probe_target, "T_world_probe_target")
        self._T_target = T
        if self._impedance is not None:
            if not ik:
                return IKResult(self.data.qpos[self._qadr].copy(), False, float("nan"), float("nan"), 0)
            return self._solve_ik(T, max_iter)
        res = self._solve_ik(T, max_iter)
        self._q_target = res.q
        self.data.ctrl[:] = res.q
        return res

    def solve_ik(self, T_world_probe: ArrayLike, *, max_iter: int = 8) -> IKResult:
        """The joint solution for the probe at ``T_world_probe`` (DLS IK warm-started from the joint target;
        the mobile base held) without moving the robot."""
        return self._solve_ik(checked_transform(T_world_probe, "T_world_probe"), max_iter)

    def _solve_ik(self, T: FloatArray, max_iter: int) -> IKResult:
        active = None
        if self.robot.mobile:
            active = np.ones(self._nq, dtype=bool)
            active[:3] = False
        return _ik_dls(self.kin, T, self._q_target.copy(), int(max_iter), 1e-4, 1e-3, 1e-2, 0.4, active)

    def set_joint_target(self, q: ArrayLike) -> None:
        """Joint-space control: the servos track ``q`` (clipped to the joint limits)."""
        qa = np.asarray(q, dtype=np.float64)
        if qa.shape != (self._nq,) or not np.all(np.isfinite(qa)):
            raise ValueError(f"q must be {self._nq} finite joint positions, got {qa.tolist()}")
        qa = np.clip(qa, self.kin.lower, self.kin.upper)
        self._q_target = qa
        self._T_target = None
        if self.robot.actuation == "position":
            self.data.ctrl[:] = qa

    def servo_between(self, q_from: FloatArray, q_to: FloatArray, frac: float) -> None:
        """Joint-space control inside a control period: the servos track ``q_from + frac · (q_to − q_from)``.
        Both ends are joint targets this scene already accepted (within the limits, so is the blend for ``frac``
        in [0, 1]): the control loop's interpolation without :meth:`set_joint_target`'s checks."""
        qa = q_from + frac * (q_to - q_from)
        self._q_target = qa
        self._T_target = None
        if self._position_servos:
            self.data.ctrl[:] = qa

    def step_control_period(self, n_substeps: int | None = None) -> None:
        """Advance one 30 Hz control period (:attr:`n_substeps` physics steps: 17 at 510 Hz, or 34 at 1020 Hz
        with the impedance law at every step for a torque robot), or ``n_substeps`` steps."""
        n = self.n_substeps if n_substeps is None else int(check_range("n_substeps", n_substeps, 1, 10_000))
        self._update_surface()
        if self._torque_loop is None:
            mujoco.mj_step(self.model, self.data, nstep=n)
            return
        self._torque_loop.run(n, self._T_target, self._q_target)

    def robot_joint_pd(self, q: FloatArray, v: FloatArray) -> FloatArray:
        """Joint-space PD torque toward the joint target (torque robots without a Cartesian target; the compiled
        loop of :mod:`rus_gym.world.torque` evaluates the same law)."""
        kp = np.array(_JOINT_PD_KP)[: self._nq]
        return kp * (self._q_target - q) - 2.0 * np.sqrt(kp * 0.5) * v

    # --- sensing (rus_gym.world.sensors) ------------------------------------------------------------------
    def probe_wrench(self, rng: np.random.Generator | None = None) -> FloatArray:
        """Wrench (N, N·m) on the probe in its frame about the face centre (:meth:`ProbeSensors.wrench`)."""
        return self.sensors.wrench(rng)

    def contact_force_normal(self) -> float:
        """Total normal contact force between probe face and skin, N (≥ 0)."""
        return self.sensors.contact_force()

    def edge_forces(self, rng: np.random.Generator | None = None) -> FloatArray:
        """Huang's two edge force sensors, N (:meth:`ProbeSensors.edge_forces`)."""
        return self.sensors.edge_forces(rng)

    def probe_face_points(self, n: int = 64) -> FloatArray:
        """(n, 3) world points along the array on the probe face (element centres, for coupling)."""
        return self.sensors.face_points(self.T_world_probe(), n)

    def face_gap(self, n: int = 64) -> FloatArray:
        """(n,) height of each face point above the skin along the body vertical, m (< 0: indenting)."""
        out = np.empty(n)
        b = self._probe_body
        face_gaps(self.data.xpos[b], self.data.xmat[b], self.sensors.face_points_local(n), self.T_body_world,
                  self._surface_args, self.skin_scale(), bool(self.respiration_amplitude), out)
        return out

    def T_world_camera(self) -> FloatArray:
        """Pose of the mounted RGB-D camera (OpenCV axes: z forward, x right, y down) in the world."""
        if self.T_mount_camera is None or self.camera_body is None:
            raise ValueError(
                f"camera={self.camera!r}: the scene has no mounted camera; allowed: {CAMERA_MOUNTS[:3]}"
            )
        b = self.model.body(self.camera_body).id
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[b].reshape(3, 3)
        T[:3, 3] = self.data.xpos[b]
        return T @ self.T_mount_camera

    def probe_target_for_camera(self, T_world_camera_desired: ArrayLike) -> FloatArray:
        """The probe pose that puts the eye-in-hand camera at ``T_world_camera_desired`` (for
        :meth:`set_probe_target`), e.g. Tang's capture pose 670 mm above the chest."""
        if self.camera != "eye_in_hand" or self.T_mount_camera is None:
            raise ValueError(
                f"camera={self.camera!r}: only an eye-in-hand camera moves with the probe; "
                "allowed: 'eye_in_hand'"
            )
        T = as_transform(T_world_camera_desired, "T_world_camera_desired")
        return T @ invert(self.T_mount_camera) @ self.T_flange_probe

    def keypoints_world(self) -> FloatArray:
        """The subject's COCO-17 keypoints in the world frame (17×3; NaN rows stay NaN)."""
        if self.keypoints is None:
            raise ValueError(
                "keypoints=None: the scene was built without keypoints; pass keypoints= to build_scene"
            )
        T = self.T_world_body
        return self.keypoints @ T[:3, :3].T + T[:3, 3]

    def set_base_target(self, pose: ArrayLike) -> None:
        """Mobile base set-point ``(x, y, yaw)`` in the world for the base servos (``ur3_mobile`` only); drive
        there smoothly with :class:`~rus_gym.world.controllers.BaseNavigator` steps."""
        if not self.robot.mobile:
            raise ValueError(f"robot={self.robot.name!r} has no mobile base; allowed: 'ur3_mobile'")
        p = np.asarray(pose, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"pose must be 3 finite numbers (x, y, yaw), got {p.tolist()}")
        q = self._q_target.copy()
        q[:3] = p
        self.set_joint_target(q)

    def warnings(self) -> dict[str, int]:
        """MuJoCo warning counters that fired since the last reset, by warning name."""
        out = {}
        for i in range(len(self.data.warning)):
            n = int(self.data.warning[i].number)
            if n:
                out[mujoco.mjtWarning(i).name] = n
        return out

    # --- pictures --------------------------------------------------------------------------------------
    def render_rgb(
        self, width: int = 640, height: int = 480, camera: str | None = None, path: ArrayLike | None = None
    ) -> NDArray[np.uint8]:
        """An RGB picture of the scene (uint8 H×W×3); see :meth:`rus_gym.world.rendering.SceneRenderer.render`."""
        return self._renderer.render(self, width, height, camera, path)

    def close(self) -> None:
        """Free the renderers' GL resources."""
        self._renderer.close()
