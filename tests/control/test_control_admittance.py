import numpy as np
import pytest

from rus_gym.control import AdmittanceController, admittance_step, compensated_pose


def test_steady_state_is_force_error_over_stiffness():
    c = AdmittanceController(m_d=1.0, b_d=60.0, k_d=100.0, f_ref=5.0)
    for _ in range(2000):
        dz = c.step(7.0, 0.005)
    assert dz == pytest.approx(2.0 / 100.0, rel=1e-6)  # retract when pressing too hard


def test_too_little_force_presses():
    c = AdmittanceController()
    dz = [c.step(2.0, 0.005) for _ in range(50)]
    assert dz[-1] < 0 and np.all(np.diff(dz) <= 1e-12)  # overdamped free response: monotone


def test_exact_discretisation_matches_analytic_step_response():
    m, b, k, F = 1.0, 60.0, 100.0, 3.0
    c = AdmittanceController(m_d=m, b_d=b, k_d=k, f_ref=0.0, max_offset=1.0)
    t_end, dt = 0.3, 0.01
    for _ in range(round(t_end / dt)):
        z = c.step(F, dt)
    # overdamped roots of m s^2 + b s + k
    r1, r2 = np.roots([m, b, k])
    A = F / k
    c1 = A * r2 / (r1 - r2)
    c2 = -A * r1 / (r1 - r2)
    analytic = A + c1 * np.exp(r1 * t_end) + c2 * np.exp(r2 * t_end)
    assert z == pytest.approx(analytic, rel=1e-9)


def test_closed_loop_with_tissue_converges_near_reference():
    c = AdmittanceController()
    k_tissue, depth0 = 1000.0, 0.012  # 12 N initially
    for _ in range(400):
        force = k_tissue * max(0.0, depth0 - c.delta_z)
        c.step(force, 0.005)
    force = k_tissue * (depth0 - c.delta_z)
    # steady state: F - 5 = K_d * dz and F = k (d0 - dz)
    expected = (k_tissue * depth0 + k_tissue * 5.0 / 100.0) / (1 + k_tissue / 100.0)
    assert force == pytest.approx(expected, rel=1e-3)
    assert abs(force - 5.0) < 1.0


def test_reset_and_clip():
    c = AdmittanceController(max_offset=0.01)
    for _ in range(500):
        c.step(100.0, 0.005)
    assert c.delta_z == pytest.approx(0.01)
    c.reset()
    assert c.delta_z == 0.0 and c.velocity == 0.0


def test_functional_form_equals_class():
    c = AdmittanceController(f_ref=0.0, max_offset=10.0)
    x = np.zeros(2)
    for f in (1.0, -2.0, 3.0):
        x = admittance_step(x, f, 0.01, 1.0, 60.0, 100.0)
        c.step(f, 0.01)
    assert x[0] == pytest.approx(c.delta_z)


def test_compensated_pose_eq13():
    p = np.array([0.1, 0.2, 0.3, 0.1, -0.2, 0.3])
    out = compensated_pose(p, 0.005)
    np.testing.assert_allclose(out, p + np.array([0, 0, 0.005, 0, 0, 0]), atol=1e-12)


@pytest.mark.parametrize("kw", [{"m_d": 0.0}, {"b_d": -1.0}, {"k_d": float("nan")}, {"max_offset": 0.0}])
def test_bad_parameters_named(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        AdmittanceController(**kw)


def test_bad_step_inputs():
    c = AdmittanceController()
    with pytest.raises(ValueError, match="dt"):
        c.step(1.0, 0.0)
    with pytest.raises(ValueError, match="force_measured"):
        c.step(float("nan"), 0.01)
