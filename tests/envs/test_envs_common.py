"""One parametrised battery over every registered rus_gym environment (as dm_control's suite test does), read
from each env's own spaces and declarations — adding a row to ``rus_gym.ENVIRONMENTS`` adds it here:

both env checkers, finite observations inside their spaces, determinism, reward = sum of its terms, every
declared signal in ``info`` and finite, clear errors for NaN / infinite / wrong-shape actions, clipping, no
shared memory between steps, pickling, vector envs, the declared baselines, and 1,000 random steps."""

from __future__ import annotations

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import rus_gym
from policies.baselines import make_baseline
from rus_gym.anatomy import subject_ids
from rus_gym.envs.base import RusEnv

IDS = [spec["id"] for spec in rus_gym.ENVIRONMENTS]
# a fixed test subject keeps the battery fast (one cached build per env)
KW = {"subjects": [subject_ids("test")[0]]}


def _flatten(obs):
    if isinstance(obs, dict):
        return [np.asarray(v) for _, v in sorted(obs.items())]
    return [np.asarray(obs)]


def _make(env_id, **kw):
    return gym.make(env_id, **{**KW, **kw})


def _shape(env):
    return tuple(env.action_space.shape)


def _rollout(env_id, seed, n, actions_seed=0, **kw):
    env = _make(env_id, **kw)
    rng = np.random.default_rng(actions_seed)
    obs, info = env.reset(seed=seed)
    traj = [(_flatten(obs), 0.0)]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, _shape(env)))
        traj.append((_flatten(obs), r))
        if term or trunc:
            break
    env.close()
    return traj


@pytest.mark.parametrize("env_id", IDS)
def test_declarations(env_id):
    """Every env declares what policies, evaluation and these tests read."""
    env = _make(env_id)
    base = env.unwrapped
    assert isinstance(base, RusEnv)
    assert base.signals and base.key_metrics and base.baselines
    names = [s.name for s in base.signals]
    assert len(set(names)) == len(names)
    assert {"force", "image_quality"} <= set(names)
    assert base.key_metrics[0].better in ("higher", "lower")
    assert "random" in base.baseline_names()
    n_act = _shape(env)[0]
    for feature, index in base.law_components.items():
        assert feature in base.feature_names and 0 <= index < n_act
    for b in base.baselines:
        assert set(b.keeps) <= set(base.law_components)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_checker(env_id):
    env = _make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_sb3_checker(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = _make(env_id)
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
def test_reward_is_sum_of_terms_and_declared_signals_are_reported(env_id):
    env = _make(env_id)
    env.reset(seed=0)
    declared = [s.name for s in env.unwrapped.signals]
    rng = np.random.default_rng(1)
    for _ in range(10):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, _shape(env)))
        assert env.observation_space.contains(obs)
        terms = {k: v for k, v in info.items() if k.startswith("reward_")}
        assert terms, "no reward terms in info"
        assert r == pytest.approx(sum(terms.values()), abs=1e-9)
        for key in declared:
            assert key in info and np.isfinite(float(info[key])), key
        if term or trunc:
            break
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_are_named_and_out_of_range_ones_clipped(env_id):
    env = _make(env_id)
    env.reset(seed=0)
    n = _shape(env)[0]
    nan = np.zeros(n)
    nan[0] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        env.step(nan)
    inf = np.zeros(n)
    inf[-1] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        env.step(inf)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(n + 2))
    big = np.zeros(n)
    big[0], big[-1] = 3.0, -2.0
    _, _, _, _, info = env.step(big)
    assert info["actions_clipped"] == 2
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_no_shared_memory_between_steps(env_id):
    env = _make(env_id)
    o0, _ = env.reset(seed=0)
    snap = [x.copy() for x in _flatten(o0)]
    o1, *_ = env.step(np.ones(_shape(env)))
    o2, *_ = env.step(-np.ones(_shape(env)))
    for x, s in zip(_flatten(o0), snap):
        np.testing.assert_array_equal(x, s)  # later steps did not write into an earlier observation
    for x, y in zip(_flatten(o1), _flatten(o2)):
        assert not np.shares_memory(x, y)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_pickle_round_trip(env_id):
    env = _make(env_id)
    env.reset(seed=5)
    env.step(np.zeros(_shape(env)))
    clone = pickle.loads(pickle.dumps(env))
    a = np.random.default_rng(2).uniform(-0.5, 0.5, _shape(env))
    o1, r1, *_ = env.step(a)
    o2, r2, *_ = clone.step(a)
    assert r1 == r2
    for x, y in zip(_flatten(o1), _flatten(o2)):
        np.testing.assert_array_equal(x, y)
    env.close()
    clone.close()


@pytest.mark.parametrize("env_id", IDS)
def test_vector_env_steps_like_single_envs(env_id):
    """A two-env sync vector env gives each sub-env the trajectory the single env gives with its seed."""
    venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="sync", **KW)
    obs, _ = venv.reset(seed=[4, 5])
    acts = np.random.default_rng(0).uniform(-1, 1, (3, 2, *venv.single_action_space.shape))
    rewards = []
    for a in acts:
        obs, r, *_ = venv.step(a)
        rewards.append(r)
    venv.close()
    for k, seed in enumerate((4, 5)):
        env = _make(env_id)
        env.reset(seed=seed)
        single = [env.step(a[k])[1] for a in acts]
        env.close()
        assert single == [r[k] for r in rewards]


@pytest.mark.parametrize("env_id", IDS)
def test_declared_baselines_run(env_id):
    env = _make(env_id, obs_mode="dict")
    for b in env.unwrapped.baselines:
        policy = make_baseline(b.name, env, seed=0)
        obs, _ = env.reset(seed=0)
        for _ in range(3):
            action, _ = policy.predict(obs)
            assert env.action_space.contains(action)
            obs, *_ = env.step(action)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_a_thousand_random_steps(env_id):
    env = _make(env_id, obs_mode="features")
    env.reset(seed=11)
    rng = np.random.default_rng(11)
    steps = 0
    while steps < 1000:
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, _shape(env)))
        steps += 1
        assert np.isfinite(r) and env.observation_space.contains(obs)
        if term or trunc:
            env.reset()
    env.close()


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
