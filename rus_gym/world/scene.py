"""The MuJoCo scene of one scan: floor, couch, the subject's skin, robot, probe, F/T sensor, cameras.

Built in code with :class:`mujoco.MjSpec` by :func:`build_scene`; the robot comes from the processed
example-robot-data URDF of :mod:`rus_gym.world.robots`, which pinocchio loads too.

Frames: the world is the room, z up, origin on the floor. The subject's body frame
(``rus_gym.anatomy.volume``) sits on the couch top; ``T_world_body`` defaults to the couch top
:data:`COUCH_HEIGHT` above the world origin. The probe frame has its origin at the face centre, z along the
beam, x along the array.

Tissue contact (why it is built this way). Soft tissue under a probe behaves like a Winkler foundation: the
pressure is proportional to the local indentation, ``p = k_w δ``, so a face pressed into the skin by a mean
indentation δ̄ feels ``F = k_w A δ̄ = K δ̄``. MuJoCo's heightfield collision, in contrast, produces one
contact per overlapped heightfield prism — up to 50 for a 38 mm face — whose number jumps as the probe slides,
which makes the force ripple and the step slow. The scene therefore keeps the heightfield for sight
(rendering, depth rays) and lets each *contact segment* of the probe face (see :mod:`rus_gym.world.probes`)
touch its own *skin-plane proxy*: a mocap plane placed, once per control period, as the least-squares plane
through the skin under that segment (5 × 2 samples). A flat segment against a plane gives its four face
corners as contacts; with per-corner stiffness ``K_seg/4`` the sum of the corner depths is the Winkler
integral of the planar indentation field, and because the fitted plane passes through the mean skin height
under the face, the force is ``K_seg`` times the mean true indentation even on curved skin. The convex face
touches the tangent plane under its centre with the lowest line of its arc.

Calibration: MuJoCo's soft constraint in direct mode (``solref = (−k, −b)``, constant impedance ``d``) reaches
the static force ``f = k r / ((1 − d) Ã)`` at penetration ``r``, with ``Ã`` the constraint's approximate
inverse inertia (``body_invweight0`` of the probe; the mocap plane adds 0). :func:`build_scene` solves this
for ``k`` so that the *whole face* has the normal stiffness ``tissue_stiffness`` (default 1.5 N/mm, documented
range 0.5–3 N/mm: indentation stiffness of abdominal and thoracic soft tissue under a probe-sized indenter),
and ``b`` for the tissue damping ratio. ``tests/world/test_world_contact.py`` measures it. The contact is
frictionless (condim 1): ultrasound gel lubricates the skin (µ ≈ 0.01–0.05).

Respiration scales the skin height ``h(x, y, t) = h₀ + (h₀ − h_min)·a(t)/(max h₀ − h_min)`` with ``a(t) = A (1
− cos 2π f t)/2``: the chest and belly rise by up to ``A`` (default 5 mm at 0.25 Hz, quiet breathing) and the
flanks much less. The heightfield's elevation and the proxies follow it.

Speed: explicit contact pairs only (no broadphase: robot links do not collide with anything), joint position
servos with implicit damping (``implicitfast``), gravity compensation on the robot bodies (the UR and Franka
controllers compensate gravity internally), and a step of 1/510 s: one 30 Hz control period is
``mj_step(nstep=17)`` after one warm-started DLS IK solve.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import mujoco
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.volume import HeightMap
from rus_gym.errors import check_choice, check_range
from rus_gym.geometry import as_transform, invert, quat_from_matrix, rotx, rotz, transform
from rus_gym.world.controllers import (
    CartesianImpedanceController,
    IKResult,
    _ik_dls,
    checked_transform,
    ik_dls,
)
from rus_gym.world.kinematics import RobotKinematics
from rus_gym.world.probes import EDGE_SENSOR_RANGE, PROBE_SHAPES, ProbeShape, face_points
from rus_gym.world.robots import ROBOTS, UR3_MOUNT_FORWARD, RobotSpec, robot_urdf

__all__ = [
    "CAMERA_MOUNTS",
    "CONTROL_PERIOD",
    "COUCH_HEIGHT",
    "EDGE_NOISE",
    "FT_NOISE_STD",
    "FT_SENSOR_THICKNESS",
    "N_SUBSTEPS",
    "Scene",
    "build_scene",
]

FloatArray = NDArray[np.float64]

CONTROL_PERIOD: Final = 1.0 / 30.0
"""Robot target update period, s (Tang section 3: 30 Hz)."""
N_SUBSTEPS: Final = 17
"""Physics steps per control period: 17 × 30 Hz = 510 Hz ≥ the 500 Hz DESIGN.md asks for."""
COUCH_HEIGHT: Final = 0.74
"""Couch top above the floor, m (examination couches: 0.6–0.9 m)."""
FT_SENSOR_THICKNESS: Final = 0.035
"""Flange-to-tool length of the 6-axis F/T sensor, m (Decheng γ82 / ATI Mini45 class)."""
FT_NOISE_STD: Final = (0.05, 0.002)
"""Standard deviation of the F/T sensor's force (N) and torque (N·m) noise (ATI Mini45 / Decheng class)."""
EDGE_NOISE: Final = (0.05, 0.03)
"""Edge force sensor noise: σ = 0.05 N + 3 % of the reading (thin-film force-sensing resistors)."""
CAMERA_MOUNTS: Final = ("eye_in_hand", "bracket", "joint4", "none")
"""Where the scene's RGB-D camera can be mounted."""

GROUP_BODY: Final = 0  # room: floor, couch
GROUP_VISUAL: Final = 1  # robot links, probe housing
GROUP_FACE: Final = 2  # probe face
GROUP_SKIN: Final = 3  # the subject's heightfield
GROUP_PROXY: Final = 5  # invisible skin-plane proxies
_SKIN_RGBA: Final = (0.87, 0.68, 0.56, 1.0)
_COUCH_RGBA: Final = (0.22, 0.42, 0.62, 1.0)
_FLOOR_RGBA: Final = (0.55, 0.55, 0.55, 1.0)
_ROBOT_RGBA: Final = (0.70, 0.72, 0.75, 1.0)
_PROBE_RGBA: Final = (0.15, 0.15, 0.17, 1.0)
FACE_BOX_HALF_HEIGHT: Final = 0.015
"""Half height of a flat face segment's contact box, m: only its four face corners touch the skin plane for
indentations below 30 mm (beyond any scan force: 1.5 N/mm × 30 mm = 45 N)."""
_IMPEDANCE: Final = 0.05  # constant solimp d of the tissue contact (small: see _calibrate_tissue)


def _cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.cross`` of two 3-vectors with the same IEEE operations, without its per-call axis handling
    (two calls per sensor read, ~60 µs each in ``np.cross``)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _mj_quat(R: FloatArray) -> FloatArray:
    x, y, z, w = quat_from_matrix(R)
    return np.array([w, x, y, z])


def _rot_z_to(n: FloatArray) -> FloatArray:
    """A rotation whose z axis is the unit vector ``n`` (x axis as close to world x as possible)."""
    z = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = a - z * (a @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


@dataclass(frozen=True)
class _SurfaceGrid:
    """Heightmap with precomputed gradients for fast bilinear look-ups of height and slope."""

    hm: HeightMap
    gx: FloatArray
    gy: FloatArray

    @classmethod
    def of(cls, hm: HeightMap) -> _SurfaceGrid:
        gy, gx = np.gradient(hm.z, hm.dy, hm.dx)
        return cls(hm, np.ascontiguousarray(gx), np.ascontiguousarray(gy))

    @property
    def z(self) -> FloatArray:
        return self.hm.z

    def sample(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        hm = self.hm
        ny, nx = hm.z.shape
        fi = np.clip((x - hm.x0) / hm.dx, 0.0, nx - 1.0)
        fj = np.clip((y - hm.y0) / hm.dy, 0.0, ny - 1.0)
        inside = (
            (x >= hm.x0) & (x <= hm.x0 + (nx - 1) * hm.dx) & (y >= hm.y0) & (y <= hm.y0 + (ny - 1) * hm.dy)
        )
        i0 = np.minimum(fi.astype(np.int64), nx - 2)
        j0 = np.minimum(fj.astype(np.int64), ny - 2)
        ti, tj = fi - i0, fj - j0
        out = []
        for a in (hm.z, self.gx, self.gy):
            v = (
                a[j0, i0] * (1 - ti) * (1 - tj)
                + a[j0, i0 + 1] * ti * (1 - tj)
                + a[j0 + 1, i0] * (1 - ti) * tj
                + a[j0 + 1, i0 + 1] * ti * tj
            )
            out.append(np.where(inside, v, 0.0))
        return out[0], out[1], out[2]


@numba.njit(cache=True)
def _skin_sample(
    z: FloatArray,
    gx: FloatArray,
    gy: FloatArray,
    x0: float,
    y0: float,
    dx: float,
    dy: float,
    zmin: float,
    scale: float,
    bx: float,
    by: float,
) -> tuple[float, float, float]:
    """Bilinear skin height and slopes at body (bx, by) with respiration; zeros off the map (couch top)."""
    ny, nx = z.shape
    fi = (bx - x0) / dx
    fj = (by - y0) / dy
    if not (fi >= 0.0 and fi <= nx - 1 and fj >= 0.0 and fj <= ny - 1):
        return 0.0, 0.0, 0.0
    i0 = min(int(fi), nx - 2)
    j0 = min(int(fj), ny - 2)
    ti = fi - i0
    tj = fj - j0
    w00 = (1 - ti) * (1 - tj)
    w01 = ti * (1 - tj)
    w10 = (1 - ti) * tj
    w11 = ti * tj
    h = z[j0, i0] * w00 + z[j0, i0 + 1] * w01 + z[j0 + 1, i0] * w10 + z[j0 + 1, i0 + 1] * w11
    sx = gx[j0, i0] * w00 + gx[j0, i0 + 1] * w01 + gx[j0 + 1, i0] * w10 + gx[j0 + 1, i0 + 1] * w11
    sy = gy[j0, i0] * w00 + gy[j0, i0 + 1] * w01 + gy[j0 + 1, i0] * w10 + gy[j0 + 1, i0 + 1] * w11
    return zmin + scale * (h - zmin), scale * sx, scale * sy


@numba.njit(cache=True)
def _place_proxies(
    xpos: FloatArray,
    xmat: FloatArray,
    centres: FloatArray,
    samples: FloatArray,
    T_bw: FloatArray,
    T_wb: FloatArray,
    z: FloatArray,
    gx: FloatArray,
    gy: FloatArray,
    x0: float,
    y0: float,
    dx: float,
    dy: float,
    zmin: float,
    scale: float,
    out_pos: FloatArray,
    out_quat: FloatArray,
) -> None:
    """Proxy plane poses (MuJoCo quaternions w, x, y, z) under each face segment (see ``_update_surface``).

    Flat segments (``samples`` holds m ≥ 3 probe-frame points on the segment's face): the least-squares plane
    ``h = a + b x + c y`` through the skin heights under those points (body frame). The fitted plane passes
    through the mean skin height, so a flat face pressed into it is indented by exactly the mean of the true
    indentations over the face — the Winkler integral on the curved skin. Convex face (m < 3): the tangent
    plane under the segment centre, where its arc touches.
    """
    for k in range(centres.shape[0]):
        # segment centre in body coordinates
        c = np.empty(3)
        for r in range(3):
            c[r] = (
                xpos[r]
                + xmat[3 * r] * centres[k, 0]
                + xmat[3 * r + 1] * centres[k, 1]
                + xmat[3 * r + 2] * centres[k, 2]
            )
        cx = T_bw[0, 0] * c[0] + T_bw[0, 1] * c[1] + T_bw[0, 2] * c[2] + T_bw[0, 3]
        cy = T_bw[1, 0] * c[0] + T_bw[1, 1] * c[1] + T_bw[1, 2] * c[2] + T_bw[1, 3]
        h, sx, sy = _skin_sample(z, gx, gy, x0, y0, dx, dy, zmin, scale, cx, cy)
        m = samples.shape[1]
        if m >= 3:
            # normal equations of the plane fit, in coordinates relative to the centre
            A = np.zeros((3, 3))
            rhs = np.zeros(3)
            for i in range(m):
                for r in range(3):
                    c[r] = (
                        xpos[r]
                        + xmat[3 * r] * samples[k, i, 0]
                        + xmat[3 * r + 1] * samples[k, i, 1]
                        + xmat[3 * r + 2] * samples[k, i, 2]
                    )
                bx = T_bw[0, 0] * c[0] + T_bw[0, 1] * c[1] + T_bw[0, 2] * c[2] + T_bw[0, 3]
                by = T_bw[1, 0] * c[0] + T_bw[1, 1] * c[1] + T_bw[1, 2] * c[2] + T_bw[1, 3]
                hi, _, _ = _skin_sample(z, gx, gy, x0, y0, dx, dy, zmin, scale, bx, by)
                u = bx - cx
                v = by - cy
                A[0, 0] += 1.0
                A[0, 1] += u
                A[0, 2] += v
                A[1, 1] += u * u
                A[1, 2] += u * v
                A[2, 2] += v * v
                rhs[0] += hi
                rhs[1] += u * hi
                rhs[2] += v * hi
            A[1, 0] = A[0, 1]
            A[2, 0] = A[0, 2]
            A[2, 1] = A[1, 2]
            if abs(np.linalg.det(A)) > 1e-18:
                sol = np.linalg.solve(A, rhs)
                h, sx, sy = sol[0], sol[1], sol[2]
        nb0, nb1, nb2 = -sx, -sy, 1.0
        nn = np.sqrt(nb0 * nb0 + nb1 * nb1 + 1.0)
        nb0 /= nn
        nb1 /= nn
        nb2 /= nn
        for r in range(3):
            out_pos[k, r] = T_wb[r, 0] * cx + T_wb[r, 1] * cy + T_wb[r, 2] * h + T_wb[r, 3]
        n0 = T_wb[0, 0] * nb0 + T_wb[0, 1] * nb1 + T_wb[0, 2] * nb2
        n1 = T_wb[1, 0] * nb0 + T_wb[1, 1] * nb1 + T_wb[1, 2] * nb2
        n2 = T_wb[2, 0] * nb0 + T_wb[2, 1] * nb1 + T_wb[2, 2] * nb2
        # shortest-arc quaternion taking e_z to n: (1 + n_z, −n_y, n_x, 0), normalised
        if n2 > -0.999999:
            qw, qx, qy = 1.0 + n2, -n1, n0
            qn = np.sqrt(qw * qw + qx * qx + qy * qy)
            out_quat[k, 0] = qw / qn
            out_quat[k, 1] = qx / qn
            out_quat[k, 2] = qy / qn
            out_quat[k, 3] = 0.0
        else:
            out_quat[k, 0] = 0.0
            out_quat[k, 1] = 1.0
            out_quat[k, 2] = 0.0
            out_quat[k, 3] = 0.0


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
        self._face_points: dict[int, FloatArray] = {}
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
        self.n_substeps = N_SUBSTEPS
        self._grid = _SurfaceGrid.of(heightmap)
        self._zmax = float(heightmap.z.max())
        self._zmin = float(heightmap.z.min())
        m = model
        self._nq = kin.nq
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in kin.joint_names()])
        self._vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in kin.joint_names()])
        self._probe_body = m.body("probe").id
        self._proxy_mocap = np.array(
            [m.body_mocapid[m.body(f"skin_proxy_{i}").id] for i in range(len(probe.segments))]
        )
        self._seg_centres = np.array([[(a + b) / 2, 0.0, 0.0] for a, b in probe.segments])
        # skin samples under each flat segment (5 along the array × 2 across); the convex face uses its centre
        if np.isfinite(probe.radius):
            self._seg_samples = self._seg_centres[:, None, :].copy()
        else:
            el = probe.elevation / 2
            self._seg_samples = np.array(
                [[[x, y, 0.0] for x in np.linspace(a, b, 5) for y in (-el, el)] for a, b in probe.segments]
            )
        self._proxy_pos = np.zeros((len(probe.segments), 3))
        self._proxy_quat = np.zeros((len(probe.segments), 4))
        self._hfield = m.hfield("skin").id
        self._hfield_elev0 = float(m.hfield_size[self._hfield, 2])
        self._ft_force = m.sensor("ft_force").adr[0]
        self._ft_torque = m.sensor("ft_torque").adr[0]
        self._edge_adr = (
            [m.sensor("edge_force_left").adr[0], m.sensor("edge_force_right").adr[0]]
            if probe.edge_sensors
            else []
        )
        # probe mass (with the edge pads) for the F/T sensor's tool-weight compensation
        self._probe_mass = float(m.body_subtreemass[self._probe_body])
        self._q_target = q_home.copy()
        self._T_target: FloatArray | None = None
        self._impedance = (
            CartesianImpedanceController(kin, q_null=q_home) if robot.actuation == "torque" else None
        )
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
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
    def q_target(self) -> FloatArray:
        """The joint target the servos currently track."""
        return self._q_target.copy()

    def respiration_offset(self, t: float | None = None) -> float:
        """Peak skin rise a(t) = A (1 − cos 2πft)/2 in metres at time ``t`` (default: now)."""
        tt = self.time if t is None else float(t)
        return self.respiration_amplitude * 0.5 * (1.0 - np.cos(2 * np.pi * self.respiration_rate * tt))

    def skin_scale(self) -> float:
        """Current respiration factor of the skin height above its minimum (1 at exhalation)."""
        span = self._zmax - self._zmin
        return 1.0 + (self.respiration_offset() / span if span > 1e-9 else 0.0)

    def skin_height(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        """Current skin height above the couch (body frame, m) including respiration."""
        h, _, _ = self._grid.sample(np.asarray(x, np.float64), np.asarray(y, np.float64))
        return self._zmin + self.skin_scale() * (h - self._zmin) if self.respiration_amplitude else h

    def skin_surface(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Body-frame skin points (…×3) and upward unit normals (…×3) at body (x, y), with respiration."""
        xa, ya = np.asarray(x, np.float64), np.asarray(y, np.float64)
        h, gx, gy = self._grid.sample(xa, ya)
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
        hm = self.heightmap
        _place_proxies(
            d.xpos[self._probe_body],
            d.xmat[self._probe_body],
            self._seg_centres,
            self._seg_samples,
            self.T_body_world,
            self.T_world_body,
            self._grid.z,
            self._grid.gx,
            self._grid.gy,
            hm.x0,
            hm.y0,
            hm.dx,
            hm.dy,
            self._zmin,
            s,
            self._proxy_pos,
            self._proxy_quat,
        )
        d.mocap_pos[self._proxy_mocap] = self._proxy_pos
        d.mocap_quat[self._proxy_mocap] = self._proxy_quat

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

    def set_probe_target(self, T_world_probe_target: ArrayLike, *, max_iter: int = 8) -> IKResult:
        """Position-based Cartesian control: set the probe pose the robot moves to.

        Position-servoed robots: one damped least-squares IK solve (warm-started from the current target, so a
        few iterations suffice at 30 Hz), joint limits respected; the joint servos track the solution during
        the following control period(s). Torque robots (Panda): the target becomes the set-point of the
        Cartesian impedance controller, evaluated every physics step. For ``ur3_mobile`` the base joints are
        held.
        """
        T = checked_transform(T_world_probe_target, "T_world_probe_target")
        self._T_target = T
        active = None
        if self.robot.mobile:
            active = np.ones(self._nq, dtype=bool)
            active[:3] = False
        res = _ik_dls(self.kin, T, self._q_target.copy(), int(max_iter), 1e-4, 1e-3, 1e-2, 0.4, active)
        if self.robot.actuation == "position":
            self._q_target = res.q
            self.data.ctrl[:] = res.q
        return res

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

    def step_control_period(self, n_substeps: int | None = None) -> None:
        """Advance one 30 Hz control period (``N_SUBSTEPS`` physics steps at 510 Hz)."""
        n = self.n_substeps if n_substeps is None else int(check_range("n_substeps", n_substeps, 1, 10_000))
        self._update_surface()
        m, d = self.model, self.data
        if self._impedance is None:
            mujoco.mj_step(m, d, nstep=n)
            return
        ctrl = self._impedance
        lim = m.actuator_ctrlrange
        for _ in range(n):
            q = d.qpos[self._qadr]
            v = d.qvel[self._vadr]
            if self._T_target is None:
                tau = self.robot_joint_pd(q, v)
            else:
                tau = ctrl.torque(q, v, self._T_target)
            d.ctrl[:] = np.clip(tau, lim[:, 0], lim[:, 1])
            mujoco.mj_step(m, d)

    def robot_joint_pd(self, q: FloatArray, v: FloatArray) -> FloatArray:
        """Joint-space PD torque toward the joint target (torque robots without a Cartesian target)."""
        kp = np.array([200.0, 200.0, 200.0, 200.0, 60.0, 60.0, 30.0])[: self._nq]
        return kp * (self._q_target - q) - 2.0 * np.sqrt(kp * 0.5) * v

    # --- sensing -------------------------------------------------------------------------------------
    def probe_wrench(self, rng: np.random.Generator | None = None) -> FloatArray:
        """Wrench (N, N·m) the environment exerts on the probe, in the probe frame, about the face centre.

        From the 6-axis F/T sensor between flange and probe, with the tool weight compensated as after a tool
        calibration. Pressing on the skin gives a negative z force (the skin pushes back against the beam).
        With ``rng``, Gaussian sensor noise of :data:`FT_NOISE_STD` is added.
        """
        d = self.data
        f_s = d.sensordata[self._ft_force : self._ft_force + 3]
        t_s = d.sensordata[self._ft_torque : self._ft_torque + 3]
        R = d.xmat[self._probe_body].reshape(3, 3)  # site and probe share orientation
        g = self.model.opt.gravity
        f_g = R.T @ (self._probe_mass * g)
        # sensor: force of the flange on the probe; quasi-statically it balances contact + weight
        f_env = -f_s - f_g
        r_site = np.array([0.0, 0.0, -self.probe.length])
        r_com = self.model.body_ipos[self._probe_body] - r_site
        t_env_site = -t_s - _cross3(r_com, f_g)
        # move the moment from the sensor site to the face centre
        t_env = t_env_site - _cross3(-r_site, f_env)
        w = np.concatenate([f_env, t_env])
        if rng is not None:
            w = w + rng.normal(0.0, 1.0, 6) * np.repeat(FT_NOISE_STD, 3)
        return w

    def contact_force_normal(self) -> float:
        """Total normal contact force between probe face and skin, N (≥ 0)."""
        d = self.data
        n = d.ncon
        if n == 0:
            return 0.0
        adr = d.contact.efc_address[:n]
        return float(np.sum(d.efc_force[adr[adr >= 0]]))

    def edge_forces(self, rng: np.random.Generator | None = None) -> FloatArray:
        """Huang's two edge force sensors (left: −x end, right: +x end of the face), N, clipped to 0–9.8 N.

        With ``rng``, thin-film sensor noise: Gaussian, σ = 0.05 N + 3 % of the reading
        (:data:`EDGE_NOISE`).
        """
        if not self._edge_adr:
            raise ValueError(f"probe={self.probe.name!r} has no edge force sensors; allowed: 'linear'")
        s = self.data.sensordata
        f = np.array([s[a] for a in self._edge_adr])
        if rng is not None:
            f = f + rng.normal(0.0, 1.0, 2) * (EDGE_NOISE[0] + EDGE_NOISE[1] * np.abs(f))
        return np.clip(f, 0.0, EDGE_SENSOR_RANGE)

    def probe_face_points(self, n: int = 64) -> FloatArray:
        """(n, 3) world points along the array on the probe face (element centres, for coupling)."""
        p = self._face_points.get(n)
        if p is None:  # fixed in the probe frame: computed once per n
            p = self._face_points[n] = face_points(self.probe, n)
        T = self.T_world_probe()
        return p @ T[:3, :3].T + T[:3, 3]

    def face_gap(self, n: int = 64) -> FloatArray:
        """(n,) height of each face point above the skin along the body vertical, m (< 0: indenting)."""
        pw = self.probe_face_points(n)
        Tb = self.T_body_world
        pb = pw @ Tb[:3, :3].T + Tb[:3, 3]
        return pb[:, 2] - self.skin_height(pb[:, 0], pb[:, 1])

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
        """An RGB picture of the scene (uint8 H×W×3), headless through ``MUJOCO_GL`` (egl by default).

        ``camera``: None for an overview of couch, body and robot, or the name of the mounted camera.
        ``path``: optional (n, 3) world points (a scan path) drawn as small green spheres.
        """
        check_range("width", width, 16, 4096)
        check_range("height", height, 16, 4096)
        key = (int(width), int(height))
        if key not in self._renderers:
            if width > self.model.vis.global_.offwidth or height > self.model.vis.global_.offheight:
                raise ValueError(
                    f"width×height={width}×{height} exceeds the offscreen buffer "
                    f"{self.model.vis.global_.offwidth}×{self.model.vis.global_.offheight}"
                )
            self._renderers[key] = mujoco.Renderer(self.model, height=key[1], width=key[0])
        r = self._renderers[key]
        opt = mujoco.MjvOption()
        opt.geomgroup[GROUP_PROXY] = 0
        opt.geomgroup[GROUP_SKIN] = 1
        if camera is None:
            # overview: between the probe and the body centre, from the foot end on the robot's side
            cam = mujoco.MjvCamera()
            c = self.T_world_body @ np.array([0.0, -0.35, 0.1, 1.0])
            cam.lookat[:] = 0.5 * (c[:3] + self.T_world_probe()[:3, 3])
            cam.distance = 1.5
            cam.azimuth = 215.0
            cam.elevation = -35.0
            r.update_scene(self.data, camera=cam, scene_option=opt)
        else:
            check_choice("camera", camera, ["rgbd"])
            r.update_scene(self.data, camera="rgbd", scene_option=opt)
        if path is not None:
            pts = np.asarray(path, dtype=np.float64).reshape(-1, 3)
            scn = r.scene
            green = np.array([0.1, 0.9, 0.2, 1.0], dtype=np.float32)
            # the path as a polyline of thin capsules, lifted 5 mm so it shows above the skin
            lift = self.T_world_body[:3, 2] * 0.005
            for a, b in zip(pts[:-1] + lift, pts[1:] + lift):
                if scn.ngeom >= scn.maxgeom:
                    break
                g = scn.geoms[scn.ngeom]
                mujoco.mjv_initGeom(
                    g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), green
                )
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.003, a, b)
                scn.ngeom += 1
            if len(pts) == 1 and scn.ngeom < scn.maxgeom:
                mujoco.mjv_initGeom(
                    scn.geoms[scn.ngeom],
                    mujoco.mjtGeom.mjGEOM_SPHERE,
                    np.array([0.004, 0, 0]),
                    pts[0] + lift,
                    np.eye(3).ravel(),
                    green,
                )
                scn.ngeom += 1
        return r.render().copy()

    def close(self) -> None:
        """Free the renderers' GL resources."""
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()


# --- building
# ------------------------------------------------------------------------------------------------


def _add_robot_visuals(spec: mujoco.MjSpec, root_body: str, radius: float) -> None:
    """Capsules from each link frame to its children's frames (visual only: contype = conaffinity = 0)."""

    def walk(body: mujoco.MjsBody) -> None:
        for child in body.bodies:
            p = np.asarray(child.pos, dtype=np.float64)
            if np.linalg.norm(p) > 1e-3 and child.name not in ("probe", "ft_sensor"):
                body.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    fromto=[0, 0, 0, *p.tolist()],
                    size=[radius, 0, 0],
                    contype=0,
                    conaffinity=0,
                    group=GROUP_VISUAL,
                    rgba=_ROBOT_RGBA,
                    density=0,
                )
            walk(child)

    walk(spec.body(root_body))


def _add_probe(spec: mujoco.MjSpec, flange: mujoco.MjsBody, probe: ProbeShape) -> FloatArray:
    """F/T sensor disk, probe body (housing + face segments), sensors. Returns T_flange_probe."""
    L = probe.length
    flange.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.032, FT_SENSOR_THICKNESS / 2, 0],
        pos=[0, 0, FT_SENSOR_THICKNESS / 2],
        contype=0,
        conaffinity=0,
        group=GROUP_VISUAL,
        rgba=(0.3, 0.3, 0.3, 1),
        density=0,
    )
    T_flange_probe = transform(t=[0.0, 0.0, FT_SENSOR_THICKNESS + L])
    body = flange.add_body(name="probe", pos=T_flange_probe[:3, 3].tolist())
    body.explicitinertial = True
    body.mass = probe.mass
    body.ipos = [0.0, 0.0, -0.55 * L]
    ax, el = probe.aperture, probe.elevation
    body.inertia = [
        probe.mass * (el**2 + L**2) / 12,
        probe.mass * (ax**2 + L**2) / 12,
        probe.mass * (ax**2 + el**2) / 12,
    ]
    body.gravcomp = 1.0
    # housing: a box tapering to the face, visual only
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.016, 0.014, 0.35 * L],
        pos=[0, 0, -0.65 * L],
        contype=0,
        conaffinity=0,
        group=GROUP_VISUAL,
        rgba=_PROBE_RGBA,
    )
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[ax / 2 + 0.002, el / 2 + 0.002, 0.15 * L],
        pos=[0, 0, -0.15 * L - probe.sag - 0.004],
        contype=0,
        conaffinity=0,
        group=GROUP_VISUAL,
        rgba=_PROBE_RGBA,
    )
    body.add_site(name="ft_site", pos=[0, 0, -L], size=[0.005, 0, 0], group=GROUP_VISUAL)
    face_rgba = (0.32, 0.32, 0.36, 1.0)
    for i, (a, b) in enumerate(probe.segments):
        if np.isfinite(probe.radius):
            # convex face: a cylinder across the array whose lowest line is the face centre
            geom_kw: dict[str, object] = dict(
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[probe.radius, el / 2, 0],
                pos=[0, 0, -probe.radius],
                quat=[np.sqrt(0.5), np.sqrt(0.5), 0, 0],
            )
        else:
            geom_kw = dict(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[(b - a) / 2, el / 2, FACE_BOX_HALF_HEIGHT],
                pos=[(a + b) / 2, 0, -FACE_BOX_HALF_HEIGHT],
            )
        parent = body
        if probe.edge_sensors and i != 1:
            # each sensor pad is its own (welded) body so its touch sensor counts only its own contacts
            side = "left" if i == 0 else "right"
            parent = body.add_body(name=f"edge_pad_{side}")
            parent.explicitinertial = True
            parent.mass = 1e-3
            parent.inertia = [1e-8, 1e-8, 1e-8]
            parent.gravcomp = 1.0
            parent.add_site(
                name=f"edge_site_{side}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[(b - a) / 2 + 1e-4, el / 2 + 1e-3, 0.008],
                pos=[(a + b) / 2, 0, 0],
                rgba=(0.9, 0.1, 0.1, 0.5),
                group=GROUP_VISUAL,
            )
        parent.add_geom(
            name=f"probe_face_{i}",
            contype=0,
            conaffinity=0,
            group=GROUP_FACE,
            rgba=face_rgba,
            density=0,
            **geom_kw,
        )
    spec.add_sensor(
        name="ft_force",
        type=mujoco.mjtSensor.mjSENS_FORCE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ft_site",
    )
    spec.add_sensor(
        name="ft_torque",
        type=mujoco.mjtSensor.mjSENS_TORQUE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ft_site",
    )
    if probe.edge_sensors:
        for side in ("left", "right"):
            spec.add_sensor(
                name=f"edge_force_{side}",
                type=mujoco.mjtSensor.mjSENS_TOUCH,
                objtype=mujoco.mjtObj.mjOBJ_SITE,
                objname=f"edge_site_{side}",
                cutoff=EDGE_SENSOR_RANGE,
            )
    return T_flange_probe


def build_scene(
    heightmap: HeightMap,
    robot: str = "ur5",
    probe: str = "phased",
    camera: str = "eye_in_hand",
    T_world_body: ArrayLike | None = None,
    keypoints: ArrayLike | None = None,
    *,
    tissue_stiffness: float = 1500.0,
    tissue_damping_ratio: float = 1.0,
    respiration_amplitude: float = 0.005,
    respiration_rate: float = 0.25,
    base_pose: tuple[float, float, float] | None = None,
    camera_resolution: tuple[int, int] = (640, 480),
) -> Scene:
    """Build and compile the scene of one scan.

    ``heightmap``: the subject's skin height above the couch (body frame). ``robot``: one of :data:`ROBOTS`;
    ``probe``: one of :data:`PROBE_SHAPES`; ``camera``: one of :data:`CAMERA_MOUNTS` — ``eye_in_hand`` on the
    flange beside the probe (Tang), ``bracket`` fixed 30 cm above the robot's home flange, looking down at the
    body (Huang), ``joint4`` on the fourth link (MORUSS). ``T_world_body``: pose of the body frame (default:
    on the couch top, :data:`COUCH_HEIGHT` above the world origin). ``keypoints``: optional (17, 3) COCO
    landmarks in the body frame, kept for the keypoint detector. ``tissue_stiffness``: whole-face normal
    stiffness, N/m, in [500, 3000] (0.5–3 N/mm). ``base_pose``: robot base (x, y, yaw) in the body frame,
    default per robot.
    """
    if not isinstance(heightmap, HeightMap):
        raise TypeError(
            f"heightmap must be a rus_gym.anatomy.volume.HeightMap, got {type(heightmap).__name__}"
        )
    rspec = ROBOTS[check_choice("robot", robot, ROBOTS)]
    pshape = PROBE_SHAPES[check_choice("probe", probe, PROBE_SHAPES)]
    check_choice("camera", camera, CAMERA_MOUNTS)
    k_tissue = check_range("tissue_stiffness", tissue_stiffness, 500.0, 3000.0, "N/m")
    zeta = check_range("tissue_damping_ratio", tissue_damping_ratio, 0.0, 10.0)
    check_range("respiration_amplitude", respiration_amplitude, 0.0, 0.03, "m")
    check_range("respiration_rate", respiration_rate, 0.0, 2.0, "Hz")
    Twb = (
        transform(t=[0.0, 0.0, COUCH_HEIGHT])
        if T_world_body is None
        else as_transform(T_world_body, "T_world_body")
    )
    kps = None
    if keypoints is not None:
        kps = np.asarray(keypoints, dtype=np.float64)
        if kps.shape != (17, 3):
            raise ValueError(
                f"keypoints must be a (17, 3) COCO array in the body frame (NaN rows for undefined "
                f"landmarks), got shape {kps.shape}"
            )
    bx, by, byaw = rspec.base_xy_yaw_body if base_pose is None else tuple(float(v) for v in base_pose)
    couch_z = float(Twb[2, 3])

    spec = mujoco.MjSpec.from_string(robot_urdf(robot))
    spec.modelname = f"rus_{robot}_{probe}"
    spec.option.timestep = CONTROL_PERIOD / N_SUBSTEPS
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.compiler.autolimits = True
    spec.compiler.discardvisual = False
    spec.visual.global_.offwidth = max(1280, camera_resolution[0])
    spec.visual.global_.offheight = max(960, camera_resolution[1])
    spec.visual.quality.shadowsize = 2048

    # where the URDF root stands: fixed arms on a pedestal beside the couch; the mobile base's root on the
    # floor
    # under the body-frame origin (the base joints then carry it to (bx, by, byaw))
    if rspec.mobile:
        T_world_root = Twb @ transform(t=[0.0, 0.0, -couch_z])
    else:
        T_world_root = Twb @ transform(rotz(byaw), [bx, by, rspec.base_height - couch_z])
    root_body = spec.worldbody.first_body()
    R0 = np.asarray(root_body.quat, dtype=np.float64)
    Rr = _mj_quat(T_world_root[:3, :3])
    q_new = np.zeros(4)
    mujoco.mju_mulQuat(q_new, Rr, R0)
    root_body.pos = (T_world_root[:3, :3] @ np.asarray(root_body.pos) + T_world_root[:3, 3]).tolist()
    root_body.quat = q_new.tolist()
    if not rspec.mobile:
        spec.worldbody.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.09, rspec.base_height / 2, 0],
            pos=(T_world_root[:3, 3] - [0, 0, rspec.base_height / 2]).tolist(),
            contype=0,
            conaffinity=0,
            group=GROUP_VISUAL,
            rgba=(0.35, 0.35, 0.38, 1),
        )
    else:
        spec.body("mobile_base_link").add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.3, 0.25, 0.17],
            pos=[0, 0, 0.17],
            contype=0,
            conaffinity=0,
            group=GROUP_VISUAL,
            rgba=(0.85, 0.45, 0.1, 1),
            density=0,
        )
        spec.body("mobile_base_link").add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.07, (rspec.base_height - 0.34) / 2, 0],
            pos=[UR3_MOUNT_FORWARD, 0, 0.34 + (rspec.base_height - 0.34) / 2],
            contype=0,
            conaffinity=0,
            group=GROUP_VISUAL,
            rgba=(0.35, 0.35, 0.38, 1),
            density=0,
        )

    # joints: armature, damping; every robot body gravity-compensated
    joint_names = [j.name for j in spec.joints]
    for j, arm in zip(joint_names, rspec.armature):
        js = spec.joint(j)
        js.armature = arm
        if rspec.actuation == "torque":
            js.damping = [rspec.kv[joint_names.index(j)], 0.0, 0.0]
    for b in spec.bodies:
        if b.name != "world":
            b.gravcomp = 1.0
    flange = spec.body(rspec.flange)
    T_flange_probe = _add_probe(spec, flange, pshape)
    _add_robot_visuals(spec, root_body.name, 0.045 if robot == "ur5" else 0.035)

    # actuators
    for i, j in enumerate(joint_names):
        js = spec.joint(j)
        lo, hi = float(js.range[0]), float(js.range[1])
        if rspec.actuation == "position":
            kp, kv = rspec.kp[i], rspec.kv[i]
            spec.add_actuator(
                name=f"servo_{j}",
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                target=j,
                gaintype=mujoco.mjtGain.mjGAIN_FIXED,
                gainprm=[kp] + [0] * 9,
                biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                biasprm=[0, -kp, -kv] + [0] * 7,
                ctrlrange=[lo, hi],
                ctrllimited=1,
            )
        else:
            effort = 87.0 if i < 4 else 12.0  # Panda joint torque limits (URDF effort)
            spec.add_actuator(
                name=f"motor_{j}",
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                target=j,
                gainprm=[1.0] + [0] * 9,
                ctrlrange=[-effort, effort],
                ctrllimited=1,
            )

    # room: floor, couch, skin heightfield
    wb = spec.worldbody
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[4, 4, 0.05],
        contype=0,
        conaffinity=0,
        rgba=_FLOOR_RGBA,
        group=GROUP_BODY,
    )
    hm = heightmap
    sx, sy = hm.size_xy
    T_couch = Twb @ transform(t=[hm.x0 + sx / 2, hm.y0 + sy / 2, -couch_z / 2])
    wb.add_geom(
        name="couch",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[max(0.32, sx / 2 + 0.03), max(1.0, sy / 2 + 0.05), couch_z / 2 - 1e-3],
        pos=T_couch[:3, 3].tolist(),
        quat=_mj_quat(T_couch[:3, :3]).tolist(),
        contype=0,
        conaffinity=0,
        rgba=_COUCH_RGBA,
        group=GROUP_BODY,
    )
    zmin, zmax = float(hm.z.min()), float(hm.z.max())
    elev = max(zmax - zmin, 1e-4)
    spec.add_hfield(
        name="skin",
        size=[sx / 2, sy / 2, elev, 0.01],
        nrow=hm.shape[0],
        ncol=hm.shape[1],
        userdata=((hm.z - zmin) / elev).ravel().tolist(),
    )
    T_hf = Twb @ transform(t=[hm.x0 + sx / 2, hm.y0 + sy / 2, zmin])
    wb.add_geom(
        name="skin",
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname="skin",
        pos=T_hf[:3, 3].tolist(),
        quat=_mj_quat(T_hf[:3, :3]).tolist(),
        contype=0,
        conaffinity=0,
        rgba=_SKIN_RGBA,
        group=GROUP_SKIN,
    )
    wb.add_light(pos=(Twb @ np.array([0.0, -0.4, 2.0, 1.0]))[:3].tolist(), dir=[0, 0, -1], castshadow=False)

    # skin-plane proxies, one per face segment, and their contact pairs (stiffness set after compile)
    for i in range(len(pshape.segments)):
        pb = wb.add_body(name=f"skin_proxy_{i}", mocap=True)
        pb.add_geom(
            name=f"skin_proxy_{i}",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0.05, 0.05, 0.01],
            contype=0,
            conaffinity=0,
            group=GROUP_PROXY,
            rgba=(0, 0, 0, 0),
        )
        spec.add_pair(
            name=f"tissue_{i}",
            geomname1=f"skin_proxy_{i}",
            geomname2=f"probe_face_{i}",
            condim=1,
            solref=[-1000.0, -10.0],
            solimp=[_IMPEDANCE, _IMPEDANCE, 0.001, 0.5, 2.0],
            margin=0.0,
        )

    # camera mount
    T_mount_camera: FloatArray | None = None
    camera_body: str | None = None
    R_cv_to_mj = rotx(np.pi)  # MuJoCo cameras look along −z with y up; OpenCV: z forward, y down
    if camera == "eye_in_hand":
        camera_body = rspec.flange
        T_mount_camera = transform(t=[0.075, 0.0, 0.03])
    elif camera == "joint4":
        camera_body = "wrist_1_link" if robot != "panda" else "panda_link4"
    elif camera == "bracket":
        camera_body = "world"

    model = spec.compile()
    kin = RobotKinematics(robot, T_world_root, T_flange_probe)
    q_home = np.array(rspec.q_home, dtype=np.float64)
    if rspec.mobile:
        q_home[:3] = (bx, by, byaw)
    # home: probe 5 cm above the skin over the chest, pointing down (the robots' q_home seeds the solve)
    T_home = Twb @ transform(rotx(np.pi), [0.02, -0.2, float(hm.height_at(0.02, -0.2)) + 0.05])
    active = None
    if rspec.mobile:
        active = np.ones(kin.nq, dtype=bool)
        active[:3] = False
    res = ik_dls(kin, T_home, q_home, max_iter=300, active=active)
    if res.converged:
        q_home = res.q

    # cameras needing the home pose to be placed
    if camera in ("joint4", "bracket"):
        d0 = mujoco.MjData(model)
        qadr = [model.jnt_qposadr[model.joint(n).id] for n in kin.joint_names()]
        d0.qpos[qadr] = q_home
        mujoco.mj_forward(model, d0)
        target = Twb @ np.array([0.0, -0.3, 0.1, 1.0])
        if camera == "bracket":
            # Huang: the Kinect hangs from a bracket 30 cm above the arm; at least 0.9 m above the couch so
            # that
            # the whole torso is in view and beyond the Kinect's 0.5 m minimum range
            arm_top = float(d0.xpos[1:, 2].max())
            eye = np.array([target[0], target[1], max(arm_top + 0.30, couch_z + 0.9)])
        else:
            b = model.body(camera_body).id
            eye = d0.xpos[b] + np.array([0.0, 0.0, 0.08])
        fwd = target[:3] - eye
        fwd /= np.linalg.norm(fwd)
        R_cam = _rot_z_to(fwd)
        # image x along the body's x (left), y down in the image ≈ toward the feet
        T_world_cam = transform(R_cam, eye)
        if camera == "bracket":
            T_mount_camera = T_world_cam
        else:
            b = model.body(camera_body).id
            T_world_link = np.eye(4)
            T_world_link[:3, :3] = d0.xmat[b].reshape(3, 3)
            T_world_link[:3, 3] = d0.xpos[b]
            T_mount_camera = invert(T_world_link) @ T_world_cam
    if T_mount_camera is not None and camera_body is not None:
        Tm = T_mount_camera.copy()
        Tm[:3, :3] = Tm[:3, :3] @ R_cv_to_mj
        parent = spec.worldbody if camera_body == "world" else spec.body(camera_body)
        fovy = 2 * np.degrees(np.arctan(camera_resolution[1] / 2 / 525.0))
        parent.add_camera(name="rgbd", pos=Tm[:3, 3].tolist(), quat=_mj_quat(Tm[:3, :3]).tolist(), fovy=fovy)
        model = spec.compile()

    _calibrate_tissue(model, pshape, k_tissue, zeta)
    return Scene(
        model=model,
        robot=rspec,
        probe=pshape,
        kin=kin,
        heightmap=hm,
        T_world_body=Twb,
        keypoints=kps,
        q_home=q_home,
        camera=camera,
        tissue_stiffness=k_tissue,
        respiration_amplitude=float(respiration_amplitude),
        respiration_rate=float(respiration_rate),
        T_flange_probe=T_flange_probe,
        T_mount_camera=T_mount_camera,
        camera_body=camera_body,
    )


def _calibrate_tissue(model: mujoco.MjModel, probe: ProbeShape, k_tissue: float, zeta: float) -> None:
    """Set each tissue pair's direct-mode solref so the whole face has normal stiffness ``k_tissue``.

    Static force of one soft contact in direct mode: ``f = k r / ((1 − d) Ã)`` (``Ã`` = translational
    ``body_invweight0`` of the face's body). A flat segment in full contact has four corner contacts, so its
    per-contact stiffness is ``K_seg / 4`` with ``K_seg = k_tissue · (segment length / aperture)``; the convex
    face's cylinder touches with its two rim points, ``k_tissue / 2`` each. Damping: ``c = 2 ζ √(K m̃)`` with
    ``m̃ = 1/Ã`` the arm's apparent mass at the probe, split the same way.

    Why the impedance is small (d = 0.05): the constrained dynamics are ``a = (1 − d) a₀ + d a_ref``, so a
    constraint with d near 1 attenuates every external force by (1 − d) and behaves as if the probe were 1/(1
    − d) times heavier — with d = 0.9 a pressed probe rings at 0.4 Hz. With small d the contact force is ``f ≈
    (k r − b v)/((1 − d) Ã)``: a plain Kelvin–Voigt spring-damper, i.e. the tissue.
    """
    segs = probe.segments
    lengths = segs[:, 1] - segs[:, 0]
    n_corner = 2.0 if np.isfinite(probe.radius) else 4.0
    for i, length in enumerate(lengths):
        pid = model.pair(f"tissue_{i}").id
        b1, b2 = model.geom_bodyid[model.pair_geom1[pid]], model.geom_bodyid[model.pair_geom2[pid]]
        a_tilde = float(model.body_invweight0[b1, 0] + model.body_invweight0[b2, 0])  # the mocap plane adds 0
        share = float(length / lengths.sum()) / n_corner
        k_c = k_tissue * share
        c_c = 2.0 * zeta * np.sqrt(k_tissue / a_tilde) * share
        scale = (1.0 - _IMPEDANCE) * a_tilde
        model.pair_solref[pid] = (-k_c * scale, -c_c * scale)
