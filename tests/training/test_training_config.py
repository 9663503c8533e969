"""training.config and training.envs: YAML validation, typed config round trip, env-id checks, splits."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from policies.extractors import UltrasoundExtractor
from rus_gym.errors import UnknownNameError
from training.config import (
    ALGOS,
    HYPERPARAMS_DIR,
    Hyperparams,
    TrainConfig,
    algo_class,
    load_hyperparams,
    parse_env_kwargs,
    read_hyperparams_file,
)
from training.envs import check_env_id, env_accepts, obs_mode_of, split_env_kwargs, wrap_normalize

th.set_num_threads(1)


class SubjectEnv(gym.Env):
    """An env with the RUS constructor arguments (subjects, obs_mode)."""

    def __init__(self, subjects: str | list[int] = "train", obs_mode: str = "features"):
        self.subjects = subjects
        self.obs_mode = obs_mode
        self.observation_space = gym.spaces.Box(-1, 1, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        return np.zeros(2, np.float32), 0.0, False, True, {}


if "TrainingSubjectEnv-v0" not in gym.registry:
    gym.register("TrainingSubjectEnv-v0", entry_point=SubjectEnv, max_episode_steps=5)


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "hp.yml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_parse_env_kwargs_as_yaml_values() -> None:
    parsed = parse_env_kwargs(["obs_mode:dict", "subjects:[1,2,3]", "scale:0.5", "flag:true", "name:a:b"])
    assert parsed == {"obs_mode": "dict", "subjects": [1, 2, 3], "scale": 0.5, "flag": True, "name": "a:b"}
    with pytest.raises(ValueError, match="key:value"):
        parse_env_kwargs(["no_colon"])


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_shipped_files_validate_and_build_a_model(algo: str) -> None:
    data = read_hyperparams_file(HYPERPARAMS_DIR / f"{algo}.yml")
    assert {"Pendulum-v1", "RusCardiac-v0"} <= set(data)
    for env_id in data:
        for mode in (None, "dict", "image", "features"):
            load_hyperparams(algo, env_id, mode)
    hp = load_hyperparams(algo, "Pendulum-v1")
    env = gym.make("Pendulum-v1")
    kwargs = hp.resolved_algo_kwargs(action_dim=1)
    if algo != "ppo":
        kwargs["buffer_size"] = 10  # keep the test light; the rest is the shipped entry
    model = algo_class(algo)(
        hp.policy, env, policy_kwargs=hp.resolved_policy_kwargs(), device="cpu", **kwargs
    )
    assert model.gamma == hp.algo_kwargs.get("gamma", 0.99)


def test_obs_modes_make_the_extractor_the_default_for_images() -> None:
    for algo in ALGOS:
        for mode, policy in (("dict", "MultiInputPolicy"), ("image", "CnnPolicy")):
            hp = load_hyperparams(algo, "RusCardiac-v0", mode)
            assert hp.policy == policy
            assert hp.resolved_policy_kwargs()["features_extractor_class"] is UltrasoundExtractor
        assert (
            "features_extractor_class"
            not in load_hyperparams(algo, "RusCardiac-v0", "features").policy_kwargs
        )


def test_resolution_of_names_schedules_and_noise(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        {
            "Pendulum-v1": {
                "learning_rate": "lin_0.001",
                "train_freq": [4, "step"],
                "action_noise": {"type": "normal", "std": 0.2},
                "policy_kwargs": {"activation_fn": "Tanh", "net_arch": [4, 4], "optimizer_class": "AdamW"},
            }
        },
    )
    hp = load_hyperparams("td3", "Pendulum-v1", path=path)
    kwargs = hp.resolved_algo_kwargs(action_dim=2)
    assert kwargs["learning_rate"](1.0) == pytest.approx(1e-3)
    assert kwargs["learning_rate"](0.25) == pytest.approx(2.5e-4)
    assert kwargs["train_freq"] == (4, "step")
    assert isinstance(kwargs["action_noise"], NormalActionNoise)
    assert np.allclose(kwargs["action_noise"]._sigma, [0.2, 0.2])
    pk = hp.resolved_policy_kwargs()
    assert pk["activation_fn"] is th.nn.Tanh and pk["optimizer_class"] is th.optim.AdamW
    assert pk["net_arch"] == [4, 4] and isinstance(pk["net_arch"], list)


@pytest.mark.parametrize(
    ("entry", "error", "pattern"),
    [
        ({"learning_rat": 0.1}, UnknownNameError, "did you mean 'learning_rate'"),
        ({"learning_rate": "1e-3"}, ValueError, "learning_rate='1e-3'"),
        ({"n_epochs": 2.5}, ValueError, "n_epochs=2.5"),
        ({"normalize_advantage": 1}, ValueError, "normalize_advantage=1"),
        ({"policy": "MlpPolicyy"}, UnknownNameError, "did you mean 'MlpPolicy'"),
        ({"policy_kwargs": {"net_arc": [8]}}, UnknownNameError, "did you mean 'net_arch'"),
        (
            {"policy_kwargs": {"features_extractor_class": "UltrasoundExtracter"}},
            UnknownNameError,
            "did you mean 'UltrasoundExtractor'",
        ),
        ({"policy_kwargs": {"activation_fn": "torch.nn.ReLU"}}, UnknownNameError, "Allowed: ELU, GELU"),
        ({"normalize": "yes"}, ValueError, "normalize='yes'"),
        ({"normalize_kwargs": {"clip_ob": 5}}, UnknownNameError, "did you mean 'clip_obs'"),
        ({"action_noise": {"type": "normal", "std": 0.1}}, ValueError, "not valid for algo='ppo'"),
        ({"n_envs": 0}, ValueError, "n_envs=0"),
        ({"obs_modes": {"dcit": {}}}, UnknownNameError, "did you mean 'dict'"),
    ],
)
def test_validation_errors_name_the_key(tmp_path: Path, entry: dict, error: type, pattern: str) -> None:
    path = write(tmp_path, {"Pendulum-v1": entry})
    with pytest.raises(error, match=pattern):
        load_hyperparams("ppo", "Pendulum-v1", "dict", path=path)


def test_missing_entry_and_file(tmp_path: Path) -> None:
    path = write(tmp_path, {"Pendulum-v1": {}})
    with pytest.raises(UnknownNameError, match="did you mean 'Pendulum-v1'"):
        load_hyperparams("ppo", "Pendulum-v2", path=path)
    with pytest.raises(FileNotFoundError, match=r"nope\.yml"):
        load_hyperparams("ppo", "Pendulum-v1", path=tmp_path / "nope.yml")
    (tmp_path / "list.yml").write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match=r"mapping env id"):
        load_hyperparams("ppo", "Pendulum-v1", path=tmp_path / "list.yml")


def test_unknown_algo_and_env_suggest_closest() -> None:
    with pytest.raises(UnknownNameError, match=r"algo='ppo2'.*did you mean 'ppo'"):
        algo_class("ppo2")
    with pytest.raises(UnknownNameError, match=r"env='Pendulm-v1'.*did you mean 'Pendulum-v1'"):
        check_env_id("Pendulm-v1")
    assert check_env_id("Pendulum-v1") == "Pendulum-v1"


def _config(**overrides) -> TrainConfig:
    base = dict(
        algo="ppo",
        env_id="Pendulum-v1",
        env_kwargs={"g": 9.0},
        hyperparams=load_hyperparams("ppo", "Pendulum-v1"),
        hyperparams_file="x.yml",
        timesteps=100,
        n_envs=2,
        seed=3,
        out="/tmp/run",
    )
    return TrainConfig(**{**base, **overrides})


def test_train_config_is_frozen_and_round_trips_through_yaml() -> None:
    config = _config()
    with pytest.raises(AttributeError):
        config.timesteps = 5  # type: ignore[misc]
    with pytest.raises(TypeError):
        config.env_kwargs["g"] = 1.0  # type: ignore[index]
    text = yaml.safe_dump(config.to_dict())
    again = TrainConfig.from_dict(yaml.safe_load(text))
    assert again == config
    assert again.hyperparams.resolved_algo_kwargs() == config.hyperparams.resolved_algo_kwargs()


@pytest.mark.parametrize(
    ("overrides", "pattern"),
    [
        ({"timesteps": 0}, "timesteps=0"),
        ({"n_envs": -1}, "n_envs=-1"),
        ({"vec": "threads"}, "vec='threads'"),
        ({"eval_freq": -5}, "eval_freq=-5"),
        ({"algo": "sac"}, "does not match algo='sac'"),
    ],
)
def test_train_config_validation(overrides: dict, pattern: str) -> None:
    with pytest.raises((ValueError, UnknownNameError), match=pattern):
        _config(**overrides)


def test_from_dict_rejects_unknown_keys() -> None:
    data = _config().to_dict()
    data["timestep"] = 5
    with pytest.raises(UnknownNameError, match="did you mean 'timesteps'"):
        TrainConfig.from_dict(data)


def test_subjects_only_for_envs_that_take_them() -> None:
    assert env_accepts("TrainingSubjectEnv-v0", "subjects")
    assert not env_accepts("Pendulum-v1", "subjects")
    assert split_env_kwargs("TrainingSubjectEnv-v0", {}, "train") == {"subjects": "train"}
    assert split_env_kwargs("TrainingSubjectEnv-v0", {"subjects": [1, 2]}, "train") == {"subjects": [1, 2]}
    assert split_env_kwargs("TrainingSubjectEnv-v0", {"subjects": [1, 2]}, "val") == {"subjects": "val"}
    assert split_env_kwargs("Pendulum-v1", {"g": 9.0}, "val") == {"g": 9.0}
    with pytest.raises(ValueError, match="subjects='test'"):
        split_env_kwargs("TrainingSubjectEnv-v0", {"subjects": "test"}, "train")
    with pytest.raises(ValueError, match="takes no subjects"):
        split_env_kwargs("Pendulum-v1", {"subjects": [1]}, "train")
    assert obs_mode_of("TrainingSubjectEnv-v0", {}) == "features"
    assert obs_mode_of("TrainingSubjectEnv-v0", {"obs_mode": "dict"}) == "dict"
    assert obs_mode_of("Pendulum-v1", {}) is None


def test_vecnormalize_leaves_images_alone() -> None:
    space = gym.spaces.Dict(
        {
            "image": gym.spaces.Box(0, 255, (1, 32, 32), np.uint8),
            "features": gym.spaces.Box(-1, 1, (3,), np.float32),
        }
    )

    class E(gym.Env):
        observation_space = space
        action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            return space.sample(), {}

        def step(self, action):
            return space.sample(), 0.0, False, False, {}

    hp = Hyperparams.from_entry("ppo", {"normalize": True, "policy": "MultiInputPolicy"})
    wrapped = wrap_normalize(DummyVecEnv([E]), hp, training=True)
    assert isinstance(wrapped, VecNormalize) and wrapped.norm_obs_keys == ["features"]
    off = Hyperparams.from_entry("ppo", {})
    venv = DummyVecEnv([E])
    assert wrap_normalize(venv, off, training=True) is venv


def test_build_envs_gives_train_and_val_subjects(tmp_path: Path) -> None:
    from training.train import build_envs

    config = _config(
        env_id="TrainingSubjectEnv-v0",
        env_kwargs={"subjects": [1, 2], "obs_mode": "features"},
        hyperparams=Hyperparams.from_entry("ppo", {}),
        vec="dummy",
        out=str(tmp_path),
    )
    train_env, eval_env = build_envs(config, None)
    try:
        trained = train_env.envs[0].unwrapped
        assert trained.subjects == [1, 2] and isinstance(trained.subjects, list)
        assert eval_env is not None and eval_env.envs[0].unwrapped.subjects == "val"
        assert len(train_env.envs) == 2 and (tmp_path / "monitor").is_dir()
    finally:
        train_env.close()
        eval_env.close()


def test_env_kwargs_keys_are_checked_against_the_constructor() -> None:
    from training.envs import check_env_kwargs

    check_env_kwargs("Pendulum-v1", {"g": 9.0, "max_episode_steps": 10})
    check_env_kwargs("TrainingSubjectEnv-v0", {"subjects": [1], "obs_mode": "dict"})
    with pytest.raises(UnknownNameError, match="did you mean 'obs_mode'"):
        check_env_kwargs("TrainingSubjectEnv-v0", {"obs_mod": "dict"})
    with pytest.raises(UnknownNameError, match="'gravity' is not known"):
        check_env_kwargs("Pendulum-v1", {"gravity": 1.0})


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_every_registered_env_has_hyperparameters_for_every_obs_mode(algo) -> None:
    """Adding an env to rus_gym.ENVIRONMENTS without hyperparameters would make `training.train --env` fail."""
    import rus_gym

    for spec in rus_gym.ENVIRONMENTS:
        for mode in ("features", "dict", "image"):
            hp = load_hyperparams(algo, spec["id"], mode)
            assert hp.policy in ("MlpPolicy", "MultiInputPolicy", "CnnPolicy")
