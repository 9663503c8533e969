"""Tissue contact: force against indentation in the documented 0.5–3 N/mm range, F/T sensor, edge sensors."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from world_fixtures import torso_heightmap

from rus_gym.anatomy.volume import HeightMap
from rus_gym.geometry import roty, transform
from rus_gym.world import build_scene
from rus_gym.world.probes import EDGE_SENSOR_RANGE


def _phantom_block() -> HeightMap:
    """A flat 6 cm gel phantom block on the table (flat top from x ±0.12 m, y −0.5…−0.05 m)."""
    x = np.arange(-0.2, 0.2001, 0.005)
    y = np.arange(-0.6, 0.0501, 0.005)
    X, Y = np.meshgrid(x, y)
    z = np.where((np.abs(X) < 0.12) & (Y > -0.5) & (Y < -0.05), 0.06, 0.0)
    return HeightMap(z=z, x0=float(x[0]), y0=float(y[0]), dx=0.005, dy=0.005)


@functools.lru_cache(maxsize=8)
def _scene(probe: str, stiffness: float, flat: bool):
    hm = _phantom_block() if flat else torso_heightmap()
    return build_scene(hm, probe=probe, tissue_stiffness=stiffness, respiration_amplitude=0.0)


def _press(scene, depth: float, x: float = 0.0, y: float = -0.3, R_extra=None, periods: int = 40):
    scene.reset()
    p, n = scene.skin_surface(x, y)
    R = np.diag([1.0, -1.0, -1.0]) if R_extra is None else np.diag([1.0, -1.0, -1.0]) @ R_extra
    T = scene.T_world_body @ transform(R, p - depth * np.array([0.0, 0.0, 1.0]))
    for _ in range(periods):
        scene.set_probe_target(T)
        scene.step_control_period()
    indentation = -float(np.mean(scene.face_gap(64)))
    return indentation, scene.contact_force_normal()


@pytest.mark.parametrize("probe", ["phased", "linear", "convex"])
@pytest.mark.parametrize("stiffness", [800.0, 1500.0, 2500.0])
def test_force_is_linear_in_indentation_with_the_documented_stiffness(probe: str, stiffness: float) -> None:
    scene = _scene(probe, stiffness, True)
    forces, depths = [], []
    for cmd in (0.001, 0.002, 0.004, 0.006):
        delta, f = _press(scene, cmd)
        if probe == "convex":  # the arc's lowest line: its depth, not the face mean, is the indentation
            delta = -float(np.min(scene.face_gap(64)))
        depths.append(delta)
        forces.append(f)
    depths_a, forces_a = np.array(depths), np.array(forces)
    slope, intercept = np.polyfit(depths_a, forces_a, 1)
    assert 500.0 <= slope <= 3000.0  # 0.5–3 N/mm
    assert slope == pytest.approx(stiffness, rel=0.05)
    assert abs(intercept) < 0.05  # no force at zero indentation
    assert np.all(np.abs(forces_a - slope * depths_a - intercept) < 0.05)  # linear
    assert scene.warnings() == {}


def test_probe_pressed_on_the_torso_at_a_commanded_depth_reads_a_force_in_range() -> None:
    scene = _scene("phased", 1500.0, False)
    cmd = 0.004
    delta, f = _press(scene, cmd, x=0.03, y=-0.22)
    # the servos give a little: the tissue is indented by most of the command
    assert 0.6 * cmd < delta <= cmd + 2e-4
    assert 0.5e3 * delta <= f <= 3.0e3 * delta
    assert f == pytest.approx(1500.0 * delta, rel=0.15)  # curved skin: fitted-plane proxy within 15 %
    w = scene.probe_wrench()
    assert -w[2] == pytest.approx(f, rel=0.03)  # the F/T sensor reads the contact (tool weight compensated)
    assert np.linalg.norm(w[:2]) < 0.2 * f  # frictionless gel contact: little shear


def test_no_contact_reads_zero_force() -> None:
    scene = _scene("phased", 1500.0, False)
    scene.reset()
    for _ in range(5):
        scene.step_control_period()
    assert scene.contact_force_normal() == 0.0
    assert np.abs(scene.probe_wrench()).max() < 1e-3


def test_edge_force_sensors_see_the_tilt_of_the_linear_probe() -> None:
    scene = _scene("linear", 1500.0, True)
    _press(scene, 0.003)
    left, right = scene.edge_forces()
    assert left == pytest.approx(right, rel=0.02) and left > 0.1
    # tilt so that the +x (right) end of the array goes deeper
    _press(scene, 0.003, R_extra=roty(np.radians(-3.0)))
    left_t, right_t = scene.edge_forces()
    assert right_t > 1.5 * left_t
    assert np.all(scene.edge_forces() <= EDGE_SENSOR_RANGE)
    sid = scene.model.sensor("edge_force_left").id
    assert scene.model.sensor_cutoff[sid] == pytest.approx(9.8)


def test_edge_forces_on_a_probe_without_sensors_is_an_error() -> None:
    with pytest.raises(ValueError, match="linear"):
        _scene("phased", 1500.0, True).edge_forces()


def test_face_gap_reports_coupling_per_element() -> None:
    scene = _scene("linear", 1500.0, True)
    _press(scene, 0.0003, R_extra=roty(np.radians(-3.0)))
    gap = scene.face_gap(32)
    # one end indents, the other lifts off: the simulator couples only the indenting elements
    assert gap[-1] < 0 < gap[0]
    assert np.all(np.diff(gap) < 0)


def test_probe_wrench_equals_the_contact_forces_and_moments_about_the_face_centre() -> None:
    import mujoco

    scene = _scene("linear", 1500.0, True)
    _press(scene, 0.003, R_extra=roty(np.radians(-2.0)))
    m, d = scene.model, scene.data
    T = scene.T_world_probe()
    f_tot = np.zeros(3)
    t_tot = np.zeros(3)
    buf = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        mujoco.mj_contactForce(m, d, i, buf)
        frame = c.frame.reshape(3, 3)  # rows: contact normal (from geom1 to geom2) and tangents
        f_world = frame.T @ buf[:3]
        # the force acts on geom2 along +normal; flip it if the probe face is geom1
        on_probe = m.geom(c.geom2).name.startswith("probe_face")
        f_probe = f_world if on_probe else -f_world
        f_tot += f_probe
        t_tot += np.cross(c.pos - T[:3, 3], f_probe)
    w = scene.probe_wrench()
    assert np.allclose(w[:3], T[:3, :3].T @ f_tot, atol=0.02)
    assert np.allclose(w[3:], T[:3, :3].T @ t_tot, atol=2e-4)
    # the deeper right end (+x) pushes back harder: a moment about the probe y axis
    assert abs(w[4]) > 1e-3


def test_sensor_noise_comes_only_from_the_given_generator() -> None:
    scene = _scene("linear", 1500.0, True)
    _press(scene, 0.003)
    clean = scene.probe_wrench()
    assert np.array_equal(clean, scene.probe_wrench())
    a = np.array([scene.probe_wrench(np.random.default_rng(s)) for s in range(200)])
    b = scene.probe_wrench(np.random.default_rng(0))
    assert np.array_equal(a[0], b)
    assert np.std(a[:, 2]) == pytest.approx(0.05, rel=0.2)
    assert np.mean(a[:, 2]) == pytest.approx(clean[2], abs=0.02)
    e = np.array([scene.edge_forces(np.random.default_rng(s)) for s in range(200)])
    assert np.all((e >= 0) & (e <= EDGE_SENSOR_RANGE))
    assert np.std(e[:, 0]) > 0.03


def test_a_face_hovering_over_a_cliff_in_the_skin_feels_nothing() -> None:
    # the block's edge at x = 0.115-0.12 m is a 60 mm cliff in the heightmap: the plane fitted under the face centre
    # there stands almost vertical; a face over it 20 mm above the block top must not touch it, the same face
    # pressed 4 mm into the top beside the edge must
    scene = _scene("convex", 1500.0, True)
    R = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # the array along y, the beam down

    def force_at(x: float, z: float) -> float:
        scene.reset()
        T = scene.T_world_body @ transform(R, np.array([x, -0.3, z]))
        for _ in range(30):
            scene.set_probe_target(T)
            scene.step_control_period()
        return scene.contact_force_normal()

    assert force_at(0.115, 0.08) == 0.0  # 2.4 N before the proxies were parked
    assert force_at(0.10, 0.056) > 1.0
