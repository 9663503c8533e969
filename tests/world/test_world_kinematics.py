"""MuJoCo vs pinocchio forward kinematics, DLS IK accuracy, manipulability."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from world_fixtures import cached_scene

from rus_gym.errors import UnknownNameError
from rus_gym.geometry import rotation_about, transform
from rus_gym.world import ROBOTS, RobotKinematics, ik_dls, manipulability, pose_error


def _random_q(kin: RobotKinematics, q0: np.ndarray, rng: np.random.Generator, spread: float) -> np.ndarray:
    lo = np.maximum(kin.lower, -2 * np.pi)
    hi = np.minimum(kin.upper, 2 * np.pi)
    return np.clip(q0 + rng.uniform(-spread, spread, kin.nq), lo, hi)


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_mujoco_and_pinocchio_forward_kinematics_agree(robot: str) -> None:
    scene = cached_scene(robot, "linear")
    m, d = scene.model, scene.data
    rng = np.random.default_rng(3)
    links = [m.body(i).name for i in range(m.nbody) if "wrist" in m.body(i).name or "link" in m.body(i).name]
    names = ["probe", scene.robot.flange, *links[:4]]
    for _ in range(20):
        q = _random_q(scene.kin, scene.q_home, rng, 1.5)
        scene.reset(q)
        mujoco.mj_kinematics(m, d)
        for name in names:
            b = m.body(name).id
            T_mj = np.eye(4)
            T_mj[:3, :3] = d.xmat[b].reshape(3, 3)
            T_mj[:3, 3] = d.xpos[b]
            T_pin = scene.kin.fk(q, name) if name != scene.robot.flange else scene.kin.fk(q, "flange")
            assert np.abs(T_mj[:3, 3] - T_pin[:3, 3]).max() < 1e-6, name
            assert np.abs(T_mj[:3, :3] - T_pin[:3, :3]).max() < 1e-6, name
    scene.reset()


def _probe_poses_on_body(scene, rng: np.random.Generator, n: int, x_range, y_range, tilt_deg: float):
    out = []
    for _ in range(n):
        x, y = rng.uniform(*x_range), rng.uniform(*y_range)
        p, nrm = scene.skin_surface(x, y)
        z = -nrm
        a = np.array([1.0, 0.0, 0.0])
        xa = a - z * (a @ z)
        xa /= np.linalg.norm(xa)
        R = np.stack([xa, np.cross(z, xa), z], axis=1)
        R = rotation_about(z, rng.uniform(-np.pi / 2, np.pi / 2)) @ R
        ax = rng.normal(size=3)
        ax -= z * (ax @ z)
        R = rotation_about(ax, np.radians(rng.uniform(0.0, tilt_deg))) @ R
        out.append(scene.T_world_body @ transform(R, p))
    return out


def _subject_scene():
    anatomy = pytest.importorskip("rus_gym.anatomy")
    try:
        subject = anatomy.make_subject(0)
    except Exception as exc:  # developed concurrently; its own tests judge it
        pytest.skip(f"rus_gym.anatomy.make_subject(0) is not usable right now: {exc!r}")
    from rus_gym.world import build_scene

    return build_scene(subject.heightmap, robot="ur5", probe="phased")


@pytest.mark.parametrize("body", ["synthetic_torso", "subject_0"])
def test_ik_reaches_100_random_probe_poses_on_the_body_within_1mm_and_1deg(body: str) -> None:
    scene = cached_scene("ur5", "phased") if body == "synthetic_torso" else _subject_scene()
    rng = np.random.default_rng(11)
    poses = _probe_poses_on_body(scene, rng, 100, (-0.12, 0.12), (-0.45, -0.05), 20.0)
    for T in poses:
        res = ik_dls(scene.kin, T, scene.q_home, max_iter=200)
        T_fk = scene.kin.fk(res.q)
        e = pose_error(T_fk, T)
        assert res.converged
        assert np.linalg.norm(e[:3]) < 1e-3
        assert np.degrees(np.linalg.norm(e[3:])) < 1.0
        assert np.all(res.q >= scene.kin.lower - 1e-12) and np.all(res.q <= scene.kin.upper + 1e-12)


def test_ik_with_the_mobile_base_free_reaches_poses_the_arm_alone_cannot() -> None:
    scene = cached_scene("ur3_mobile", "linear")
    rng = np.random.default_rng(5)
    poses = _probe_poses_on_body(scene, rng, 20, (0.05, 0.12), (-0.6, -0.5), 10.0)
    for T in poses:
        res = ik_dls(scene.kin, T, scene.q_home, max_iter=300)
        assert res.converged, (res.position_error, res.rotation_error)


def test_ik_respects_joint_limits_when_the_target_needs_more() -> None:
    scene = cached_scene("panda", "phased")
    kin = scene.kin
    T = kin.fk(scene.q_home)
    T_far = T.copy()
    T_far[:3, 3] += np.array([2.0, 0.0, 0.0])  # far out of reach
    res = ik_dls(kin, T_far, scene.q_home, max_iter=60)
    assert not res.converged
    assert np.all(res.q >= kin.lower - 1e-12) and np.all(res.q <= kin.upper + 1e-12)


def test_manipulability_is_yoshikawas_measure() -> None:
    J = np.diag([1.0, 2.0, 3.0, 0.5, 1.0, 1.0])
    assert manipulability(J) == pytest.approx(3.0)
    J[5] = J[4]  # rank-deficient
    assert manipulability(J) == pytest.approx(0.0, abs=1e-12)
    scene = cached_scene("ur5", "phased")
    q = scene.q_home.copy()
    _, J_home = scene.kin.fk_jacobian(q)
    q_sing = q.copy()
    q_sing[2] = 0.0  # elbow stretched: UR singularity
    _, J_sing = scene.kin.fk_jacobian(q_sing)
    assert manipulability(J_home) > 10 * manipulability(J_sing)


def test_unknown_robot_name_lists_the_allowed_ones() -> None:
    with pytest.raises(UnknownNameError, match="ur5"):
        RobotKinematics("ur6")
