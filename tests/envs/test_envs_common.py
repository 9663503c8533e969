"""One parametrised battery over every registered rus_gym environment (as dm_control's suite test does):
API conformance, finite observations inside their spaces, determinism, reward = sum of its terms, clear
errors for bad actions, no shared memory between steps, pickling."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import rus_gym
from rus_gym.anatomy import subject_ids

IDS = [spec["id"] for spec in rus_gym.ENVIRONMENTS]
# a fixed test subject keeps the battery fast (one cached build)
KW = {"subjects": [subject_ids("test")[0]]} if IDS else {}


def _flatten(obs):
    if isinstance(obs, dict):
        return [np.asarray(v) for _, v in sorted(obs.items())]
    return [np.asarray(obs)]


def _rollout(env_id, seed, n, actions_seed=0, **kw):
    env = gym.make(env_id, **{**KW, **kw})
    rng = np.random.default_rng(actions_seed)
    obs, info = env.reset(seed=seed)
    traj = [(_flatten(obs), 0.0)]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        traj.append((_flatten(obs), r))
        if term or trunc:
            break
    env.close()
    return traj


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_checker(env_id):
    env = gym.make(env_id, **KW)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_checker(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, **KW)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env.unwrapped, warn=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_determinism_and_finite_in_space(env_id):
    a = _rollout(env_id, seed=3, n=25)
    b = _rollout(env_id, seed=3, n=25)
    assert len(a) == len(b)
    for (oa, ra), (ob, rb) in zip(a, b):
        assert ra == rb
        for x, y in zip(oa, ob):
            np.testing.assert_array_equal(x, y)
            assert np.all(np.isfinite(x))


@pytest.mark.parametrize("env_id", IDS)
def test_reward_is_sum_of_terms_and_info_signals(env_id):
    env = gym.make(env_id, **KW)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    for _ in range(10):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 3))
        assert env.observation_space.contains(obs)
        terms = {k: v for k, v in info.items() if k.startswith("reward_")}
        assert terms, "no reward terms in info"
        assert r == pytest.approx(sum(terms.values()), abs=1e-9)
        for key in ("mu0", "steering_angle", "force", "force_error", "progress", "image_quality"):
            assert np.isfinite(info[key]), key
        if term or trunc:
            break
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions(env_id):
    env = gym.make(env_id, **KW)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match="infinite"):
        env.step(np.array([0.0, np.inf, 0.0]))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5))
    _, _, _, _, info = env.step(np.array([3.0, -2.0, 0.5]))
    assert info["actions_clipped"] == 2
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_no_shared_memory_between_steps(env_id):
    env = gym.make(env_id, **KW)
    o0, _ = env.reset(seed=0)
    snap = [x.copy() for x in _flatten(o0)]
    o1, *_ = env.step(np.ones(3))
    o2, *_ = env.step(-np.ones(3))
    for x, s in zip(_flatten(o0), snap):
        np.testing.assert_array_equal(x, s)  # later steps did not write into an earlier observation
    for x, y in zip(_flatten(o1), _flatten(o2)):
        assert not np.shares_memory(x, y)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip(env_id):
    env = gym.make(env_id, **KW)
    env.reset(seed=5)
    env.step(np.zeros(3))
    clone = pickle.loads(pickle.dumps(env))
    a = np.array([0.3, -0.2, 0.1])
    o1, r1, *_ = env.step(a)
    o2, r2, *_ = clone.step(a)
    assert r1 == r2
    for x, y in zip(_flatten(o1), _flatten(o2)):
        np.testing.assert_array_equal(x, y)
    env.close()
    clone.close()


def test_unknown_env_id_suggests():
    with pytest.raises(gym.error.Error, match="RusCardiac"):
        gym.make("RusCardaic-v0")


def test_single_blas_limits_and_restores_the_blas_pools() -> None:
    """Env steps run with the OpenBLAS pools at one thread; the process's own counts come back afterwards."""
    from rus_gym.envs import _threads

    _threads.refresh()
    pools = _threads._pools or []
    before = [get() for _, get in pools]
    with _threads.single_blas():
        assert all(get() == 1 for _, get in pools)
    assert [get() for _, get in pools] == before
