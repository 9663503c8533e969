"""``--init-from`` / ``--init-new-features``: a new run from a trained model, also after the observation grew."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from rus_gym.errors import CorruptFileError, UnknownNameError
from training.train import main


class PendulumPlusEnv(PendulumEnv):
    """Pendulum with one more observation value at index 1, the last torque: (cos θ, torque, sin θ, θ̇)."""

    features = SimpleNamespace(names=("cos_theta", "last_torque", "sin_theta", "theta_dot"))

    def __init__(self, **kw):
        super().__init__(**kw)
        high = np.array([1.0, 2.0, 1.0, 8.0], np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self._u = 0.0

    def _plus(self, obs):
        return np.array([obs[0], self._u, obs[1], obs[2]], np.float32)

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        self._u = 0.0
        return self._plus(obs), info

    def step(self, u):
        obs, r, te, tr, info = super().step(u)
        self._u = float(np.clip(np.asarray(u).reshape(-1)[0], -2, 2))
        return self._plus(obs), r, te, tr, info


if "TrainingPendulumPlus-v0" not in gym.registry:
    gym.register("TrainingPendulumPlus-v0", entry_point=f"{__name__}:PendulumPlusEnv", max_episode_steps=200)


def _hp(tmp_path: Path) -> Path:
    entry = {"normalize": True, "n_steps": 32, "batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}}
    path = tmp_path / "tiny.yml"
    path.write_text(yaml.safe_dump({"Pendulum-v1": entry, "TrainingPendulumPlus-v0": entry}))
    return path


def _run(tmp_path: Path, env: str, out: str, *extra: str) -> Path:
    run_dir = tmp_path / out
    assert main(["--algo", "ppo", "--env", env, "--timesteps", "64", "--n-envs", "1", "--vec", "dummy",
                 "--hyperparams", str(_hp(tmp_path)), "--eval-freq", "0", "--out", str(run_dir), "--no-progress",
                 *extra]) == 0
    return run_dir


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model trained on plain Pendulum (3 observation values), with its VecNormalize statistics."""
    return _run(tmp_path_factory.mktemp("src"), "Pendulum-v1", "src") / "final_model.zip"


def _fresh(tmp_path: Path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("TrainingPendulumPlus-v0")]))
    return PPO("MlpPolicy", venv, n_steps=32, batch_size=32, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")


def test_the_widened_policy_acts_as_the_source_whatever_the_new_feature(source: Path, tmp_path: Path) -> None:
    import pickle

    from stable_baselines3 import PPO

    from training.warm_start import warm_start

    model = _fresh(tmp_path)
    record = warm_start(model, source, [1])
    assert record["new_features"] == [1] and record["widened"]  # the first layers of actor and critic
    old = PPO.load(source, device="cpu")
    with open(source.parent / "final_vecnormalize.pkl", "rb") as f:
        old_stats = pickle.load(f)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 3)).astype(np.float32)
    x_old = np.clip((x - old_stats.obs_rms.mean) / np.sqrt(old_stats.obs_rms.var + old_stats.epsilon), -10, 10)
    vec = model.get_vec_normalize_env()
    for torque in (-2.0, 0.0, 1.5):
        x_new = vec.normalize_obs(np.insert(x, 1, torque, axis=1))
        np.testing.assert_allclose(
            model.predict(x_new, deterministic=True)[0], old.predict(x_old.astype(np.float32), deterministic=True)[0],
            atol=1e-6,
        )
        v_new = model.policy.predict_values(model.policy.obs_to_tensor(x_new)[0])
        v_old = old.policy.predict_values(old.policy.obs_to_tensor(x_old.astype(np.float32))[0])
        np.testing.assert_allclose(v_new.detach().numpy(), v_old.detach().numpy(), atol=1e-5)
    np.testing.assert_allclose(vec.obs_rms.mean[[0, 2, 3]], old_stats.obs_rms.mean)
    assert vec.obs_rms.mean[1] == 0.0 and vec.obs_rms.var[1] == 1.0


def test_cli_records_the_warm_start_and_export_carries_it(source: Path, tmp_path: Path) -> None:
    run_dir = _run(tmp_path, "TrainingPendulumPlus-v0", "plus", "--init-from", str(source),
                   "--init-new-features", "last_torque")
    record = json.loads((run_dir / "warm_start.json").read_text())
    assert record["new_features"] == [1] and record["from"] == str(source.resolve())
    config = yaml.safe_load((run_dir / "config.yaml").read_text())["config"]
    assert config["init_from"] == str(source.resolve()) and config["init_new_features"] == ["last_torque"]
    from training.export import export_run

    meta = json.loads((export_run(run_dir, "TrainingPendulumPlus-v0/ppo", tmp_path / "zoo", "final")
                       / "meta.json").read_text())
    assert meta["warm_start"]["new_features"] == [1] and "source_training_time_s" in meta["warm_start"]
    with pytest.raises(ValueError, match="--init-from cannot be combined with --resume"):
        main(["--resume", str(run_dir), "--init-from", str(source)])


def test_bad_warm_starts_say_what_is_wrong(source: Path, tmp_path: Path) -> None:
    from training.warm_start import new_feature_indices, warm_start

    with pytest.raises(ValueError, match="names 0, but the env has 4"):
        warm_start(_fresh(tmp_path), source, [])
    with pytest.raises(UnknownNameError, match="last_torq"):
        new_feature_indices(["last_torq"], PendulumPlusEnv.features.names, 4)
    with pytest.raises(ValueError, match="index 7 is out of range"):
        new_feature_indices(["7"], None, 4)
    bad = tmp_path / "bad.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(CorruptFileError, match=r"bad\.zip"):
        warm_start(_fresh(tmp_path), bad, [1])
    lone = tmp_path / "lone" / "final_model.zip"
    lone.parent.mkdir()
    lone.write_bytes(source.read_bytes())
    with pytest.raises(FileNotFoundError, match="no VecNormalize statistics"):
        warm_start(_fresh(tmp_path), lone, [1])
    with pytest.raises(ValueError, match="needs init_from"):
        main(["--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "8", "--out", str(tmp_path / "x"),
              "--init-new-features", "1"])
