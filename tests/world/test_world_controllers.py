"""Cartesian impedance (Panda, ARUS II-E), planar base navigation, position-based Cartesian control."""

from __future__ import annotations

import numpy as np
import pytest
from world_fixtures import cached_scene, torso_heightmap

from rus_gym.geometry import rotx, transform
from rus_gym.world import BaseNavigator, CartesianImpedanceController, build_scene


def test_panda_impedance_controller_pulls_the_probe_to_the_target() -> None:
    scene = cached_scene("panda", "linear")
    scene.reset()
    T0 = scene.T_world_probe()
    T1 = T0.copy()
    T1[:3, 3] += np.array([0.03, 0.02, -0.02])
    T1[:3, :3] = T0[:3, :3] @ rotx(np.radians(5.0))
    scene.set_probe_target(T1)
    for _ in range(45):  # 1.5 s
        scene.step_control_period()
    T = scene.T_world_probe()
    assert np.linalg.norm(T[:3, 3] - T1[:3, 3]) < 2e-3
    ang = np.arccos(np.clip((np.trace(T[:3, :3].T @ T1[:3, :3]) - 1) / 2, -1, 1))
    assert np.degrees(ang) < 1.0
    assert scene.warnings() == {}


def test_impedance_is_compliant_in_contact_force_follows_stiffness_times_offset() -> None:
    scene = build_scene(torso_heightmap(), robot="panda", probe="phased", respiration_amplitude=0.0)
    x, y = 0.02, -0.2
    p, _ = scene.skin_surface(x, y)
    R = np.diag([1.0, -1.0, -1.0])
    # target 10 mm inside the skin: tissue (1.5 N/mm) and the 800 N/m Cartesian spring share the offset
    T = scene.T_world_body @ transform(R, p - np.array([0.0, 0.0, 0.010]))
    scene.set_probe_target(T)
    for _ in range(60):
        scene.step_control_period()
    gap = -float(np.mean(scene.face_gap(32)))
    f = scene.contact_force_normal()
    k_cart, k_tissue = 800.0, scene.tissue_stiffness
    assert f == pytest.approx(k_tissue * gap, rel=0.15)
    # series springs: the tissue takes k_cart / (k_cart + k_tissue) of the offset
    assert gap == pytest.approx(0.010 * k_cart / (k_cart + k_tissue), rel=0.25)


def test_impedance_torque_terms() -> None:
    scene = cached_scene("panda", "phased")
    kin = scene.kin
    ctrl = CartesianImpedanceController(
        kin, stiffness_translation=500.0, stiffness_rotation=20.0, nullspace_stiffness=0.0
    )
    q = scene.q_home
    T = kin.fk(q)
    # at the target and at rest: no torque
    assert np.abs(ctrl.torque(q, np.zeros(7), T)).max() < 1e-9
    # a pure position offset: τ = Jᵀ (−K p_e) with p_e = p_m − p_d
    Td = T.copy()
    Td[:3, 3] += np.array([0.01, 0.0, 0.0])
    _, J = kin.fk_jacobian(q)
    tau = ctrl.torque(q, np.zeros(7), Td)
    assert np.allclose(tau, J.T @ np.array([5.0, 0, 0, 0, 0, 0]), atol=1e-9)
    # the nullspace torque does not move the probe: J (Jᵀ)⁺ … projector leaves no task-space force
    null_dir = np.linalg.svd(J)[2][-1]  # the 7-DoF arm's one-dimensional nullspace
    ctrl_null = CartesianImpedanceController(
        kin,
        stiffness_translation=0.0,
        stiffness_rotation=0.0,
        nullspace_stiffness=10.0,
        q_null=q + 0.2 * null_dir,
    )
    tau_n = ctrl_null.torque(q, np.zeros(7), T)
    assert np.allclose(tau_n, 10.0 * 0.2 * null_dir, atol=1e-6)
    assert np.abs(np.linalg.pinv(J.T) @ tau_n).max() < 1e-8
    with pytest.raises(ValueError, match="stiffness_translation"):
        CartesianImpedanceController(kin, stiffness_translation=-1.0)


def test_base_navigator_reaches_a_goal_pose() -> None:
    nav = BaseNavigator()
    pose = np.array([0.0, 0.0, 0.0])
    goal = np.array([1.2, -0.6, np.pi / 2])
    dt = 1 / 30
    for _ in range(30 * 30):
        v, w = nav.command(pose, goal)
        assert abs(v) <= nav.v_max + 1e-12 and abs(w) <= nav.omega_max + 1e-12
        pose = nav.step(pose, goal, dt)
    assert np.hypot(*(pose[:2] - goal[:2])) < 0.01
    assert abs((pose[2] - goal[2] + np.pi) % (2 * np.pi) - np.pi) < np.radians(3.0)
    with pytest.raises(ValueError, match="k_beta"):
        BaseNavigator(k_beta=1.0)


def test_mobile_base_follows_the_navigator_in_the_scene() -> None:
    scene = cached_scene("ur3_mobile", "linear")
    scene.reset()
    nav = BaseNavigator()
    goal = scene.q_home[:3] + np.array([0.0, -0.3, 0.0])
    for _ in range(150):
        scene.set_base_target(nav.step(scene.q_target[:3], goal, scene.control_period))
        scene.step_control_period()
    assert np.abs(scene.q[:2] - goal[:2]).max() < 0.02
    assert scene.warnings() == {}


def test_set_base_target_is_only_for_the_mobile_robot() -> None:
    with pytest.raises(ValueError, match="ur3_mobile"):
        cached_scene("ur5", "phased").set_base_target([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="pose"):
        cached_scene("ur3_mobile", "linear").set_base_target([0.0, 0.0])


def test_compiled_impedance_law_equals_the_python_controller() -> None:
    """rus_gym.world.torque.impedance_torque (MuJoCo's axes/anchors for J) is the controller's τ_d."""
    import mujoco

    from rus_gym.world.torque import impedance_torque

    scene = cached_scene("panda", "phased")
    ctrl = CartesianImpedanceController(scene.kin, nullspace_stiffness=10.0)
    m, d = scene.model, scene.data
    rng = np.random.default_rng(3)
    jids = np.array([m.joint(n).id for n in scene.kin.joint_names()])
    for _ in range(5):
        q = scene.q_home + rng.normal(0.0, 0.2, 7)
        v = rng.normal(0.0, 0.5, 7)
        scene.reset(q)
        d.qvel[:] = v
        mujoco.mj_forward(m, d)
        T = scene.T_world_probe()
        Td = T.copy()
        Td[:3, 3] += rng.normal(0.0, 0.02, 3)
        Td[:3, :3] = T[:3, :3] @ rotx(rng.uniform(-0.5, 0.5))
        cor = scene.kin.coriolis(q, v)
        out = np.empty(7)
        impedance_torque(T[:3, 3].copy(), T[:3, :3].copy(), d.xanchor[jids].copy(), d.xaxis[jids].copy(), q, v,
                         cor, Td[:3, 3].copy(), Td[:3, :3].copy(), np.diag(ctrl.K).copy(), np.diag(ctrl.D).copy(),
                         ctrl.k_null, ctrl.q_null, out)
        np.testing.assert_allclose(out, ctrl.torque(q, v, Td), rtol=1e-9, atol=1e-9)
        # MuJoCo's C(q, q̇) q̇ (bias less gravity compensation) is pinocchio's plus the probe's share
        mj_cor = d.qfrc_bias[scene._vadr] - d.qfrc_gravcomp[scene._vadr]
        assert np.abs(mj_cor - cor).max() < 0.3 * np.abs(cor).max() + 1e-3
    scene.reset()


def test_panda_scene_runs_the_torque_law_at_1khz_and_a_pickled_copy_steps_its_own_data() -> None:
    import pickle

    scene = build_scene(torso_heightmap(), robot="panda", probe="linear", respiration_amplitude=0.0)
    assert scene.n_substeps == 34 and 1.0 / scene.model.opt.timestep >= 1000.0
    T1 = scene.T_world_probe()
    T1[:3, 3] += [0.02, 0.0, 0.01]
    scene.set_probe_target(T1)
    clone = pickle.loads(pickle.dumps(scene))
    q0 = scene.q
    for _ in range(30):
        clone.step_control_period()
    np.testing.assert_array_equal(scene.q, q0)  # the original did not move
    assert np.linalg.norm(clone.T_world_probe()[:3, 3] - T1[:3, 3]) < 2e-3
    assert clone.time == pytest.approx(1.0)
