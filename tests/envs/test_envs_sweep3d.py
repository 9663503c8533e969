"""RusSweep3D-v0 specifics: Huang's plan on a simulated Kinect capture, the two-sensor rule in closed loop,
tracked frames for reconstruction."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rus_gym  # noqa: F401
from policies.baselines import make_baseline
from rus_gym.anatomy import subject_ids
from rus_gym.pipeline.reconstruct import VoxelGrid, empty_fraction, reconstruct_pnn

SUBJECT = subject_ids("test")[0]


@pytest.fixture(scope="module")
def episodes():
    """One full sweep per baseline on the same subject and seed."""
    out = {}
    for name in ("two_sensor", "rigid"):
        env = gym.make("RusSweep3D-v0", subjects=[SUBJECT], obs_mode="dict")
        obs, info = env.reset(seed=0)
        policy = make_baseline(name, env)
        infos = []
        done = False
        while not done:
            action, _ = policy.predict(obs)
            obs, _, term, trunc, info = env.step(action)
            infos.append(info)
            done = term or trunc
        out[name] = (env, infos)
    yield out
    for env, _ in out.values():
        env.close()


def test_the_plan_sweeps_along_the_forearm_with_the_beam_into_the_skin(episodes):
    env, _ = episodes["two_sensor"]
    task = env.unwrapped.task
    sc = task.scene
    P = task.path
    kp = sc.keypoints_world()
    axis = kp[9] - kp[7]  # left elbow -> wrist
    sweep = P[-1, :3, 3] - P[0, :3, 3]
    assert np.linalg.norm(sweep) > 0.05
    assert abs(sweep @ axis) / (np.linalg.norm(sweep) * np.linalg.norm(axis)) > np.cos(np.deg2rad(20))
    up = sc.T_world_body[:3, 2]
    assert (P[:, :3, 2] @ up < -0.8).all()  # V_p into the skin
    assert (np.abs(P[:, :3, 0] @ (sweep / np.linalg.norm(sweep))) < 0.2).all()  # the array across the sweep
    steps = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.001, atol=2e-4)  # equal arc length


def test_the_two_sensor_rule_balances_the_sensors_and_fits_the_probe_better_than_rigid(episodes):
    """Huang's Fig. 12 finding in its cause: with the force feedback the face fits the skin (higher coupling)
    and the two edge forces are balanced; without it one edge lifts."""
    stats = {}
    for name, (_, infos) in episodes.items():
        left = np.array([i["force_left"] for i in infos])
        right = np.array([i["force_right"] for i in infos])
        stats[name] = {"coupling": np.mean([i["coupling"] for i in infos]),
                       # relative imbalance of the edge forces, |L − R| / (L + R)
                       "imbalance": np.mean(np.abs(left - right) / np.maximum(left + right, 1e-3)),
                       "max_force": max(i["force"] for i in infos)}
        assert "termination" not in infos[-1]
        assert 0.0 < infos[-1]["final_coverage"] <= 1.0
    assert stats["two_sensor"]["coupling"] > stats["rigid"]["coupling"] + 0.05
    # Fig. 12: without the feedback a block of the target under the swept face is left empty (uncoupled lines)
    empty = {name: infos[-1]["final_empty_fraction"] for name, (_, infos) in episodes.items()}
    assert empty["two_sensor"] < 0.01 and empty["rigid"] > empty["two_sensor"] + 0.02
    assert stats["two_sensor"]["imbalance"] < 0.5 * stats["rigid"]["imbalance"]
    assert stats["two_sensor"]["max_force"] < 15.0


def test_tracked_frames_place_the_pixels_where_the_simulator_imaged_them(episodes):
    env, infos = episodes["two_sensor"]
    base = env.unwrapped
    frames = base.tracked_frames()
    assert len(frames) == len(infos) + 1  # the reset frame and one per step
    probe = base.task.sim.probe
    T_world_probe = base.task.scene.T_world_probe()
    rows, cols = np.array([0, 40, 127]), np.array([5, 64, 120])
    x, z = probe.pixel_to_probe(rows, cols)
    expected = (np.c_[x, np.zeros(3), z] @ T_world_probe[:3, :3].T) + T_world_probe[:3, 3]
    s = frames.spacing[0]
    T = frames.T_ref_image[-1]
    got = (np.c_[cols * s, rows * s, np.zeros(3)] @ T[:3, :3].T) + T[:3, 3]
    np.testing.assert_allclose(got, expected, atol=1e-9)
    # the running count of imaged target voxels is the grid's
    assert base._n_filled == int(base._filled.sum()) and infos[-1]["final_coverage"] == base._coverage_fraction()
    grid = VoxelGrid.around(frames, 0.001)
    vol = reconstruct_pnn(frames, grid)
    assert empty_fraction(vol) < 0.9


def test_image_quality_is_the_target_seen_and_coupling_is_reported_beside_it(episodes):
    """``image_quality`` is the share of the frame's pixels that show the target visibly (the frame's labels and
    visibility), not the face's coupling, which ``coupling`` reports."""
    env, infos = episodes["two_sensor"]
    u = env.unwrapped
    fr = u._frame
    seen = fr.visible & u.task.target_lut[fr.labels]
    assert infos[-1]["image_quality"] == pytest.approx(seen.mean())
    q = np.array([i["image_quality"] for i in infos])
    c = np.array([i["coupling"] for i in infos])
    new = np.array([i["new_target_voxels"] for i in infos])
    assert np.all(q[new > 0] > 0) and np.all(q <= 1.0)
    assert abs(q.mean() - c.mean()) > 0.1  # two measures, not one
