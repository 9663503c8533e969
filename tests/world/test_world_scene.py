"""Scene construction: every robot × probe compiles and runs without MuJoCo warnings; argument checks."""

from __future__ import annotations

import numpy as np
import pytest
from world_fixtures import cached_scene, torso_heightmap

from rus_gym.anatomy.volume import HeightMap
from rus_gym.errors import UnknownNameError
from rus_gym.geometry import rotx, rotz, transform
from rus_gym.world import CONTROL_PERIOD, N_SUBSTEPS, PROBE_SHAPES, ROBOTS, build_scene


@pytest.mark.parametrize("probe", sorted(PROBE_SHAPES))
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_every_scene_steps_one_second_of_random_joint_targets_without_warnings(
    robot: str, probe: str
) -> None:
    scene = build_scene(torso_heightmap(), robot=robot, probe=probe)
    assert scene.model.opt.timestep * scene.n_substeps == pytest.approx(CONTROL_PERIOD)
    assert scene.n_substeps == (34 if scene.robot.actuation == "torque" else N_SUBSTEPS)
    assert 1.0 / scene.model.opt.timestep >= 500.0
    rng = np.random.default_rng(0)
    arm = slice(3, None) if scene.robot.mobile else slice(None)
    for _ in range(30):  # 30 control periods = 1 s
        q = scene.q_home.copy()
        q[arm] += rng.uniform(-0.25, 0.25, q[arm].shape)
        scene.set_joint_target(q)
        scene.step_control_period()
    assert scene.time == pytest.approx(1.0, abs=1e-9)
    assert scene.warnings() == {}
    assert np.all(np.isfinite(scene.data.qpos)) and np.all(np.isfinite(scene.data.qvel))
    # the servos (or the torque PD) follow: at rest the arm sits near its last target
    for _ in range(45):
        scene.step_control_period()
    assert np.abs(scene.q - scene.q_target).max() < 0.05


def test_scene_uses_a_real_subject_when_anatomy_is_available() -> None:
    anatomy = pytest.importorskip("rus_gym.anatomy")
    try:
        subject = anatomy.make_subject(0)
    except Exception as exc:  # the anatomy package is developed concurrently; its own tests judge it
        pytest.skip(f"rus_gym.anatomy.make_subject(0) is not usable right now: {exc!r}")
    scene = build_scene(subject.heightmap, keypoints=subject.keypoints)
    assert scene.keypoints is not None and scene.keypoints.shape == (17, 3)
    kw = scene.keypoints_world()
    assert np.allclose(kw[0] - scene.T_world_body[:3, 3], subject.keypoints[0], equal_nan=True)
    # the probe starts 5 cm above the subject's chest, pointing down
    T = scene.T_world_probe()
    p_body = (scene.T_body_world @ T)[:3, 3]
    assert p_body[2] - float(subject.heightmap.height_at(p_body[0], p_body[1])) == pytest.approx(
        0.05, abs=1e-3
    )
    assert (scene.T_body_world @ T)[2, 2] == pytest.approx(-1.0, abs=1e-3)


def test_home_pose_and_probe_frame_conventions() -> None:
    scene = cached_scene("ur5", "linear")
    scene.reset()
    T = scene.T_world_probe()
    # probe z (the beam) points down at the body; the face points are along the probe x
    assert T[2, 2] == pytest.approx(-1.0, abs=1e-3)
    pts = scene.probe_face_points(16)
    assert pts.shape == (16, 3)
    axis = pts[-1] - pts[0]
    assert np.linalg.norm(axis) == pytest.approx(PROBE_SHAPES["linear"].aperture, rel=1e-9)
    assert np.allclose(axis / np.linalg.norm(axis), T[:3, 0], atol=1e-9)
    assert np.allclose(scene.T_world_flange() @ scene.T_flange_probe, T)


def test_set_probe_target_moves_the_probe_there_within_a_few_periods() -> None:
    scene = cached_scene("ur5", "phased")
    scene.reset()
    T0 = scene.T_world_probe()
    T1 = T0.copy()
    T1[:3, 3] += np.array([0.02, -0.03, 0.01])
    T1[:3, :3] = T0[:3, :3] @ rotx(np.radians(8.0))
    for _ in range(20):
        scene.set_probe_target(T1)
        scene.step_control_period()
    T = scene.T_world_probe()
    assert np.linalg.norm(T[:3, 3] - T1[:3, 3]) < 1e-3
    assert np.degrees(np.arccos(np.clip((np.trace(T[:3, :3].T @ T1[:3, :3]) - 1) / 2, -1, 1))) < 0.5
    scene.reset()


def test_respiration_moves_the_skin_and_the_heightfield() -> None:
    hm = torso_heightmap()
    scene = build_scene(hm, respiration_amplitude=0.006, respiration_rate=0.25)
    h0 = float(scene.skin_height(0.0, -0.3))
    elev0 = float(scene.model.hfield_size[0, 2])
    for _ in range(60):  # 2 s: half a breath at 0.25 Hz → full inhalation
        scene.step_control_period()
    assert scene.respiration_offset() == pytest.approx(0.006, rel=1e-6)
    assert float(scene.skin_height(0.0, -0.3)) - h0 == pytest.approx(0.006, abs=2e-4)
    assert float(scene.model.hfield_size[0, 2]) > elev0
    # the flank (low skin) rises less than the chest
    assert float(scene.skin_height(0.16, -0.3)) - float(hm.height_at(0.16, -0.3)) < 0.004


@pytest.mark.parametrize(
    ("kwargs", "exc", "match"),
    [
        ({"robot": "ur10"}, UnknownNameError, "ur3_mobile"),
        ({"probe": "lineer"}, UnknownNameError, "did you mean 'linear'"),
        ({"camera": "ceiling"}, UnknownNameError, "bracket"),
        ({"tissue_stiffness": 5000.0}, ValueError, "tissue_stiffness"),
        ({"keypoints": np.zeros((5, 3))}, ValueError, "keypoints"),
        ({"T_world_body": np.ones((4, 4))}, ValueError, "T_world_body"),
    ],
)
def test_bad_arguments_raise_named_errors(kwargs: dict, exc: type, match: str) -> None:
    with pytest.raises(exc, match=match):
        build_scene(torso_heightmap(), **kwargs)


def test_heightmap_must_be_a_heightmap() -> None:
    with pytest.raises(TypeError, match="HeightMap"):
        build_scene(np.zeros((10, 10)))  # type: ignore[arg-type]


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0])
def test_body_frame_can_be_placed_anywhere_in_the_room(yaw_deg: float) -> None:
    hm = HeightMap(z=np.full((30, 30), 0.05), x0=-0.15, y0=-0.4, dx=0.01, dy=0.01)  # a flat phantom block
    T_wb = transform(rotz(np.radians(yaw_deg)), [0.3, 0.2, 0.8])
    scene = build_scene(hm, T_world_body=T_wb, probe="phased", respiration_amplitude=0.0)
    T = scene.T_world_probe()
    p_body = (scene.T_body_world @ T)[:3, 3]
    assert p_body[2] == pytest.approx(0.05 + 0.05, abs=1e-3)
    # press 4 mm into the block: the force follows the body frame wherever it is
    target = scene.T_world_body @ transform(np.diag([1.0, -1.0, -1.0]), [0.0, -0.2, 0.05 - 0.004])
    for _ in range(45):
        scene.set_probe_target(target)
        scene.step_control_period()
    gap = -float(np.mean(scene.face_gap(16)))
    assert scene.contact_force_normal() == pytest.approx(scene.tissue_stiffness * gap, rel=0.03)
    assert gap > 0.003


def test_keypoints_world_needs_keypoints() -> None:
    with pytest.raises(ValueError, match="keypoints"):
        cached_scene("ur5", "phased").keypoints_world()


@pytest.mark.parametrize("camera", ["eye_in_hand", "bracket", "joint4", "none"])
@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_every_camera_mount_compiles_and_has_a_pose(robot: str, camera: str) -> None:
    scene = build_scene(torso_heightmap(), robot=robot, probe="phased", camera=camera)
    if camera == "none":
        with pytest.raises(ValueError, match="no mounted camera"):
            scene.T_world_camera()
        return
    T = scene.T_world_camera()
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9)
    # the MuJoCo camera looks along the OpenCV +z of T_world_camera
    cam = scene.model.camera("rgbd").id
    mj_R = scene.data.cam_xmat[cam].reshape(3, 3)
    assert np.allclose(mj_R[:, 2], -R[:, 2], atol=1e-9)
    assert np.allclose(scene.data.cam_xpos[cam], T[:3, 3], atol=1e-9)
    if camera != "eye_in_hand":  # placed at build time to look at the body from the home pose
        to_body = scene.T_world_body[:3, 3] + np.array([0.0, -0.3, 0.1]) - T[:3, 3]
        assert R[:, 2] @ to_body / np.linalg.norm(to_body) > 0.99


def test_reset_to_probe_pose_and_respiration_phase() -> None:
    scene = build_scene(torso_heightmap(), respiration_amplitude=0.004, respiration_rate=0.25)
    p, _ = scene.skin_surface(0.02, -0.25)
    T = scene.T_world_body @ transform(np.diag([1.0, -1.0, -1.0]), p + np.array([0.0, 0.0, 0.02]))
    scene.reset_to_probe_pose(T, time=2.0)  # half a breath in: inhaled
    assert np.allclose(scene.T_world_probe(), T, atol=2e-4)  # the IK tolerance
    assert scene.time == 2.0 and scene.respiration_offset() == pytest.approx(0.004)
    far = T.copy()
    far[:3, 3] += [3.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="out of reach"):
        scene.reset_to_probe_pose(far)
    with pytest.raises(ValueError, match="time"):
        scene.reset(time=-1.0)


def test_position_control_tracks_a_30hz_sweep_closely() -> None:
    scene = build_scene(torso_heightmap(), respiration_amplitude=0.0)
    scene.reset()
    T0 = scene.T_world_probe()
    speed = 0.02  # m/s along the body, a brisk scan
    errors = []
    for k in range(60):
        T = T0.copy()
        T[1, 3] += speed * k * scene.control_period
        scene.set_probe_target(T)
        scene.step_control_period()
        if k > 10:
            errors.append(np.linalg.norm(scene.T_world_probe()[:3, 3] - T[:3, 3]))
    assert max(errors) < 1e-3  # the servos lag the 30 Hz targets by less than a millimetre
    assert scene.warnings() == {}


def test_cross3_is_bit_identical_to_numpy_cross() -> None:
    """The sensor read's scalar cross product rounds exactly as ``np.cross`` (trajectories stay identical)."""
    from rus_gym.world.sensors import _cross3

    rng = np.random.default_rng(0)
    for scale in (1e-6, 1.0, 1e6):
        for _ in range(500):
            a, b = rng.normal(size=3) * scale, rng.normal(size=3)
            np.testing.assert_array_equal(_cross3(a, b), np.cross(a, b))


def test_servo_between_sets_the_blend_of_two_accepted_targets_as_the_joint_target() -> None:
    """The control loop's interpolation (``servo_between``, unchecked) commands what ``set_joint_target`` of the
    same blend commands; the skin proxies it moves each period sit at the consecutive mocap ids it writes by
    slice."""
    scene = build_scene(torso_heightmap(), robot="ur5", probe="linear")
    q_from = scene.q_home.copy()
    q_to = q_from + np.linspace(-0.2, 0.2, len(q_from))
    scene.servo_between(q_from, q_to, 0.25)
    np.testing.assert_array_equal(scene.q_target, q_from + 0.25 * (q_to - q_from))
    np.testing.assert_array_equal(scene.data.ctrl[: len(q_from)], scene.q_target)
    fast = scene.q_target
    scene.set_joint_target(q_from + 0.25 * (q_to - q_from))
    np.testing.assert_array_equal(scene.q_target, fast)
    assert scene._proxy_slice is not None
    scene.step_control_period()
    ids = np.arange(scene._proxy_slice.start, scene._proxy_slice.stop)
    np.testing.assert_array_equal(scene.data.mocap_pos[ids], scene._proxy_pos)


@pytest.mark.parametrize("amplitude", [0.0, 0.01])
def test_face_gap_is_the_face_points_height_above_the_breathing_skin(amplitude: float) -> None:
    """The compiled ``face_gap`` against its definition: the world face points in the body frame, minus the skin
    height there (with respiration), on and off the heightmap."""
    scene = build_scene(torso_heightmap(), robot="ur5", probe="convex", respiration_amplitude=amplitude)
    rng = np.random.default_rng(3)
    arm = scene.q_home.copy()
    for k in range(6):
        scene.set_joint_target(arm + rng.uniform(-0.4, 0.4, arm.shape))
        for _ in range(k + 1):
            scene.step_control_period()
        pb = scene.probe_face_points(32) @ scene.T_body_world[:3, :3].T + scene.T_body_world[:3, 3]
        want = pb[:, 2] - scene.skin_height(pb[:, 0], pb[:, 1])
        np.testing.assert_allclose(scene.face_gap(32), want, rtol=0, atol=1e-12)
    assert scene.skin_scale() != 1.0 or amplitude == 0.0  # breathing was on where asked
