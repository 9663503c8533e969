"""Compiled forward kinematics, Jacobian and DLS IK of a serial chain of axis-aligned 1-DoF joints.

The control loop solves one IK per 30 Hz period (:meth:`rus_gym.world.scene.Scene.set_probe_target`); through
pinocchio each iteration costs a handful of Python-level calls (Jacobian, ``log3``, masks, the DLS solve) —
about 60 µs, against 4 µs for the kinematics themselves. Here the whole solve is one numba call on the same
model: :class:`Chain` is read from the pinocchio model (joint placements, parents, joint types, the probe
frame's placement) and :func:`ik_chain` runs the iteration of :func:`rus_gym.world.controllers.ik_dls`
step for step. The pinocchio path stays the reference (``tests/world/test_world_chain.py`` compares the two
to 1e-12 on random configurations of every robot) and serves any model with another joint type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

# joint types: prismatic / revolute about the joint frame's x, y, z
_TYPES = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2,
          "JointModelRX": 3, "JointModelRY": 4, "JointModelRZ": 5}


@dataclass(frozen=True)
class Chain:
    """A pinocchio model as flat arrays: joint ``i`` (1-based as in pinocchio; 0 is the universe) has type
    ``types[i]``, parent ``parents[i]``, placement ``placements[i]`` in its parent's frame and configuration
    index ``q_index[i]``; the probe frame hangs on joint ``frame_joint`` at ``frame_placement``; the URDF root
    lies at ``T_world_root``."""

    types: NDArray[np.int64]
    parents: NDArray[np.int64]
    placements: FloatArray
    q_index: NDArray[np.int64]
    frame_joint: int
    frame_placement: FloatArray
    T_world_root: FloatArray

    @classmethod
    def from_model(cls, model, frame_id: int, T_world_root: FloatArray) -> Chain | None:
        """The chain of ``model`` up to frame ``frame_id``, or None when a joint is not an axis-aligned 1-DoF
        joint (then the pinocchio path is used)."""
        n = model.njoints
        types = np.full(n, -1, np.int64)
        for i in range(1, n):
            t = _TYPES.get(model.joints[i].shortname())
            if t is None or model.joints[i].nq != 1 or model.joints[i].nv != 1:
                return None
            types[i] = t
        frame = model.frames[frame_id]
        return cls(
            types=types,
            parents=np.array(list(model.parents), np.int64),
            placements=np.array([m.homogeneous for m in model.jointPlacements], np.float64),
            q_index=np.array([-1] + [model.joints[i].idx_q for i in range(1, n)], np.int64),
            frame_joint=int(frame.parentJoint),
            frame_placement=np.array(frame.placement.homogeneous, np.float64),
            T_world_root=np.array(T_world_root, np.float64),
        )

    def fk_jacobian(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(T_world_probe, J)`` as :meth:`rus_gym.world.kinematics.RobotKinematics.fk_jacobian`."""
        T = np.empty((4, 4))
        J = np.zeros((6, len(q)))
        _fk_jacobian(self.types, self.parents, self.placements, self.q_index, self.frame_joint,
                     self.frame_placement, self.T_world_root, np.ascontiguousarray(q, np.float64),
                     np.empty((len(self.types), 4, 4)), T, J)
        return T, J


@numba.njit(cache=True, fastmath=False)
def _joint_motion(t: int, x: float, out: FloatArray) -> None:  # pragma: no cover - jit
    for a in range(4):
        for b in range(4):
            out[a, b] = 1.0 if a == b else 0.0
    if t < 3:
        out[t, 3] = x
        return
    c, s = math.cos(x), math.sin(x)
    if t == 3:  # about x
        out[1, 1] = c
        out[1, 2] = -s
        out[2, 1] = s
        out[2, 2] = c
    elif t == 4:  # about y
        out[0, 0] = c
        out[0, 2] = s
        out[2, 0] = -s
        out[2, 2] = c
    else:  # about z
        out[0, 0] = c
        out[0, 1] = -s
        out[1, 0] = s
        out[1, 1] = c


@numba.njit(cache=True, inline="always")
def revolute_column(J: FloatArray, c: int, ax: float, ay: float, az: float, rx: float, ry: float, rz: float
                    ) -> None:  # pragma: no cover - jit
    """Column ``c`` of a geometric Jacobian (rows: linear, angular velocity in world axes) for a revolute joint
    of unit axis ``a`` whose axis point lies at ``−r`` from the frame origin: ``[a × r; a]``. Inlined into each
    compiled kinematics kernel (this chain, the CSA's arm and the Panda's torque law)."""
    J[0, c] = ay * rz - az * ry
    J[1, c] = az * rx - ax * rz
    J[2, c] = ax * ry - ay * rx
    J[3, c] = ax
    J[4, c] = ay
    J[5, c] = az


@numba.njit(cache=True, fastmath=False)
def _fk_jacobian(types, parents, placements, q_index, frame_joint, frame_placement, T_world_root, q, oMi, T, J
                 ):  # pragma: no cover - jit
    """World pose of the probe frame into ``T`` and its LOCAL_WORLD_ALIGNED Jacobian (rows: linear, angular
    velocity of the frame origin in world axes) into ``J``; ``oMi`` is scratch (njoints × 4 × 4)."""
    n = types.shape[0]
    M = np.empty((4, 4))
    oMi[0] = T_world_root
    for i in range(1, n):
        _joint_motion(types[i], q[q_index[i]], M)
        oMi[i] = oMi[parents[i]] @ placements[i] @ M
    T[:, :] = oMi[frame_joint] @ frame_placement
    for r in range(6):
        for c in range(J.shape[1]):
            J[r, c] = 0.0
    i = frame_joint
    while i > 0:
        t = types[i]
        ax = t % 3
        wx, wy, wz = oMi[i, 0, ax], oMi[i, 1, ax], oMi[i, 2, ax]  # the joint axis in world axes
        c = q_index[i]
        if t < 3:
            J[0, c] = wx
            J[1, c] = wy
            J[2, c] = wz
        else:
            revolute_column(J, c, wx, wy, wz, T[0, 3] - oMi[i, 0, 3], T[1, 3] - oMi[i, 1, 3],
                            T[2, 3] - oMi[i, 2, 3])
        i = parents[i]


@numba.njit(cache=True, fastmath=False)
def log3(R: FloatArray) -> FloatArray:  # pragma: no cover - jit
    """Rotation vector of the rotation matrix ``R`` (the matrix logarithm; pinocchio's ``log3``), robust near 0
    and π."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(max((tr - 1.0) * 0.5, -1.0), 1.0)
    th = math.acos(c)
    vx, vy, vz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    w = np.empty(3)
    if th < 1e-4:  # θ/(2 sin θ) = ½ (1 + θ²/6 + …)
        k = 0.5 * (1.0 + th * th / 6.0)
        w[0], w[1], w[2] = k * vx, k * vy, k * vz
        return w
    if th < math.pi - 1e-3:
        k = th / (2.0 * math.sin(th))
        w[0], w[1], w[2] = k * vx, k * vy, k * vz
        return w
    # near π: the axis from the symmetric part (R = 2 a aᵀ − I at π), its sign from the antisymmetric part
    m = 0
    if R[1, 1] > R[m, m]:
        m = 1
    if R[2, 2] > R[m, m]:
        m = 2
    a = np.empty(3)
    a[m] = math.sqrt(max((R[m, m] - c) / (1.0 - c), 0.0))
    for j in range(3):
        if j != m:
            a[j] = (R[m, j] + R[j, m]) / (2.0 * (1.0 - c) * a[m])
    if a[0] * vx + a[1] * vy + a[2] * vz < 0.0:
        a = -a
    n = math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    for j in range(3):
        w[j] = th * a[j] / n
    return w


@numba.njit(cache=True)
def dls_step(J: FloatArray, e: FloatArray, damping: float, max_step: float) -> FloatArray:  # pragma: no cover
    """One damped least-squares step ``Jᵀ (J Jᵀ + λ² I)⁻¹ e`` with singularity-adaptive λ, clamped to
    ``max_step`` (see :func:`rus_gym.world.controllers.ik_dls`)."""
    JJ = J @ J.T
    det = np.linalg.det(JJ)
    w = np.sqrt(det) if det > 0.0 else 0.0
    lam2 = damping * damping
    if w < 1e-3:
        lam2 += (1.0 - w / 1e-3) * 0.05**2
    for i in range(JJ.shape[0]):
        JJ[i, i] += lam2
    dq = J.T @ np.linalg.solve(JJ, e)
    n = np.max(np.abs(dq)) if dq.size else 0.0
    if n > max_step:
        dq *= max_step / n
    return dq


@numba.njit(cache=True, fastmath=False)
def _pose_error(T: FloatArray, Tt: FloatArray, Rt: FloatArray, e: FloatArray
                ) -> tuple[float, float]:  # pragma: no cover - jit
    """``e`` = (p_t − p, log(R_t Rᵀ)) as :func:`rus_gym.world.controllers.pose_error`; returns its translation
    and rotation norms."""
    for r in range(3):
        e[r] = Tt[r, 3] - T[r, 3]
    e[3:] = log3(Rt @ T[:3, :3].copy().T)
    return (math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]),
            math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5]))


@numba.njit(cache=True, fastmath=False)
def ik_chain(types, parents, placements, q_index, frame_joint, frame_placement, T_world_root, Tt, q, lo, hi,
             max_iter, tol_position, tol_rotation, damping, max_step, mask):  # pragma: no cover - jit
    """:func:`rus_gym.world.controllers._ik_dls` compiled: returns ``(q, converged, position_error,
    rotation_error, iterations)``; ``q`` is overwritten. ``mask`` holds the joints IK may move."""
    nq = q.shape[0]
    for j in range(nq):
        q[j] = min(max(q[j], lo[j]), hi[j])
    oMi = np.empty((types.shape[0], 4, 4))
    T = np.empty((4, 4))
    J = np.zeros((6, nq))
    e = np.zeros(6)
    free = np.empty(nq, np.bool_)
    Rt = Tt[:3, :3].copy()
    it = 0
    for it in range(1, max_iter + 1):
        _fk_jacobian(types, parents, placements, q_index, frame_joint, frame_placement, T_world_root, q, oMi, T, J)
        ep, er = _pose_error(T, Tt, Rt, e)
        if ep < tol_position and er < tol_rotation:
            return q, True, ep, er, it - 1
        n_free = 0
        for j in range(nq):
            g = 0.0
            for r in range(6):
                g += J[r, j] * e[r]
            at_lo = q[j] <= lo[j] + 1e-9
            at_hi = q[j] >= hi[j] - 1e-9
            free[j] = mask[j] and not ((at_lo and g < 0.0) or (at_hi and g > 0.0))
            if free[j]:
                n_free += 1
        Jf = np.empty((6, n_free))
        k = 0
        for j in range(nq):
            if free[j]:
                Jf[:, k] = J[:, j]
                k += 1
        dq = dls_step(Jf, e, damping, max_step)
        k = 0
        for j in range(nq):
            if free[j]:
                q[j] = min(max(q[j] + dq[k], lo[j]), hi[j])
                k += 1
            else:
                q[j] = min(max(q[j], lo[j]), hi[j])
    _fk_jacobian(types, parents, placements, q_index, frame_joint, frame_placement, T_world_root, q, oMi, T, J)
    ep, er = _pose_error(T, Tt, Rt, e)
    return q, (ep < tol_position and er < tol_rotation), ep, er, it
