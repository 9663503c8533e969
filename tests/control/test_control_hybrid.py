"""ARUS control (003_5c615332ef8e7054.txt II-E): the Cartesian impedance law, the hybrid PI force law over it
and the safety rules, in numpy and in closed loop in MuJoCo (Panda, linear probe, the simple ARUS phantom)."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.control.hybrid_force import (
    ARUS_FORCE_N,
    VS_FORCE_TOLERANCE_N,
    HybridForceImpedance,
    PIForceController,
    within_force_tolerance,
)
from rus_gym.control.safety import SafetyState
from rus_gym.geometry import rotx, transform


def test_named_constants_are_the_papers():
    assert ARUS_FORCE_N == 3.0
    assert VS_FORCE_TOLERANCE_N == (1.0, 5.0)
    np.testing.assert_array_equal(within_force_tolerance([0.99, 1.0, 3.0, 5.0, 5.01]), [0, 1, 1, 1, 0])
    with pytest.raises(ValueError, match="tolerance"):
        within_force_tolerance(3.0, (5.0, 1.0))


# --- the impedance law of II-E -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def panda_impedance():
    from rus_gym.world.controllers import CartesianImpedanceController
    from rus_gym.world.kinematics import RobotKinematics

    kin = RobotKinematics("panda", T_flange_probe=transform(t=[0.0, 0.0, 0.155]))
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785])
    return kin, CartesianImpedanceController(kin, q_null=q0), q0


def test_impedance_damping_is_critical(panda_impedance):
    _, ctrl, _ = panda_impedance
    np.testing.assert_allclose(ctrl.D, 2.0 * np.sqrt(ctrl.K))  # ζ = 1: D_cart = 2 √K_cart


def test_impedance_task_torque_is_stiffness_times_error(panda_impedance):
    kin, ctrl, q0 = panda_impedance
    T, J = kin.fk_jacobian(q0)
    assert np.allclose(ctrl.torque(q0, np.zeros(7), T), 0.0, atol=1e-9)  # at the target, at rest, at q_null
    Td = T.copy()
    Td[:3, 3] += [0.004, -0.002, 0.001]
    tau = ctrl.torque(q0, np.zeros(7), Td)
    p_e = np.concatenate([T[:3, 3] - Td[:3, 3], np.zeros(3)])
    np.testing.assert_allclose(tau, J.T @ (-ctrl.K @ p_e), atol=1e-9)
    # the wrench it exerts pulls the probe toward the target: F = −K p_e
    F = np.linalg.lstsq(J.T, tau, rcond=None)[0]
    np.testing.assert_allclose(F[:3], -ctrl.K[:3, :3] @ p_e[:3], atol=1e-6)


def test_impedance_damping_and_nullspace(panda_impedance):
    kin, ctrl, q0 = panda_impedance
    T, J = kin.fk_jacobian(q0)
    # a joint motion with no task-space velocity and no posture error gets only nullspace damping + Coriolis
    qd = np.linalg.svd(J)[2][-1] * 0.2  # J qd = 0
    tau = ctrl.torque(q0, qd, T)
    N = np.eye(7) - J.T @ np.linalg.pinv(J.T)
    expect = N @ (-2.0 * np.sqrt(ctrl.k_null) * qd) + kin.coriolis(q0, qd)
    np.testing.assert_allclose(tau, expect, atol=1e-6)
    # posture error alone: the nullspace torque exerts no wrench at the probe
    q1 = q0 + np.array([0.05, 0.0, -0.05, 0.0, 0.05, 0.0, 0.0])
    T1 = kin.fk(q1)
    tau = ctrl.torque(q1, np.zeros(7), T1)
    J1 = kin.fk_jacobian(q1)[1]
    assert np.linalg.norm(tau) > 0.1
    assert np.linalg.norm(np.linalg.pinv(J1.T) @ tau) < 1e-6


# --- the hybrid composition, numpy only ----------------------------------------------------------------


class _RecordingLaw:
    def __init__(self) -> None:
        self.targets: list[np.ndarray] = []

    def torque(self, q, qd, T_world_desired):
        self.targets.append(np.array(T_world_desired))
        return np.zeros(7)


def test_hybrid_runs_the_force_loop_at_its_own_rate():
    law = _RecordingLaw()
    h = HybridForceImpedance(law, force=PIForceController(f_desired=3.0))
    T_ref = transform(rotx(np.pi), [0.4, 0.0, 0.8])
    offsets = []
    for _ in range(100):  # 0.1 s at 1 kHz, a force sample every call
        h.torque(np.zeros(7), np.zeros(7), T_ref, 0.001, f_measured=1.0)
        offsets.append(h.offset)
    changes = np.count_nonzero(np.diff([0.0, *offsets]))
    assert changes == 3  # 30 Hz: t = 0, 33, 67 ms
    # Eq. 7-8: too little force → the target moves along the probe's z (down here), by the offset
    d = law.targets[-1][:3, 3] - T_ref[:3, 3]
    np.testing.assert_allclose(d, T_ref[:3, 2] * h.offset)
    assert h.offset > 0 and d[2] < 0
    np.testing.assert_array_equal(law.targets[-1][:3, :3], T_ref[:3, :3])


def test_hybrid_pause_backs_off_and_abort_returns_home():
    T0 = transform(rotx(np.pi), [0.4, 0.0, 0.9])
    h = HybridForceImpedance(T_initial=T0)
    T_ref = transform(rotx(np.pi), [0.4, 0.0, 0.8])
    for _ in range(10):
        h.update_force(2.0, 1 / 30)
    o = h.offset
    assert h.advancing and o > 0
    h.update_force(6.5, 1 / 30)
    assert h.state is SafetyState.PAUSE and not h.advancing
    assert h.offset == pytest.approx(o - h.retract_speed / 30)
    h.update_force(5.0, 1 / 30)  # still above the 4.8 N resume level: keep backing off
    assert h.state is SafetyState.PAUSE and h.offset < o - h.retract_speed / 30
    held = h.offset
    h.update_force(3.0, 1 / 30)  # resumed: the PI continues from where the pause left it (bumpless)
    assert h.state is SafetyState.OK and abs(h.offset - held) < 1e-3
    h.update_force(15.5, 1 / 30)
    assert h.state is SafetyState.ABORT
    np.testing.assert_array_equal(h.desired_pose(T_ref), T0)
    h.update_force(0.0, 1 / 30)
    assert h.state is SafetyState.ABORT  # latched until a new scan
    h.reset()
    assert h.advancing and h.offset == 0.0


def test_hybrid_bad_arguments():
    with pytest.raises(ValueError, match="force_period"):
        HybridForceImpedance(force_period=0.0)
    with pytest.raises(ValueError, match="impedance=None"):
        HybridForceImpedance().torque(np.zeros(7), np.zeros(7), np.eye(4), 0.001)
    with pytest.raises(ValueError, match="T_ref"):
        HybridForceImpedance().desired_pose(np.eye(3))
    with pytest.raises(ValueError, match="f_measured"):
        HybridForceImpedance().update_force(float("nan"), 0.03)


# --- closed loop in MuJoCo -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def phantom_scene():
    from rus_gym.anatomy.phantoms import phantom
    from rus_gym.world import build_scene

    s = phantom("arus_forearm_simple")
    sc = build_scene(s.heightmap, robot="panda", probe="linear", camera="eye_in_hand", respiration_amplitude=0.0)
    h = float(sc.skin_height(0.0, 0.0))
    T_ref = sc.T_world_body @ transform(rotx(np.pi), [0.0, 0.0, h - 0.001])  # 1 mm under the top face
    return sc, T_ref


def _run(sc, T_ref_of_t, h: HybridForceImpedance, seconds: float) -> tuple[np.ndarray, list[SafetyState]]:
    """The paper's rates: the force (F/T, compressive) and the PI at 30 Hz, the impedance torque at every
    physics step inside the scene (torque robot)."""
    forces, states = [], []
    for k in range(round(seconds / sc.control_period)):
        f = -float(sc.probe_wrench()[2])
        h.update_force(f, sc.control_period, in_contact=sc.contact_force_normal() > 0.0)
        sc.set_probe_target(h.desired_pose(T_ref_of_t(k * sc.control_period)))
        sc.step_control_period()
        forces.append(f)
        states.append(h.state)
    return np.array(forces), states


def test_closed_loop_settles_at_3_newton(phantom_scene):
    sc, T_ref = phantom_scene
    sc.reset_to_probe_pose(T_ref @ transform(t=[0.0, 0.0, -0.004]))
    h = HybridForceImpedance(force=PIForceController(f_desired=ARUS_FORCE_N))
    f, states = _run(sc, lambda t: T_ref, h, 12.0)
    last = f[-60:]  # the last 2 s
    assert abs(last.mean() - 3.0) < 0.06 and last.std() < 0.05
    assert f.max() < 3.3  # no overshoot beyond 10 %
    assert all(s is SafetyState.OK for s in states)
    assert sc.warnings() == {}


def test_closed_loop_pause_fires_above_6_newton(phantom_scene):
    sc, T_ref = phantom_scene
    sc.reset_to_probe_pose(T_ref @ transform(t=[0.0, 0.0, -0.004]))
    h = HybridForceImpedance(force=PIForceController(f_desired=8.0, k_i=4e-3))  # a set-point above the limit
    f, states = _run(sc, lambda t: T_ref, h, 10.0)
    first = states.index(SafetyState.PAUSE)
    assert f[first] > 6.0 and f[:first].max() <= 6.0
    assert SafetyState.OK in states[first:]  # it backed off below 4.8 N and continued
    assert f.max() < 7.0 and SafetyState.ABORT not in states


def test_closed_loop_abort_fires_above_15_newton_and_returns(phantom_scene):
    sc, T_ref = phantom_scene
    T_start = T_ref @ transform(t=[0.0, 0.0, -0.02])
    sc.reset_to_probe_pose(T_start)
    h = HybridForceImpedance(T_initial=T_start)

    def pressing(t: float) -> np.ndarray:  # the reference sinks 30 mm/s into the phantom (a subject moving up)
        return T_ref @ transform(t=[0.0, 0.0, min(0.03 * t, 0.045)])

    f, states = _run(sc, pressing, h, 4.0)
    assert SafetyState.PAUSE in states and SafetyState.ABORT in states
    k = states.index(SafetyState.ABORT)
    assert states.index(SafetyState.PAUSE) < k and f[k] > 15.0
    assert f[-10:].max() < 0.5  # lifted off
    np.testing.assert_allclose(sc.T_world_probe()[:3, 3], T_start[:3, 3], atol=0.003)
