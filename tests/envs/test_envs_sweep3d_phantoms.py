"""RusSweep3D-v0 on the paper's phantoms: Huang's Kinect plan on a phantom, its target covered, the end-of-episode
volume metrics, the Sonix frame."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rus_gym  # noqa: F401
from policies.baselines import make_baseline
from rus_gym.anatomy import PHANTOM_IDS
from rus_gym.envs.plans.huang import camera_pose, plan_key
from rus_gym.envs.sweep3d import TARGETS, SweepEnv, _volume_metrics
from rus_gym.pipeline.huang import SONIX_FRAME, SONIX_SPACING

PHANTOM = "cirs_thyroid_074"


@pytest.fixture(scope="module")
def episode():
    """One sweep of the thyroid phantom with the paper's rule, at 2 cm/s (a short episode)."""
    env = gym.make("RusSweep3D-v0", subjects=PHANTOM, obs_mode="dict", scan_speed=0.02)
    obs, info = env.reset(seed=0)
    policy = make_baseline("two_sensor", env)
    infos, done = [], False
    while not done:
        action, _ = policy.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        infos.append(info)
        done = term or trunc
    yield env, infos
    env.close()


def test_the_phantom_is_the_task_with_its_window_and_target(episode):
    env, _ = episode
    task = env.unwrapped.task
    assert env.unwrapped.subject_id == PHANTOM_IDS[PHANTOM] and task.name == PHANTOM
    from rus_gym.anatomy.tissues import label

    thyroid = label("thyroid")
    assert task.target_lut[thyroid] and not task.target_lut[label("gelatine")] and not task.target_lut[label("blood")]
    assert TARGETS["cirs_lumbar_034"] == ("bone",) and "breast" in TARGETS["cirs_breast_073"]
    assert task.target_voxels.sum() > 1000


def test_the_kinect_looks_down_at_the_phantom_and_the_sweep_runs_along_it(episode):
    env, _ = episode
    task = env.unwrapped.task
    sc = task.scene
    T_cam = camera_pose(sc)
    up = sc.T_world_body[:3, 2]
    centre_b = (T_cam[:3, 3] - sc.T_world_body[:3, 3]) @ sc.T_world_body[:3, :3]
    # above the phantom's centre (the neck form is centred on the body origin), 0.6 m over its 6 cm top
    np.testing.assert_allclose(centre_b, [0.0, 0.0, 0.66], atol=0.01)
    assert T_cam[:3, 2] @ up < -0.999  # looking down
    P = task.path
    sweep = P[-1, :3, 3] - P[0, :3, 3]
    along = sc.T_world_body[:3, 1]  # the phantom's long axis (body y)
    assert np.linalg.norm(sweep) > 0.04
    assert abs(sweep @ along) / np.linalg.norm(sweep) > np.cos(np.deg2rad(10))
    assert (P[:, :3, 2] @ up < -0.8).all()  # V_p into the phantom
    # the α = 0.5 row: the sweep runs over the phantom's middle (x ≈ 0 in its frame)
    pb = (P[:, :3, 3] - sc.T_world_body[:3, 3]) @ sc.T_world_body[:3, :3]
    assert np.abs(pb[:, 0]).max() < 0.01
    # the plan's cache key is the phantom's, stable, and not the (failing) anatomy key of a virtual subject
    assert plan_key(PHANTOM_IDS[PHANTOM], sc, window=None) == plan_key(PHANTOM_IDS[PHANTOM], sc, window=None)


def test_the_phantom_episode_covers_its_target_with_both_forces_in_range(episode):
    _, infos = episode
    last = infos[-1]
    assert "termination" not in last
    assert last["final_coverage"] > 0.2
    assert last["final_empty_fraction"] < 0.02  # the rule keeps the face coupled: nothing under it left empty
    assert np.mean([i["forces_in_range"] for i in infos]) > 0.5
    assert max(i["force"] for i in infos) < 15.0


def test_the_end_of_episode_metrics_are_in_range_and_only_in_the_last_step(episode):
    env, infos = episode
    keys = ("final_empty_fraction", "final_dice", "final_intensity_rmse", "n_frames")
    assert all(k not in i for i in infos[:-1] for k in keys)
    last = infos[-1]
    assert 0.0 <= last["final_empty_fraction"] <= 1.0
    assert 0.0 < last["final_dice"] <= 1.0
    assert 0.0 < last["final_intensity_rmse"] < 60.0  # grey levels: speckle about a noise-free reference
    assert last["n_frames"] == len(infos) + 1
    names = {m.name for m in SweepEnv.key_metrics}
    assert {"mean_final_empty_fraction", "mean_final_dice", "mean_final_intensity_rmse", "mean_n_frames"} <= names


def test_uncoupled_scanlines_carry_no_data_in_the_empty_fraction(episode):
    """With every element marked uncoupled all target voxels are empty; with every one coupled none under the
    swept field of view is (the episode's own value lies between)."""
    env, infos = episode
    base = env.unwrapped
    kept = list(base._coupled)
    try:
        base._coupled = [np.zeros_like(c) for c in kept]
        none = _volume_metrics(base)
        base._coupled = [np.ones_like(c) for c in kept]
        every = _volume_metrics(base)
    finally:
        base._coupled = kept
    assert none["final_empty_fraction"] == 1.0 and np.isnan(none["final_intensity_rmse"])
    assert every["final_empty_fraction"] == 0.0
    assert none["target_voxels_swept"] == every["target_voxels_swept"] > 1000
    assert every["final_empty_fraction"] <= infos[-1]["final_empty_fraction"] <= none["final_empty_fraction"]


def test_the_sonix_frame_puts_the_pixels_where_the_observation_frame_has_them(episode):
    env, infos = episode
    base = env.unwrapped
    obs_frames = base.tracked_frames()
    sonix = base.tracked_frames(frame="sonix")
    assert sonix.images.shape == (len(infos) + 1, SONIX_FRAME[1], SONIX_FRAME[0]) and sonix.spacing == SONIX_SPACING
    probe = base.task.sim.probe
    T_world_probe = base.task.scene.T_world_probe()
    u, v = np.array([10, 244, 400]), np.array([0, 177, 355])
    x, z = (u - 0.5 * (SONIX_FRAME[0] - 1)) * SONIX_SPACING[0], (v + 0.5) * SONIX_SPACING[1]
    expected = np.c_[x, np.zeros(3), z] @ T_world_probe[:3, :3].T + T_world_probe[:3, 3]
    T = sonix.T_ref_image[-1]
    got = np.c_[u * SONIX_SPACING[0], v * SONIX_SPACING[1], np.zeros(3)] @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(got, expected, atol=1e-9)
    # the grey value at the centre column, mid-depth, is the observation frame's there (bilinear)
    r, c = probe.probe_to_pixel(x[1], z[1])
    img = obs_frames.images[-1]
    r0, c0 = int(np.floor(r)), int(np.floor(c))
    fr, fc = r - r0, c - c0
    ref = ((1 - fr) * (1 - fc) * img[r0, c0] + (1 - fr) * fc * img[r0, c0 + 1] + fr * (1 - fc) * img[r0 + 1, c0]
           + fr * fc * img[r0 + 1, c0 + 1])
    assert abs(sonix.images[-1, v[1], u[1]] - ref) < 0.6
    # beyond the 38 mm array (the Sonix field is 59 mm wide) there is no data
    assert np.isnan(sonix.images[:, :, :40]).all() and np.isnan(sonix.images[:, :, -40:]).all()
    # the paper's point-by-point frames: 2 mm apart along the path of the image origins
    sparse = base.tracked_frames(frame="sonix", spacing=0.002)
    s = np.linalg.norm(np.diff(sonix.T_ref_image[:, :3, 3], axis=0), axis=1)
    steps = np.linalg.norm(np.diff(sparse.T_ref_image[:, :3, 3], axis=0), axis=1)
    assert s.max() < 0.002  # every control step is shorter than the spacing: one frame per 2 mm
    assert len(sparse) == int(np.floor(s.sum() / 0.002)) + 1
    assert (steps < 0.002 + s.max() + 1e-9).all()


def test_bad_arguments_name_what_is_allowed(episode):
    env, _ = episode
    with pytest.raises(ValueError, match="image_size"):
        SweepEnv(subjects=PHANTOM, image_size=7)
    with pytest.raises(Exception, match="sonix"):
        env.unwrapped.tracked_frames(frame="sonic")
    with pytest.raises(ValueError, match="spacing"):
        env.unwrapped.tracked_frames(spacing=0.0)
