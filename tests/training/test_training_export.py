"""training.export: a zoo entry written from a run directory, loadable by policies.zoo."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from policies import zoo
from training.export import export_run
from training.export import main as export_main
from training.train import main as train_main

th.set_num_threads(1)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("export")
    hp = root / "hp.yml"
    hp.write_text(
        yaml.safe_dump(
            {
                "Pendulum-v1": {
                    "normalize": True,
                    "n_steps": 32,
                    "batch_size": 32,
                    "n_epochs": 1,
                    "policy_kwargs": {"net_arch": [8]},
                }
            }
        )
    )
    out = root / "run"
    code = train_main(
        [
            "--algo",
            "ppo",
            "--env",
            "Pendulum-v1",
            "--timesteps",
            "128",
            "--n-envs",
            "1",
            "--vec",
            "dummy",
            "--hyperparams",
            str(hp),
            "--eval-freq",
            "32",
            "--eval-episodes",
            "1",
            "--checkpoint-freq",
            "64",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert code == 0
    return out


def test_export_writes_a_loadable_entry(run_dir: Path, tmp_path: Path) -> None:
    dest = export_run(run_dir, "Pendulum-v1/ppo", zoo_dir=tmp_path)
    assert dest == tmp_path / "Pendulum-v1" / "ppo"
    assert (dest / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (dest / "curve.png").stat().st_size > 5_000
    assert (dest / "vecnormalize.pkl").is_file()
    meta = json.loads((dest / "meta.json").read_text())
    assert meta["algo"] == "ppo" and meta["env_id"] == "Pendulum-v1" and meta["model"] == "best"
    assert meta["command"].startswith("python -m training.train --algo ppo --env Pendulum-v1")
    assert meta["timesteps"] == 128 and meta["training_time_s"] > 0
    assert meta["observation_space"] == str(gym.make("Pendulum-v1").observation_space)
    assert meta["action_space"] == str(gym.make("Pendulum-v1").action_space)
    with np.load(run_dir / "eval" / "evaluations.npz") as data:
        assert meta["best_eval"]["mean_reward"] == pytest.approx(data["results"].mean(axis=1).max())
    assert "git_commit" in meta and "git_dirty" in meta and "torch" in meta["versions"]
    assert meta["eval_subjects"] is None  # Pendulum has no subjects

    assert zoo.available(tmp_path) == ["Pendulum-v1/ppo"]
    model = zoo.load("Pendulum-v1/ppo", env=gym.make("Pendulum-v1"), zoo_dir=tmp_path)
    assert isinstance(model, PPO)
    assert model.get_env() is not None and not isinstance(model.get_env(), VecNormalize)
    # predict() takes raw observations: it applies the statistics saved with the best model.
    best = PPO.load(run_dir / "best_model.zip", device="cpu")
    stats = VecNormalize.load(
        str(run_dir / "best_vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    )
    obs = np.array([[0.1, 0.9, -0.3]], np.float32)
    expected = best.predict(stats.normalize_obs(obs), deterministic=True)[0]
    assert np.allclose(model.predict(obs, deterministic=True)[0], expected)
    assert not np.allclose(best.predict(obs, deterministic=True)[0], expected)  # normalisation matters here


def test_a_runs_model_file_loads_with_the_statistics_saved_beside_it(run_dir: Path) -> None:
    """``eval.compare --policies DIR/best_model.zip`` (policies.zoo.load_file) normalises with
    ``best_vecnormalize.pkl``, ``final_model.zip`` with ``final_vecnormalize.pkl`` (it read only a zoo entry's
    ``vecnormalize.pkl`` and fed a run's model raw observations)."""
    obs = np.array([[0.1, 0.9, -0.3]], np.float32)
    for prefix in ("best", "final"):
        raw = PPO.load(run_dir / f"{prefix}_model.zip", device="cpu")
        stats = VecNormalize.load(
            str(run_dir / f"{prefix}_vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("Pendulum-v1")])
        )
        loaded = zoo.load_file(run_dir / f"{prefix}_model.zip", "Pendulum-v1", env=gym.make("Pendulum-v1"))
        expected = raw.predict(stats.normalize_obs(obs), deterministic=True)[0]
        assert np.allclose(loaded.predict(obs, deterministic=True)[0], expected)
        assert not np.allclose(raw.predict(obs, deterministic=True)[0], expected)
    assert zoo.stats_file_for(run_dir / "nothing_model.zip") is None


def test_export_final_model_and_cli(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert (
        export_main(
            [str(run_dir), "--name", "Pendulum-v1/ppo/final", "--model", "final", "--zoo", str(tmp_path)]
        )
        == 0
    )
    meta = json.loads((tmp_path / "Pendulum-v1" / "ppo" / "final" / "meta.json").read_text())
    assert meta["model"] == "final" and meta["model_timesteps"] == 128
    stats = VecNormalize.load(
        str(tmp_path / "Pendulum-v1/ppo/final/vecnormalize.pkl"),
        DummyVecEnv([lambda: gym.make("Pendulum-v1")]),
    )
    reference = VecNormalize.load(
        str(run_dir / "final_vecnormalize.pkl"), DummyVecEnv([lambda: gym.make("Pendulum-v1")])
    )
    assert np.allclose(stats.obs_rms.mean, reference.obs_rms.mean)
    assert export_main([str(run_dir), "--name", "CartPole-v1/ppo", "--zoo", str(tmp_path)]) == 2
    assert "must start with the run's env id 'Pendulum-v1'" in capsys.readouterr().err


def test_export_errors(run_dir: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="name='ppo'"):
        export_run(run_dir, "ppo", zoo_dir=tmp_path)
    with pytest.raises(FileNotFoundError, match=r"config\.yaml"):
        export_run(tmp_path, "Pendulum-v1/ppo", zoo_dir=tmp_path)
    with pytest.raises(KeyError, match="did you mean 'best'"):
        export_run(run_dir, "Pendulum-v1/ppo", zoo_dir=tmp_path, which="bets")


def test_the_curve_of_a_run_stopped_before_any_episode_ended_is_drawn_without_a_legend_warning(
        tmp_path: Path) -> None:
    """A monitor with its header and no finished episode (a run stopped early): the curve says so in the plot
    instead of matplotlib warning about an empty legend."""
    import warnings

    from training.export import plot_curve

    (tmp_path / "monitor").mkdir()
    (tmp_path / "monitor" / "0.monitor.csv").write_text('#{"t_start": 0}\nr,l,t\n')
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = plot_curve(tmp_path, tmp_path / "curve.png", title="empty")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
