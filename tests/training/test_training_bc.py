"""Behaviour cloning before RL (``training.bc``, ``training.train --bc-expert``): the returns, the cloning of a
known expert, the run's records, and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

from policies.registry import register_policy, unregister_policy
from training.bc import Demonstrations, collect, discounted_returns, fit
from training.config import TrainConfig
from training.train import main


class PendulumPD:
    """A known expert on Pendulum-v1: torque = −(2·sin θ + 0.3·θ̇), clipped to ±2 (a function of the
    observation (cos θ, sin θ, θ̇) only)."""

    def __init__(self, env):
        self.action_space = env.action_space

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        x = np.asarray(obs, dtype=np.float64)
        one = x.ndim == 1
        x = x.reshape(-1, 3)
        u = np.clip(-(2.0 * x[:, 1] + 0.3 * x[:, 2]), -2.0, 2.0)[:, None].astype(np.float32)
        return (u[0] if one else u), state


@pytest.fixture
def pd_expert():
    register_policy("test_pendulum_pd", PendulumPD)
    yield "test_pendulum_pd"
    unregister_policy("test_pendulum_pd")


def _hp(tmp_path: Path) -> Path:
    entry = {"normalize": True, "n_steps": 64, "batch_size": 64, "n_epochs": 1, "policy_kwargs": {"net_arch": [32, 32]}}
    path = tmp_path / "tiny.yml"
    path.write_text(yaml.safe_dump({"Pendulum-v1": entry}))
    return path


def test_discounted_returns_stop_at_episode_ends():
    r = np.array([[1.0, 1.0], [1.0, 2.0], [1.0, 3.0]])
    d = np.array([[False, False], [True, False], [False, False]])
    g = discounted_returns(r, d, 0.5)
    # env 0: an episode of two steps, then one of one; env 1: one unfinished episode (bootstrapped from 0)
    assert np.allclose(g[:, 0], [1.5, 1.0, 1.0])
    assert np.allclose(g[:, 1], [1.0 + 0.5 * 2.0 + 0.25 * 3.0, 2.0 + 0.5 * 3.0, 3.0])


def test_collect_records_what_the_policy_sees_and_the_experts_actions(pd_expert):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2), gamma=0.9)
    venv.seed(0)
    expert = PendulumPD(venv)
    demos = collect(venv, expert, 401)  # rounded up to whole vector steps
    assert demos.obs.shape == (201, 2, 3) and demos.actions.shape == (201, 2, 1)
    assert demos.rewards.shape == demos.dones.shape == (201, 2)
    assert demos.dones[199].all() and not demos.dones[:199].any()  # the 200-step time limit
    assert len(demos.episode_returns) == 2 and all(r < 0 for r in demos.episode_returns)
    # the actions are the expert's of the raw observation, the recorded observation is the normalised one
    raw = venv.unnormalize_obs(demos.obs[5])
    assert np.allclose(demos.actions[5], expert.predict(raw)[0], atol=1e-4)
    assert np.allclose(demos.obs[5], venv.normalize_obs(raw), atol=1e-5)
    assert abs(float(demos.obs.reshape(-1, 3).mean(axis=0)[2])) < 0.5  # normalised with the final statistics
    with pytest.raises(ValueError, match="bc_timesteps=0"):
        collect(venv, expert, 0)


def test_fit_clones_a_known_expert_and_its_values(pd_expert):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2), gamma=0.9)
    venv.seed(1)
    demos = collect(venv, PendulumPD(venv), 4000)
    model = PPO("MlpPolicy", venv, policy_kwargs={"net_arch": [32, 32]}, gamma=0.9, seed=0, device="cpu")
    before = fit(model, demos, epochs=0)
    record = fit(model, demos, epochs=40)
    sd = record["expert_action_sd"][0]
    assert record["val_action_rmse"][0] < 0.15 * sd < before["val_action_rmse"][0]
    assert record["train_loss"][-1] < record["train_loss"][0]


def test_train_clones_then_trains_and_records_it(pd_expert, tmp_path):
    out = tmp_path / "run"
    assert main(["--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "128", "--n-envs", "2", "--vec", "dummy",
                 "--hyperparams", str(_hp(tmp_path)), "--eval-freq", "0", "--out", str(out), "--no-progress",
                 "--bc-expert", pd_expert, "--bc-timesteps", "2000"]) == 0
    record = json.loads((out / "bc.json").read_text())
    assert record["expert"] == pd_expert and record["steps"] == 2000 and record["expert_episodes"] == 10
    assert (out / "bc_model.zip").is_file() and (out / "bc_vecnormalize.pkl").is_file()
    config = yaml.safe_load((out / "config.yaml").read_text())["config"]
    assert config["bc_expert"] == pd_expert and config["bc_timesteps"] == 2000
    status = json.loads((out / "status.json").read_text())
    assert status["num_timesteps"] == 128 and status["train_time_s"] >= record["wall_s"]

    # export carries the cloning record (and can ship the cloned policy itself)
    from training.export import export_run

    meta = json.loads((export_run(out, "Pendulum-v1/ppo/bc", zoo_dir=tmp_path / "zoo", which="bc") / "meta.json")
                      .read_text())
    assert meta["model"] == "bc" and meta["behaviour_cloning"]["expert"] == pd_expert
    assert meta["behaviour_cloning"]["steps"] == 2000 and "train_loss" not in meta["behaviour_cloning"]

    # the cloned model acts as the expert (through its normaliser, as eval.compare loads it)
    from policies.registry import resolve_policy

    env = gym.make("Pendulum-v1")
    cloned = resolve_policy(str(out / "bc_model.zip"), env, "Pendulum-v1")
    obs, _ = env.reset(seed=3)
    err = []
    for _ in range(100):
        a = cloned.predict(obs, deterministic=True)[0]
        err.append(float(a[0] - PendulumPD(env).predict(obs)[0][0]))
        obs, *_ = env.step(a)
    assert np.sqrt(np.mean(np.square(err))) < 0.1  # 0.03 here; torque range ±2


def test_bad_cloning_arguments_say_what_is_wrong(tmp_path):
    from training.config import load_hyperparams

    h = load_hyperparams("ppo", "Pendulum-v1", None, _hp(tmp_path))
    base = {"algo": "ppo", "env_id": "Pendulum-v1", "env_kwargs": {}, "hyperparams": h, "hyperparams_file": "x",
            "timesteps": 10, "n_envs": 1, "seed": 0, "out": str(tmp_path)}
    with pytest.raises(ValueError, match="bc_timesteps=0 is not valid"):
        TrainConfig(**base, bc_expert="moruss")
    with pytest.raises(ValueError, match="needs bc_expert"):
        TrainConfig(**base, bc_timesteps=100)
    with pytest.raises(ValueError, match="one way"):
        TrainConfig(**base, bc_expert="moruss", bc_timesteps=100, init_from="m.zip")
    from rus_gym.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="no_such_expert"):
        main(["--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "64", "--n-envs", "1", "--vec", "dummy",
              "--hyperparams", str(_hp(tmp_path)), "--eval-freq", "0", "--out", str(tmp_path / "r"),
              "--no-progress", "--bc-expert", "no_such_expert", "--bc-timesteps", "100"])


def test_demonstrations_of_dict_observations_are_refused():
    from stable_baselines3.common.vec_env import DummyVecEnv

    class DictEnv(gym.Wrapper):
        def __init__(self, env):
            super().__init__(env)
            self.observation_space = gym.spaces.Dict({"features": env.observation_space})

    venv = DummyVecEnv([lambda: DictEnv(gym.make("Pendulum-v1"))])
    with pytest.raises(ValueError, match="Box observations"):
        collect(venv, None, 10)
    assert isinstance(Demonstrations, type)
