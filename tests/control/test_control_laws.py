import numpy as np
import pytest

from rus_gym.control import (
    CoordinationMode,
    PIForceController,
    SafetyMonitor,
    SafetyState,
    adjusted_position,
    coordinate,
    two_sensor_adjustment,
)
from rus_gym.control.two_sensor import D_MAX, THETA_MAX


def test_coordination_force_first():
    c = coordinate(9.0, 0.002, 0.3, True)
    assert c.mode is CoordinationMode.FORCE_PRIORITY and c.delta_phi == 0.0 and c.delta_z == 0.002
    c = coordinate(5.0, 0.001, 0.3, True)
    assert c.mode is CoordinationMode.FORCE_AND_IMAGE
    assert c.delta_phi == pytest.approx(np.deg2rad(2.0))  # clipped step
    c = coordinate(5.0, 0.001, -0.01, True)
    assert c.delta_phi == pytest.approx(-0.01)
    c = coordinate(5.0, 0.001, 0.3, False)
    assert c.mode is CoordinationMode.FORCE_ONLY and c.delta_phi == 0.0
    with pytest.raises(ValueError, match="phi"):
        coordinate(5.0, 0.0, float("nan"), True)


def test_safety_thresholds_and_latch():
    s = SafetyMonitor()
    assert s.update(5.9) is SafetyState.OK
    assert s.update(6.1) is SafetyState.PAUSE
    assert s.update(5.5) is SafetyState.PAUSE  # hysteresis: resume below 4.8 N
    assert s.update(4.0) is SafetyState.OK
    assert s.update(15.5) is SafetyState.ABORT
    assert s.update(0.0) is SafetyState.ABORT  # latched
    s.reset()
    assert s.update(0.0) is SafetyState.OK
    with pytest.raises(ValueError, match="abort_force"):
        SafetyMonitor(pause_force=10, abort_force=5)


def test_safety_pause_timeout_aborts_and_a_resume_restarts_the_clock():
    s = SafetyMonitor(max_pause_s=0.1)
    assert s.update(6.5, 0.04) is SafetyState.PAUSE and s.paused_s == 0.0  # the pause starts here
    assert s.update(5.5, 0.04) is SafetyState.PAUSE and s.paused_s == pytest.approx(0.04)
    assert s.update(4.0, 0.04) is SafetyState.OK and s.paused_s == 0.0  # resumed: the clock restarts
    for _ in range(3):
        assert s.update(6.5, 0.04) is SafetyState.PAUSE
    assert s.update(6.5, 0.04) is SafetyState.ABORT and s.abort_reason == "pause_timeout"
    assert s.update(0.0, 0.04) is SafetyState.ABORT  # latched like the force abort
    s.reset()
    assert s.abort_reason is None and s.update(16.0, 0.04) is SafetyState.ABORT and s.abort_reason == "force"
    assert SafetyMonitor().update(6.5) is SafetyState.PAUSE  # without max_pause_s no time step is needed
    with pytest.raises(ValueError, match="dt=None"):
        SafetyMonitor(max_pause_s=1.0).update(6.5)
    with pytest.raises(ValueError, match="max_pause_s=0"):
        SafetyMonitor(max_pause_s=0)


def test_two_sensor_rule():
    assert two_sensor_adjustment(4.5, 4.5).d == 0.0
    both_low = two_sensor_adjustment(1.0, 1.0)
    assert both_low.d == pytest.approx(D_MAX) and both_low.theta == 0.0
    both_high = two_sensor_adjustment(7.0, 6.0)
    assert both_high.d == pytest.approx(-D_MAX)
    left_light = two_sensor_adjustment(2.0, 4.5)
    assert left_light.theta == pytest.approx(THETA_MAX) and left_light.d == 0.0
    right_light = two_sensor_adjustment(4.5, 2.0)
    assert right_light.theta == pytest.approx(-THETA_MAX)
    small = two_sensor_adjustment(3.4, 3.9)  # just below band on the left, 0.5 N difference
    assert 0 < small.theta < THETA_MAX
    left_heavy = two_sensor_adjustment(6.0, 4.5)
    assert left_heavy.theta < 0


def test_pi_force_controller():
    c = PIForceController()
    assert c.step(3.0, 0.01) == 0.0
    out = c.step(2.0, 0.01)  # 1 N too little → press (positive along the beam)
    assert out == pytest.approx(2e-4 + 1e-3 * 0.01)
    assert c.step(2.0, 0.01, in_contact=False) == 0.0
    assert c.step(3.0, 0.01) == 0.0  # integral was reset out of contact
    # closed loop with a spring tissue reaches the desired force (integral action)
    c.reset()
    k, depth = 800.0, 0.0
    for _ in range(3000):
        depth = max(0.0, 0.001 + c.step(k * depth, 0.005)) if depth > 0 else 0.001 + c.step(0.0, 0.005)
    assert k * depth == pytest.approx(3.0, abs=0.05)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # beam pointing down
    np.testing.assert_allclose(adjusted_position([0, 0, 0.1], T, 0.002), [0, 0, 0.098])
