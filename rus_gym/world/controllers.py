"""Robot controllers of the world: DLS inverse kinematics, Cartesian impedance, planar base navigation.

All functions take and return numpy arrays; kinematics come from
:class:`~rus_gym.world.kinematics.RobotKinematics` (pinocchio). No MuJoCo here, so the same controllers can
drive a real robot's joint interface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import check_range
from rus_gym.geometry import as_transform
from rus_gym.world._chain import dls_step as _dls_step
from rus_gym.world._chain import ik_chain
from rus_gym.world.kinematics import RobotKinematics

__all__ = [
    "BaseNavigator",
    "CartesianImpedanceController",
    "IKResult",
    "ik_dls",
    "manipulability",
    "pose_error",
]

FloatArray = NDArray[np.float64]


def checked_transform(T: ArrayLike, name: str) -> FloatArray:
    """``T`` as a float64 4×4 rigid transform, or ``ValueError`` naming ``name`` (a faster
    :func:`rus_gym.geometry.as_transform` for the 30 Hz control loop: one orthonormality test)."""
    m = np.asarray(T, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {m.shape}")
    R = m[:3, :3]
    err = float(np.abs(R @ R.T - _EYE3).max())
    (a, b, c), (d, e, f), (g, h, i) = R.tolist()
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    if not (err < 1e-6) or det < 0 or not np.isfinite(m[:3, 3]).all() or m[3, 3] != 1.0 or m[3, :3].any():
        return as_transform(m, name)  # raises with the detailed message
    return m


_EYE3 = np.eye(3)
_EYE6 = np.eye(6)


def pose_error(T_current: ArrayLike, T_target: ArrayLike) -> FloatArray:
    """6-vector ``(p_t − p, log(R_t Rᵀ))``: translation and rotation-vector error in the world frame."""
    Tc = np.asarray(T_current, dtype=np.float64)
    Tt = np.asarray(T_target, dtype=np.float64)
    e = np.empty(6)
    e[:3] = Tt[:3, 3] - Tc[:3, 3]
    e[3:] = pin.log3(Tt[:3, :3] @ Tc[:3, :3].T)
    return e


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`ik_dls`: joint solution, whether both tolerances were met, residual errors."""

    q: FloatArray
    converged: bool
    position_error: float  # m
    rotation_error: float  # rad
    iterations: int


def ik_dls(
    kin: RobotKinematics,
    T_world_target: ArrayLike,
    q0: ArrayLike,
    *,
    max_iter: int = 100,
    tol_position: float = 1e-4,
    tol_rotation: float = 1e-3,
    damping: float = 1e-2,
    max_step: float = 0.4,
    active: ArrayLike | None = None,
) -> IKResult:
    """Damped least-squares IK of the probe frame (Wampler 1986; Nakamura & Hanafusa 1986).

    Each iteration solves ``Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`` with ``e`` the 6-D pose error of :func:`pose_error`
    and the damping ``λ`` raised near singularities (``λ² = damping² + (1 − w/w₀)·0.05²`` when the
    manipulability ``w`` drops below ``w₀ = 1e-3``), limits the step to ``max_step`` rad, and clips ``q`` to
    the URDF joint limits (joints pinned at a limit drop out of the next step's Jacobian). ``active`` masks
    the joints IK may move (the mobile base's x/y/yaw are usually held fixed while the arm scans).
    """
    Tt = checked_transform(T_world_target, "T_world_target")
    q = np.array(q0, dtype=np.float64, copy=True)
    if q.shape != (kin.nq,):
        raise ValueError(f"q0 must have shape ({kin.nq},) for robot {kin.robot!r}, got {q.shape}")
    if not 1 <= max_iter <= 10_000:
        check_range("max_iter", max_iter, 1, 10_000)
    return _ik_dls(kin, Tt, q, max_iter, tol_position, tol_rotation, damping, max_step, active)


def _ik_dls(
    kin: RobotKinematics,
    Tt: FloatArray,
    q: FloatArray,
    max_iter: int,
    tol_position: float,
    tol_rotation: float,
    damping: float,
    max_step: float,
    active: ArrayLike | None,
) -> IKResult:
    """:func:`ik_dls` on validated inputs (``Tt`` a rigid 4×4, ``q`` a float64 copy it may overwrite)."""
    mask = np.ones(kin.nq, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    lo, hi = kin.lower, kin.upper
    ch = getattr(kin, "chain", None)
    if ch is not None:  # the same iteration in one compiled call (rus_gym.world._chain)
        qc, ok, ep, er, it = ik_chain(ch.types, ch.parents, ch.placements, ch.q_index, ch.frame_joint,
                                      ch.frame_placement, ch.T_world_root, Tt, q, lo, hi, int(max_iter),
                                      float(tol_position), float(tol_rotation), float(damping), float(max_step),
                                      mask)
        return IKResult(qc, bool(ok), float(ep), float(er), int(it))
    q = np.clip(q, lo, hi)
    e = np.zeros(6)
    it = 0
    for it in range(1, max_iter + 1):
        T, J = kin.fk_jacobian_unchecked(q)
        e = pose_error(T, Tt)
        ep, er = float(np.sqrt(e[:3] @ e[:3])), float(np.sqrt(e[3:] @ e[3:]))
        if ep < tol_position and er < tol_rotation:
            return IKResult(q, True, ep, er, it - 1)
        at_lo, at_hi = q <= lo + 1e-9, q >= hi - 1e-9
        if at_lo.any() or at_hi.any() or active is not None:
            g = J.T @ e
            free = mask & ~((at_lo & (g < 0)) | (at_hi & (g > 0)))
            Jf = J[:, free]
        else:
            free = mask
            Jf = J
        dq_f = _dls_step(np.ascontiguousarray(Jf), e, damping, max_step)
        if free is mask and active is None:
            q += dq_f
        else:
            q[free] += dq_f
        np.clip(q, lo, hi, out=q)
    T = kin.fk(q)
    e = pose_error(T, Tt)
    ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    return IKResult(q, ep < tol_position and er < tol_rotation, ep, er, it)


def manipulability(J: ArrayLike) -> float:
    """Yoshikawa's manipulability ``w = √det(J Jᵀ)`` (Yoshikawa 1985; MORUSS ranks base poses by it)."""
    Ja = np.asarray(J, dtype=np.float64)
    if Ja.ndim != 2 or (Ja.shape[0] > Ja.shape[1] and Ja.shape[0] != 6):
        raise ValueError(f"J must be a 2-D Jacobian (m×n), got shape {Ja.shape}")
    return float(np.sqrt(max(np.linalg.det(Ja @ Ja.T), 0.0)))


def _quat_xyz_error(R_measured: FloatArray, R_desired: FloatArray) -> FloatArray:
    """Vector part of ``q_d⁻¹ q_m`` rotated into the world (franka_ros' orientation error, ARUS II-E)."""
    R_err = R_desired.T @ R_measured
    q = pin.Quaternion(R_err)
    if q.w < 0:
        q = pin.Quaternion(-q.w, -q.x, -q.y, -q.z)
    return R_desired @ np.array([q.x, q.y, q.z])


class CartesianImpedanceController:
    """Torque-level Cartesian impedance with nullspace and Coriolis terms (ARUS, 003_5c615332ef8e7054.txt
    II-E).

    ``τ_d = τ_task + τ_nullspace + τ_coriolis`` with

    * ``τ_task = Jᵀ (−K_cart p_e − D_cart J q̇)``, ``D_cart = 2 √K_cart`` (damping ratio ζ = 1, as the paper
      assumes), ``p_e = [p_m − p_d, θ_e]`` and ``θ_e`` the xyz part of ``q_d⁻¹ q_m`` (the paper calls p_e the
      difference of desired and measured; the sign here is that of franka_ros, whose controller ARUS runs:
      with ``−K p_e`` it pulls the probe toward the target);
    * ``τ_nullspace = (I − Jᵀ (Jᵀ)⁺)(K_null (q_d^null − q) − 2 √K_null q̇)`` (the paper's ``Jᵀ J⁺`` is the
      projector ``Jᵀ (Jᵀ)⁺``; dimensions require the pseudo-inverse of ``Jᵀ``);
    * ``τ_coriolis = C(q, q̇) q̇`` from pinocchio.

    Gravity is not in τ_d: the Franka's low-level controller compensates it (the scene gives the robot bodies
    MuJoCo gravity compensation for the same reason). Inertia shaping is absent, as in the paper.

    This class is the reference implementation on pinocchio (and for a real robot's joint interface); the scene
    runs the same law compiled at every 1020 Hz physics step with MuJoCo's kinematics
    (:func:`rus_gym.world.torque.impedance_torque`, equal to :meth:`torque` to 1e-9 for the same Coriolis term).
    """

    def __init__(
        self,
        kin: RobotKinematics,
        *,
        stiffness_translation: float = 800.0,
        stiffness_rotation: float = 40.0,
        nullspace_stiffness: float = 10.0,
        q_null: ArrayLike | None = None,
        torque_limit: ArrayLike | None = None,
    ):
        check_range("stiffness_translation", stiffness_translation, 0.0, 1e5, "N/m")
        check_range("stiffness_rotation", stiffness_rotation, 0.0, 1e4, "N·m/rad")
        check_range("nullspace_stiffness", nullspace_stiffness, 0.0, 1e4, "N·m/rad")
        self.kin = kin
        self.K = np.diag([stiffness_translation] * 3 + [stiffness_rotation] * 3)
        self.D = 2.0 * np.sqrt(self.K)
        self.k_null = float(nullspace_stiffness)
        self.q_null = np.array(kin.spec.q_home if q_null is None else q_null, dtype=np.float64)
        self.torque_limit = None if torque_limit is None else np.asarray(torque_limit, dtype=np.float64)

    def torque(self, q: ArrayLike, qd: ArrayLike, T_world_desired: ArrayLike) -> FloatArray:
        """Joint torques τ_d (N·m) that pull the probe frame toward ``T_world_desired``."""
        qa = np.asarray(q, dtype=np.float64)
        va = np.asarray(qd, dtype=np.float64)
        Td = np.asarray(T_world_desired, dtype=np.float64)
        T, J = self.kin.fk_jacobian_unchecked(qa)
        p_e = np.empty(6)
        p_e[:3] = T[:3, 3] - Td[:3, 3]
        p_e[3:] = _quat_xyz_error(T[:3, :3], Td[:3, :3])
        tau_task = J.T @ (-self.K @ p_e - self.D @ (J @ va))
        # (Jᵀ)⁺ = (J Jᵀ)⁻¹ J for a full-row-rank J; a tiny damping keeps it defined at singularities
        JT_pinv = np.linalg.solve(J @ J.T + 1e-10 * _EYE6, J)
        N = np.eye(qa.size) - J.T @ JT_pinv
        tau_null = N @ (self.k_null * (self.q_null - qa) - 2.0 * np.sqrt(self.k_null) * va)
        tau = tau_task + tau_null + self.kin.coriolis_unchecked(qa, va)
        if self.torque_limit is not None:
            tau = np.clip(tau, -self.torque_limit, self.torque_limit)
        return tau


class BaseNavigator:
    """Planar go-to-pose law for the mobile base (unicycle in polar coordinates; Astolfi 1999, Siegwart 2011
    §3.6).

    With ``ρ`` the distance to the goal, ``α`` the bearing of the goal relative to the heading and ``β`` the
    remaining heading change: ``v = k_ρ ρ cos α``, ``ω = k_α α + k_β β`` (the cos α factor is the usual
    modification for saturated yaw rates); locally exponentially stable for ``k_ρ > 0``, ``k_β < 0``, ``k_α −
    k_ρ > 0``. Near the goal (ρ < ``position_tolerance``) only the heading is servoed. Speeds are clipped to
    ``v_max``/``omega_max`` (RB-Theron class: 1 m/s, 1.5 rad/s; we default to the gentler 0.5 m/s and 0.8
    rad/s of a base moving next to a couch). The goal may be driven to backwards.
    """

    def __init__(
        self,
        *,
        k_rho: float = 1.0,
        k_alpha: float = 3.0,
        k_beta: float = -1.0,
        v_max: float = 0.5,
        omega_max: float = 0.8,
        position_tolerance: float = 0.005,
    ):
        if not (k_rho > 0 and k_beta < 0 and k_alpha - k_rho > 0):
            raise ValueError(
                f"gains k_rho={k_rho}, k_alpha={k_alpha}, k_beta={k_beta} are not stable; "
                "allowed: k_rho > 0, k_beta < 0, k_alpha - k_rho > 0"
            )
        self.k_rho, self.k_alpha, self.k_beta = k_rho, k_alpha, k_beta
        self.v_max = check_range("v_max", v_max, 1e-3, 5.0, "m/s")
        self.omega_max = check_range("omega_max", omega_max, 1e-3, 10.0, "rad/s")
        self.tol = check_range("position_tolerance", position_tolerance, 0.0, 1.0, "m")
        self._direction = 1.0

    def command(self, pose: ArrayLike, goal: ArrayLike) -> tuple[float, float]:
        """Forward speed ``v`` (m/s) and yaw rate ``ω`` (rad/s) toward ``goal``; both poses (x, y, yaw)."""
        x, y, th = np.asarray(pose, dtype=np.float64)
        gx, gy, gth = np.asarray(goal, dtype=np.float64)
        dx, dy = gx - x, gy - y
        rho = float(np.hypot(dx, dy))
        wrap = lambda a: float((a + np.pi) % (2 * np.pi) - np.pi)  # noqa: E731
        if rho < self.tol:
            return 0.0, float(np.clip(2.0 * wrap(gth - th), -self.omega_max, self.omega_max))
        alpha = wrap(np.arctan2(dy, dx) - th)
        # goal behind: drive backwards; hysteresis around |α| = π/2 keeps the direction from chattering
        c = np.cos(alpha)
        if c < -0.1:
            self._direction = -1.0
        elif c > 0.1:
            self._direction = 1.0
        direction = self._direction
        if direction < 0:
            alpha = wrap(alpha + np.pi)
        beta = wrap(gth - th - alpha)
        # v scaled by cos α: turn (nearly) in place first when the goal lies to the side, so the saturated yaw
        # rate never forces circles wider than the distance to go
        v = direction * min(self.k_rho * rho, self.v_max) * max(0.0, float(np.cos(alpha)))
        w = float(np.clip(self.k_alpha * alpha + self.k_beta * beta, -self.omega_max, self.omega_max))
        return v, w

    def step(self, pose: ArrayLike, goal: ArrayLike, dt: float) -> FloatArray:
        """The base pose after ``dt`` seconds of :meth:`command` (exact unicycle integration)."""
        x, y, th = np.asarray(pose, dtype=np.float64)
        v, w = self.command(pose, goal)
        if abs(w) < 1e-9:
            return np.array([x + v * dt * np.cos(th), y + v * dt * np.sin(th), th])
        th2 = th + w * dt
        return np.array([x + v / w * (np.sin(th2) - np.sin(th)), y - v / w * (np.cos(th2) - np.cos(th)), th2])
