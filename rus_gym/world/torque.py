"""The torque robot's physics loop in compiled code: the Cartesian impedance law of ARUS (003_5c615332ef8e7054.txt
II-E) evaluated at every MuJoCo step, with no Python between the steps.

One control period is one call of :func:`run_torque_period`, a numba function that calls MuJoCo's C API
(``mj_step1`` / ``mj_step2`` from the ``libmujoco`` the Python bindings loaded) through ctypes: per physics step
``mj_step1`` computes the kinematics and the bias forces at the current state, :func:`impedance_torque` turns them
into the joint torques, they go to ``d.ctrl`` and ``mj_step2`` integrates — MuJoCo's documented split step for a
controller that needs the current state. The law takes its quantities from MuJoCo, not pinocchio (the two agree on
the arm; MuJoCo's also carry the probe's mass):

* the probe pose: the probe body's ``xpos`` / ``xmat`` (the frame :meth:`Scene.T_world_probe` reports);
* the 6×7 Jacobian at the probe origin from the hinge joints' world axes and anchors (``xaxis``, ``xanchor``:
  ``J_i = [a_i × (p − o_i); a_i]``; every arm joint is an ancestor of the probe);
* ``C(q, q̇) q̇ = qfrc_bias − qfrc_gravcomp``: MuJoCo's bias is Coriolis plus gravity, and the robot bodies'
  gravity compensation (the Franka's own, see :mod:`rus_gym.world.scene`) is exactly the gravity term.

Rate (our choice, written down): the Franka runs this law at 1 kHz; the Panda scene steps MuJoCo at
:data:`TORQUE_SUBSTEPS` × 30 Hz = 1020 Hz (the closest integer number of steps per 30 Hz period at or above the
Franka's 1 kHz), the law evaluated at every step. The position-servoed UR robots keep 510 Hz.
"""

from __future__ import annotations

import ctypes
import glob
import os
from typing import Any, Final

import mujoco
import numba
import numpy as np
from numpy.typing import NDArray

from rus_gym.world._chain import revolute_column

__all__ = ["TORQUE_SUBSTEPS", "TorqueLoop", "impedance_torque", "run_torque_period"]

FloatArray = NDArray[np.float64]

TORQUE_SUBSTEPS: Final = 34
"""Physics steps per 30 Hz control period of a torque robot: 34 × 30 Hz = 1020 Hz ≥ the Franka's 1 kHz."""


def _libmujoco() -> ctypes.CDLL:
    """The MuJoCo shared library the Python bindings loaded (dlopen of the same file returns the same copy)."""
    d = os.path.dirname(mujoco.__file__)
    paths = sorted(glob.glob(os.path.join(d, "libmujoco.so*")) + glob.glob(os.path.join(d, "libmujoco*.dylib")))
    if not paths:
        raise RuntimeError(f"libmujoco not found beside the mujoco bindings in {d}")
    return ctypes.CDLL(paths[0])


_LIB = _libmujoco()
_STEP_T = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.c_size_t)  # (const mjModel*, mjData*), as addresses
_mj_step1 = _STEP_T(("mj_step1", _LIB))
_mj_step2 = _STEP_T(("mj_step2", _LIB))


@numba.njit(cache=True, fastmath=False)
def impedance_torque(p: FloatArray, R: FloatArray, anchors: FloatArray, axes: FloatArray, q: FloatArray,
                     v: FloatArray, coriolis: FloatArray, p_d: FloatArray, R_d: FloatArray, K: FloatArray,
                     D: FloatArray, k_null: float, q_null: FloatArray, out: FloatArray) -> None:
    """ARUS II-E: ``τ = Jᵀ(−K p_e − D J q̇) + (I − Jᵀ(Jᵀ)⁺)(k_null (q_null − q) − 2√k_null q̇) + C q̇`` into ``out``.

    ``p``, ``R``: probe position and rotation; ``anchors``, ``axes`` (n×3): the hinge joints' world anchors and
    unit axes (the Jacobian's columns); ``K``, ``D``: the diagonal Cartesian stiffness and damping (6,);
    ``p_e = [p − p_d, xyz(q_d⁻¹ q_m) rotated to the world]`` (franka_ros, as
    :class:`~rus_gym.world.controllers.CartesianImpedanceController`). No allocations but the 6×6 solve's.
    """
    n = q.shape[0]
    J = np.empty((6, n))
    for i in range(n):
        revolute_column(J, i, axes[i, 0], axes[i, 1], axes[i, 2], p[0] - anchors[i, 0], p[1] - anchors[i, 1],
                        p[2] - anchors[i, 2])
    # orientation error: quaternion of R_err = R_dᵀ R (Shepperd), w ≥ 0, vector part rotated by R_d
    E = R_d.T @ R
    tr = E[0, 0] + E[1, 1] + E[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (E[2, 1] - E[1, 2]) / s, (E[0, 2] - E[2, 0]) / s, (E[1, 0] - E[0, 1]) / s
    elif E[0, 0] > E[1, 1] and E[0, 0] > E[2, 2]:
        s = 2.0 * np.sqrt(1.0 + E[0, 0] - E[1, 1] - E[2, 2])
        w, x, y, z = (E[2, 1] - E[1, 2]) / s, 0.25 * s, (E[0, 1] + E[1, 0]) / s, (E[0, 2] + E[2, 0]) / s
    elif E[1, 1] > E[2, 2]:
        s = 2.0 * np.sqrt(1.0 + E[1, 1] - E[0, 0] - E[2, 2])
        w, x, y, z = (E[0, 2] - E[2, 0]) / s, (E[0, 1] + E[1, 0]) / s, 0.25 * s, (E[1, 2] + E[2, 1]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + E[2, 2] - E[0, 0] - E[1, 1])
        w, x, y, z = (E[1, 0] - E[0, 1]) / s, (E[0, 2] + E[2, 0]) / s, (E[1, 2] + E[2, 1]) / s, 0.25 * s
    if w < 0.0:
        x, y, z = -x, -y, -z
    f = np.empty(6)
    for k in range(3):
        f[k] = p[k] - p_d[k]
        f[3 + k] = R_d[k, 0] * x + R_d[k, 1] * y + R_d[k, 2] * z
    # task wrench −K p_e − D J q̇
    for k in range(6):
        jv = 0.0
        for i in range(n):
            jv += J[k, i] * v[i]
        f[k] = -K[k] * f[k] - D[k] * jv
    # nullspace: u = k_null (q_null − q) − 2√k_null q̇;  N u = u − Jᵀ (J Jᵀ + ε I)⁻¹ J u
    dn = 2.0 * np.sqrt(k_null)
    u = np.empty(n)
    for i in range(n):
        u[i] = k_null * (q_null[i] - q[i]) - dn * v[i]
    A = np.empty((6, 6))
    b = np.empty(6)
    for r in range(6):
        acc = 0.0
        for i in range(n):
            acc += J[r, i] * u[i]
        b[r] = acc
        for c in range(r + 1):
            acc = 0.0
            for i in range(n):
                acc += J[r, i] * J[c, i]
            A[r, c] = acc
            A[c, r] = acc
        A[r, r] += 1e-10
    # Cholesky of the SPD 6×6 J Jᵀ + ε I, then two triangular solves: y = (J Jᵀ + ε I)⁻¹ J u
    L = np.zeros((6, 6))
    for r in range(6):
        for c in range(r + 1):
            acc = A[r, c]
            for k in range(c):
                acc -= L[r, k] * L[c, k]
            if r == c:
                L[r, r] = np.sqrt(max(acc, 1e-300))
            else:
                L[r, c] = acc / L[c, c]
    y = np.empty(6)
    for r in range(6):
        acc = b[r]
        for k in range(r):
            acc -= L[r, k] * y[k]
        y[r] = acc / L[r, r]
    for r in range(5, -1, -1):
        acc = y[r]
        for k in range(r + 1, 6):
            acc -= L[k, r] * y[k]
        y[r] = acc / L[r, r]
    for i in range(n):
        t = coriolis[i] + u[i]
        for k in range(6):
            t += J[k, i] * (f[k] - y[k])
        out[i] = t


@numba.njit(cache=True)
def _joint_pd(q: FloatArray, v: FloatArray, q_target: FloatArray, kp: FloatArray, out: FloatArray) -> None:
    for i in range(q.shape[0]):
        out[i] = kp[i] * (q_target[i] - q[i]) - 2.0 * np.sqrt(kp[i] * 0.5) * v[i]


@numba.njit(cache=True)
def run_torque_period(step1: Any, step2: Any, m_addr: int, d_addr: int, n_steps: int, cartesian: bool,
                      qpos: FloatArray, qvel: FloatArray, ctrl: FloatArray, xpos: FloatArray, xmat: FloatArray,
                      xanchor: FloatArray, xaxis: FloatArray, qfrc_bias: FloatArray, qfrc_gravcomp: FloatArray,
                      qadr: NDArray[np.int64], vadr: NDArray[np.int64], jnt_ids: NDArray[np.int64],
                      probe_body: int, p_d: FloatArray, R_d: FloatArray, K: FloatArray, D: FloatArray,
                      k_null: float, q_null: FloatArray, q_target: FloatArray, kp: FloatArray,
                      ctrl_lo: FloatArray, ctrl_hi: FloatArray, torque_lim: FloatArray) -> None:
    """``n_steps`` physics steps of the torque robot: per step ``mj_step1``, the torque law on the fresh state
    (:func:`impedance_torque` toward ``(p_d, R_d)`` when ``cartesian``, else the joint PD toward ``q_target``),
    limited to ``±torque_lim`` and the actuators' ``ctrlrange``, then ``mj_step2``. The arrays are the MjData's
    own buffers (views), so MuJoCo's writes are seen here without copies."""
    n = qadr.shape[0]
    q = np.empty(n)
    v = np.empty(n)
    cor = np.empty(n)
    anchors = np.empty((n, 3))
    axes = np.empty((n, 3))
    tau = np.empty(n)
    p = np.empty(3)
    R = np.empty((3, 3))
    for _ in range(n_steps):
        step1(m_addr, d_addr)
        for i in range(n):
            q[i] = qpos[qadr[i]]
            v[i] = qvel[vadr[i]]
        if cartesian:
            for i in range(n):
                cor[i] = qfrc_bias[vadr[i]] - qfrc_gravcomp[vadr[i]]
                j = jnt_ids[i]
                for k in range(3):
                    anchors[i, k] = xanchor[j, k]
                    axes[i, k] = xaxis[j, k]
            for k in range(3):
                p[k] = xpos[probe_body, k]
                for c in range(3):
                    R[k, c] = xmat[probe_body, 3 * k + c]
            impedance_torque(p, R, anchors, axes, q, v, cor, p_d, R_d, K, D, k_null, q_null, tau)
        else:
            _joint_pd(q, v, q_target, kp, tau)
        for i in range(n):
            t = min(max(tau[i], -torque_lim[i]), torque_lim[i])
            ctrl[i] = min(max(t, ctrl_lo[i]), ctrl_hi[i])
        step2(m_addr, d_addr)


class TorqueLoop:
    """Binds :func:`run_torque_period` to one scene's MjModel/MjData and impedance gains (built once per scene)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, joint_names: list[str], probe_body: int,
                 K: FloatArray, D: FloatArray, k_null: float, q_null: FloatArray, kp: FloatArray,
                 torque_limit: FloatArray | None):
        m = model
        jids = [m.joint(nm).id for nm in joint_names]
        for j in jids:
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                raise ValueError(f"joint {m.joint(j).name!r} is not a hinge; the torque loop needs a hinge arm")
            b = int(m.jnt_bodyid[j])
            a = probe_body
            while a not in (0, b):
                a = int(m.body_parentid[a])
            if a != b:
                raise ValueError(f"joint {m.joint(j).name!r} is not an ancestor of the probe body")
        if m.nu != len(jids) or any(int(m.actuator_trnid[i, 0]) != jids[i] for i in range(m.nu)):
            raise ValueError("the torque loop needs one motor per arm joint, in joint order")
        self.model, self.data = model, data  # addresses read per call: a pickled copy has its own MjData
        self._qadr = np.array([m.jnt_qposadr[j] for j in jids], dtype=np.int64)
        self._vadr = np.array([m.jnt_dofadr[j] for j in jids], dtype=np.int64)
        self._jids = np.array(jids, dtype=np.int64)
        self._probe_body = int(probe_body)
        self._K = np.ascontiguousarray(np.diag(K) if np.ndim(K) == 2 else K, dtype=np.float64)
        self._D = np.ascontiguousarray(np.diag(D) if np.ndim(D) == 2 else D, dtype=np.float64)
        self._k_null = float(k_null)
        self._q_null = np.ascontiguousarray(q_null, dtype=np.float64)
        self._kp = np.ascontiguousarray(kp, dtype=np.float64)
        self._lo = np.ascontiguousarray(m.actuator_ctrlrange[:, 0], dtype=np.float64)
        self._hi = np.ascontiguousarray(m.actuator_ctrlrange[:, 1], dtype=np.float64)
        self._lim = (np.full(len(jids), np.inf) if torque_limit is None
                     else np.ascontiguousarray(torque_limit, dtype=np.float64))
        self._p_d = np.zeros(3)
        self._R_d = np.eye(3)

    def run(self, n_steps: int, T_target: FloatArray | None, q_target: FloatArray) -> None:
        """``n_steps`` physics steps toward the Cartesian ``T_target`` (impedance), or the joint PD toward
        ``q_target`` when ``T_target`` is None."""
        d = self.data
        cartesian = T_target is not None
        if T_target is not None:
            self._p_d[:] = T_target[:3, 3]
            self._R_d[:] = T_target[:3, :3]
        run_torque_period(_mj_step1, _mj_step2, int(self.model._address), int(d._address), int(n_steps), cartesian,
                          d.qpos, d.qvel, d.ctrl, d.xpos, d.xmat, d.xanchor, d.xaxis, d.qfrc_bias,
                          d.qfrc_gravcomp, self._qadr, self._vadr, self._jids, self._probe_body, self._p_d,
                          self._R_d, self._K, self._D, self._k_null, self._q_null,
                          np.ascontiguousarray(q_target, dtype=np.float64), self._kp, self._lo, self._hi,
                          self._lim)
