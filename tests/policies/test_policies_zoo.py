"""policies.zoo: listing, loading by name and by file, algorithm detection, corrupt and mismatched files."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO, SAC, TD3

import policies
from policies import zoo
from rus_gym.errors import CorruptFileError, UnknownNameError

th.set_num_threads(1)


def _tiny() -> dict:
    return {"policy_kwargs": {"net_arch": [8]}, "device": "cpu", "seed": 0}


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One tiny saved model per algorithm (no meta.json), trained for a handful of Pendulum steps."""
    root = tmp_path_factory.mktemp("models")
    env = gym.make("Pendulum-v1")
    out = {}
    for name, model in {
        "ppo": PPO("MlpPolicy", env, n_steps=16, batch_size=16, n_epochs=1, **_tiny()),
        "sac": SAC("MlpPolicy", env, learning_starts=4, batch_size=4, buffer_size=64, **_tiny()),
        "td3": TD3("MlpPolicy", env, learning_starts=4, batch_size=4, buffer_size=64, **_tiny()),
    }.items():
        model.learn(16)
        path = root / f"{name}_model.zip"
        model.save(path)
        out[name] = path
    return out


@pytest.fixture
def zoo_dir(tmp_path: Path, models: dict[str, Path]) -> Path:
    """A zoo with one entry, Pendulum-v1/ppo."""
    entry = tmp_path / "Pendulum-v1" / "ppo"
    entry.mkdir(parents=True)
    (entry / "model.zip").write_bytes(models["ppo"].read_bytes())
    (entry / "meta.json").write_text(json.dumps({"algo": "ppo", "env_id": "Pendulum-v1", "env_kwargs": {}}))
    (tmp_path / "Pendulum-v1" / "incomplete").mkdir()  # no model: not an entry
    (tmp_path / "Pendulum-v1" / "incomplete" / "meta.json").write_text("{}")
    return tmp_path


def test_available_and_load_by_name(zoo_dir: Path, models: dict[str, Path]) -> None:
    assert zoo.available(zoo_dir) == ["Pendulum-v1/ppo"]
    model = zoo.load("Pendulum-v1/ppo", zoo_dir=zoo_dir)
    assert isinstance(model, PPO)
    reference = PPO.load(models["ppo"], device="cpu")
    obs = np.array([0.3, -0.9, 0.5], np.float32)
    assert np.allclose(
        model.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0]
    )


def test_package_exports_the_loader() -> None:
    assert policies.load is zoo.load
    assert policies.load_file is zoo.load_file
    assert isinstance(policies.available(), list)


def test_unknown_name_suggests_closest(zoo_dir: Path) -> None:
    with pytest.raises(UnknownNameError, match="did you mean 'Pendulum-v1/ppo'"):
        zoo.load("Pendulum-v1/ppo2", zoo_dir=zoo_dir)


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_detect_algo_from_zip_and_load_file(models: dict[str, Path], algo: str) -> None:
    assert zoo.detect_algo(models[algo]) == algo
    model = zoo.load_file(models[algo], env=gym.make("Pendulum-v1"))
    assert type(model).__name__.lower() == algo
    assert model.get_env() is not None and model.get_env().num_envs == 1


def test_meta_json_decides_the_algorithm(tmp_path: Path, models: dict[str, Path]) -> None:
    (tmp_path / "model.zip").write_bytes(models["sac"].read_bytes())
    (tmp_path / "meta.json").write_text(json.dumps({"algo": "sac", "env_id": "Pendulum-v1"}))
    assert zoo.detect_algo(tmp_path / "model.zip") == "sac"
    with pytest.raises(ValueError, match=r"trained on env 'Pendulum-v1', not on env_id='CartPole-v1'"):
        zoo.load_file(tmp_path / "model.zip", env_id="CartPole-v1")
    assert isinstance(zoo.load_file(tmp_path / "model.zip", env_id="Pendulum-v1"), SAC)


def test_corrupt_files(tmp_path: Path, models: dict[str, Path]) -> None:
    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(b"this is not a zip file at all")
    with pytest.raises(CorruptFileError, match=r"garbage\.zip"):
        zoo.load_file(garbage)
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(models["ppo"].read_bytes()[: models["ppo"].stat().st_size // 2])
    with pytest.raises(CorruptFileError, match=r"truncated\.zip"):
        zoo.load_file(truncated)
    no_data = tmp_path / "no_data.zip"
    with zipfile.ZipFile(no_data, "w") as zf:
        zf.writestr("policy.pth", b"")
    with pytest.raises(CorruptFileError, match="no data"):
        zoo.load_file(no_data)
    bad_weights = tmp_path / "bad_weights.zip"
    with zipfile.ZipFile(models["ppo"]) as src, zipfile.ZipFile(bad_weights, "w") as dst:
        for item in src.namelist():
            dst.writestr(item, b"\x00\x01garbage" if item == "policy.pth" else src.read(item))
    with pytest.raises(CorruptFileError, match="cannot be loaded as ppo"):
        zoo.load_file(bad_weights)
    with pytest.raises(FileNotFoundError, match=r"missing\.zip"):
        zoo.load_file(tmp_path / "missing.zip")


def test_space_mismatch_names_both_spaces(models: dict[str, Path]) -> None:
    env = gym.make("MountainCarContinuous-v0")  # Box(2,) observations, Box(1,) actions
    with pytest.raises(ValueError) as err:
        zoo.load_file(models["ppo"], env=env)
    message = str(err.value)
    assert "observation space" in message
    assert str(env.observation_space) in message
    assert str(gym.make("Pendulum-v1").observation_space) in message
    with pytest.raises(ValueError, match="observation space"):
        zoo.load_file(models["td3"], env_id="MountainCarContinuous-v0")


@pytest.mark.parametrize("name", zoo.available())
def test_every_shipped_entry_is_complete_and_loads(name: str) -> None:
    e = zoo.entry(name)
    for key in (
        "algo",
        "env_id",
        "command",
        "observation_space",
        "action_space",
        "training_time_s",
        "timesteps",
    ):
        assert key in e.meta, key
    assert name.split("/")[0] == e.meta["env_id"]
    assert e.meta["command"].startswith("python -m training.train")
    assert (e.directory / "curve.png").read_bytes()[:4] == b"\x89PNG"
    import rus_gym  # noqa: F401

    if e.meta["env_id"] not in gym.registry:
        pytest.skip(f"{e.meta['env_id']} is not registered")
    env = gym.make(e.meta["env_id"], **(e.meta.get("env_kwargs") or {}))
    model = zoo.load(name, env=env)
    assert type(model).__name__.lower() == e.meta["algo"]
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)


class _DictPendulum(gym.ObservationWrapper):
    """Pendulum whose observation is ``{"features": the Box observation, "extra": Box(2,)}``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Dict(
            {"features": env.observation_space, "extra": gym.spaces.Box(-1.0, 1.0, (2,), np.float32)}
        )

    def observation(self, observation: np.ndarray) -> dict:
        return {"features": observation, "extra": np.zeros(2, np.float32)}


def test_features_model_runs_on_a_dict_env(models: dict[str, Path]) -> None:
    env = _DictPendulum(gym.make("Pendulum-v1"))
    model = zoo.load_file(models["ppo"], env=env)
    assert model.observation_key == "features"
    reference = PPO.load(models["ppo"], device="cpu")
    obs, _ = env.reset(seed=0)
    got, _ = model.predict(obs, deterministic=True)
    want, _ = reference.predict(obs["features"], deterministic=True)
    np.testing.assert_array_equal(got, want)
    # a dict env without a matching entry is still a mismatch naming the spaces
    other = gym.make("MountainCarContinuous-v0")
    with pytest.raises(ValueError, match="observation space"):
        zoo.load_file(models["ppo"], env=other)
