"""End to end: ``python -m training.train`` in a subprocess, interrupted by a signal and resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

from training.callbacks import latest_checkpoint
from training.train import main

REPO = Path(__file__).resolve().parents[2]


class TinyDictEnv(gym.Env):
    """RUS-like dict observations (1×64×64 uint8 image + features) with a ``subjects`` argument.

    Reward: −|a − target|², the target shown both as image brightness and in the features.
    """

    def __init__(self, subjects: str | list[int] = "train", obs_mode: str = "dict"):
        if subjects == "test":
            raise AssertionError("training must never touch the test subjects")
        self.subjects = subjects
        self.obs_mode = obs_mode
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, (1, 64, 64), np.uint8),
                "features": gym.spaces.Box(-np.inf, np.inf, (4,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._target = np.zeros(3, np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        self._target = self.np_random.uniform(-1, 1, 3).astype(np.float32)
        image = np.full((1, 64, 64), int(127.5 * (self._target[0] + 1)), np.uint8)
        return {"image": image, "features": np.append(self._target, 1.0).astype(np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        reward = -float(np.sum((np.asarray(action) - self._target) ** 2))
        return self._obs(), reward, False, False, {}


if "TrainingTinyDict-v0" not in gym.registry:
    gym.register("TrainingTinyDict-v0", entry_point=f"{__name__}:TinyDictEnv", max_episode_steps=20)


def run_train(args: list[str], **popen) -> subprocess.Popen:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), str(Path(__file__).parent)]),
        "OMP_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    return subprocess.Popen(
        [sys.executable, "-m", "training.train", "--no-progress", "--torch-threads", "1", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )


def interrupt_after_first_checkpoint(
    proc: subprocess.Popen, run_dir: Path, sig: int, timeout: float = 90
) -> int:
    deadline = time.monotonic() + timeout
    while not list((run_dir / "checkpoints").glob("rl_model_*_steps.zip")):
        assert proc.poll() is None, f"training ended before its first checkpoint: {proc.communicate()}"
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)
    assert proc.poll() is None, "training finished before it could be interrupted; make it slower"
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 128 + sig, err
    assert "continue with --resume" in err
    return proc.returncode


def finish(proc: subprocess.Popen, timeout: float = 120) -> str:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return out


def final_timesteps(run_dir: Path) -> int:
    with __import__("zipfile").ZipFile(run_dir / "final_model.zip") as zf:
        return int(json.loads(zf.read("data"))["num_timesteps"])


def test_ppo_sigint_then_resume_loses_nothing(tmp_path: Path) -> None:
    # Small rollouts, slow updates: the run is still training when the first checkpoint appears.
    hp = tmp_path / "ppo.yml"
    hp.write_text(
        yaml.safe_dump(
            {
                "Pendulum-v1": {
                    "normalize": True,
                    "n_steps": 32,
                    "batch_size": 8,
                    "n_epochs": 40,
                    "policy_kwargs": {"net_arch": [64, 64]},
                }
            }
        )
    )
    run_dir = tmp_path / "run"
    args = [
        "--algo",
        "ppo",
        "--env",
        "Pendulum-v1",
        "--timesteps",
        "512",
        "--n-envs",
        "2",
        "--seed",
        "1",
        "--hyperparams",
        str(hp),
        "--eval-freq",
        "128",
        "--eval-episodes",
        "1",
        "--checkpoint-freq",
        "64",
        "--out",
        str(run_dir),
    ]
    interrupt_after_first_checkpoint(run_train(args), run_dir, signal.SIGINT)

    status = json.loads((run_dir / "status.json").read_text())
    assert status["finished"] is False and status["interrupted_by"] == "SIGINT"
    saved = latest_checkpoint(run_dir / "checkpoints")
    assert saved.steps == status["num_timesteps"]
    assert 64 <= saved.steps < 512 and saved.steps % 64 == 0  # only whole, trained-on rollouts count
    assert saved.vecnormalize is not None  # normalisation statistics travel with the checkpoint
    assert not (run_dir / "final_model.zip").exists()
    monitor_lines = len((run_dir / "monitor" / "train_0.monitor.csv").read_text().splitlines())

    finish(run_train(["--resume", str(run_dir)]))
    assert final_timesteps(run_dir) >= 512
    assert saved.steps <= final_timesteps(run_dir)
    status = json.loads((run_dir / "status.json").read_text())
    assert status["finished"] is True and status["num_timesteps"] >= 512
    doc = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert doc["resumes"][0]["num_timesteps"] == saved.steps
    assert doc["resumes"][0]["checkpoint"] == saved.model.name
    # The monitor log and the evaluation log are continued, not overwritten.
    assert len((run_dir / "monitor" / "train_0.monitor.csv").read_text().splitlines()) >= monitor_lines
    with np.load(run_dir / "eval" / "evaluations.npz") as data:
        t = list(data["timesteps"])
    assert t == sorted(t) and t[-1] >= 512 and len(t) == len(set(t))
    assert (run_dir / "best_model.zip").is_file() and (run_dir / "best_vecnormalize.pkl").is_file()

    config = doc["config"]
    assert config["algo"] == "ppo" and config["env_id"] == "Pendulum-v1" and config["seed"] == 1
    assert config["timesteps"] == 512 and config["n_envs"] == 2 and config["vec"] == "subproc"
    assert config["hyperparams"]["algo_kwargs"] == {"n_steps": 32, "batch_size": 8, "n_epochs": 40}
    assert doc["command"][:3] == ["python", "-m", "training.train"] and "--timesteps" in doc["command"]
    assert set(doc["versions"]) >= {"python", "stable_baselines3", "torch", "gymnasium", "numpy"}
    assert "git_commit" in doc and (doc["git_commit"] is None or len(doc["git_commit"]) == 40)
    assert doc["git_dirty"] in (None, True, False)
    if doc["git_commit"] is not None:
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(__file__).parent,
                                 capture_output=True, text=True, check=True).stdout.strip()
        assert doc["git_dirty"] is bool(changed)
    assert list((run_dir / "tb").glob("ppo_1/events.out.tfevents.*"))


def test_sac_dict_obs_sigterm_keeps_the_replay_buffer(tmp_path: Path) -> None:
    hp = tmp_path / "sac.yml"
    hp.write_text(
        yaml.safe_dump(
            {
                "TrainingTinyDict-v0": {
                    "buffer_size": 2000,
                    "learning_starts": 50,
                    "batch_size": 16,
                    "obs_modes": {
                        "dict": {
                            "policy": "MultiInputPolicy",
                            "policy_kwargs": {
                                "features_extractor_class": "UltrasoundExtractor",
                                "net_arch": [16],
                                "features_extractor_kwargs": {
                                    "image_dim": 16,
                                    "features_hidden": [16],
                                    "cnn_channels": [4, 8, 8, 8],
                                },
                            },
                        }
                    },
                }
            }
        )
    )
    run_dir = tmp_path / "run"
    args = [
        "--algo",
        "sac",
        "--env",
        "test_training_cli:TrainingTinyDict-v0",
        "--env-kwargs",
        "obs_mode:dict",
        "--timesteps",
        "3000",
        "--n-envs",
        "1",
        "--hyperparams",
        str(hp),
        "--eval-freq",
        "0",
        "--checkpoint-freq",
        "100",
        "--out",
        str(run_dir),
    ]
    interrupt_after_first_checkpoint(run_train(args), run_dir, signal.SIGTERM)
    saved = latest_checkpoint(run_dir / "checkpoints")
    assert saved.replay_buffer is not None
    assert list((run_dir / "checkpoints").glob("*replay_buffer*")) == [saved.replay_buffer]  # newest only
    assert 100 <= saved.steps < 3000
    status = json.loads((run_dir / "status.json").read_text())
    assert status["interrupted_by"] == "SIGTERM"

    target = saved.steps + 60
    finish(run_train(["--resume", str(run_dir), "--timesteps", str(target)]))
    assert final_timesteps(run_dir) == target
    from stable_baselines3 import SAC

    model = SAC.load(run_dir / "final_model.zip", device="cpu")
    assert type(model.actor.features_extractor).__name__ == "UltrasoundExtractor"
    model.load_replay_buffer(latest_checkpoint(run_dir / "checkpoints").replay_buffer)
    assert model.replay_buffer.size() >= target - 1  # nothing collected before the signal was dropped
    assert yaml.safe_load((run_dir / "config.yaml").read_text())["config"]["env_kwargs"] == {
        "obs_mode": "dict"
    }


def test_typos_suggest_the_closest_name(tmp_path: Path) -> None:
    proc = run_train(
        ["--algo", "ppo", "--env", "Pendulm-v1", "--timesteps", "10", "--out", str(tmp_path / "a")]
    )
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert "env='Pendulm-v1' is not known; did you mean 'Pendulum-v1'" in err
    from rus_gym.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="did you mean 'td3'"):
        main(["--algo", "td4", "--env", "Pendulum-v1", "--timesteps", "10", "--out", str(tmp_path / "b")])
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_resume_refuses_conflicting_options_and_new_run_refuses_existing_dir(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    args = [
        "--algo",
        "ppo",
        "--env",
        "Pendulum-v1",
        "--timesteps",
        "64",
        "--n-envs",
        "1",
        "--vec",
        "dummy",
        "--hyperparams",
        str(_tiny_ppo(tmp_path)),
        "--eval-freq",
        "0",
        "--out",
        str(run_dir),
        "--no-progress",
    ]
    assert main(args) == 0
    assert final_timesteps(run_dir) == 64
    with pytest.raises(FileExistsError, match="already holds a run"):
        main(args)
    with pytest.raises(ValueError, match="--seed cannot be combined with --resume"):
        main(["--resume", str(run_dir), "--seed", "3"])
    assert main(["--resume", str(run_dir), "--timesteps", "96", "--no-progress"]) == 0  # extend the run
    assert final_timesteps(run_dir) == 96
    assert [r["num_timesteps"] for r in yaml.safe_load((run_dir / "config.yaml").read_text())["resumes"]] == [
        64
    ]
    with pytest.raises(FileNotFoundError, match=r"config\.yaml"):
        main(["--resume", str(tmp_path / "nothing")])


def test_resume_with_env_kwargs_fine_tunes_on_the_changed_task(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    args = ["--algo", "ppo", "--env", "Pendulum-v1", "--env-kwargs", "g:9.81", "--timesteps", "64",
            "--n-envs", "1", "--vec", "dummy", "--hyperparams", str(_tiny_ppo(tmp_path)), "--eval-freq", "32",
            "--eval-episodes", "1", "--out", str(run_dir), "--no-progress"]
    assert main(args) == 0
    best_before = (run_dir / "best_model.zip").stat().st_mtime_ns
    assert main(["--resume", str(run_dir), "--timesteps", "128", "--env-kwargs", "g:3.7", "--no-progress"]) == 0
    doc = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert doc["config"]["env_kwargs"] == {"g": 3.7}
    (record,) = doc["resumes"]
    assert record["num_timesteps"] == 64
    assert record["env_kwargs_changed"] == {"before": {"g": 9.81}, "after": {"g": 3.7}}
    with np.load(run_dir / "eval" / "evaluations.npz") as data:
        assert list(data["timesteps"]) == [32, 64, 96, 128]  # the log goes on across the change
    # the first evaluation after the change beats nothing earlier: best_model.zip is of the new task
    assert (run_dir / "best_model.zip").stat().st_mtime_ns > best_before
    from training.export import export_run

    meta = json.loads((export_run(run_dir, "Pendulum-v1/ppo", tmp_path / "zoo") / "meta.json").read_text())
    assert meta["fine_tuning"] == [{"num_timesteps": 64, "before": {"g": 9.81}, "after": {"g": 3.7}}]
    assert meta["best_eval"]["timesteps"] > 64 and meta["env_kwargs"] == {"g": 3.7}  # scored on the new task
    assert main(["--resume", str(run_dir), "--timesteps", "160", "--no-progress"]) == 0
    assert "env_kwargs_changed" not in yaml.safe_load((run_dir / "config.yaml").read_text())["resumes"][-1]


def test_resume_refuses_a_changed_obs_mode(tmp_path: Path) -> None:
    from dataclasses import replace

    from training.train import fine_tuned_env_kwargs, read_config

    run_dir = tmp_path / "run"
    assert main(["--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "32", "--n-envs", "1", "--vec", "dummy",
                 "--hyperparams", str(_tiny_ppo(tmp_path)), "--eval-freq", "0", "--out", str(run_dir),
                 "--no-progress"]) == 0
    config = replace(read_config(run_dir), env_id="TrainingTinyDict-v0", env_kwargs={"obs_mode": "dict"})
    assert fine_tuned_env_kwargs(config, {"subjects": [1, 2]}) == {"obs_mode": "dict", "subjects": [1, 2]}
    with pytest.raises(ValueError, match="obs_mode='features' cannot change on --resume"):
        fine_tuned_env_kwargs(config, {"obs_mode": "features"})


def _tiny_ppo(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.yml"
    path.write_text(
        yaml.safe_dump(
            {
                "Pendulum-v1": {
                    "n_steps": 32,
                    "batch_size": 32,
                    "n_epochs": 1,
                    "policy_kwargs": {"net_arch": [8]},
                }
            }
        )
    )
    return path


def test_on_policy_checkpoints_fall_on_update_boundaries(tmp_path: Path) -> None:
    # 48-step rollouts, a checkpoint due every 32 steps: each is written after the next update.
    hp = tmp_path / "hp.yml"
    hp.write_text(yaml.safe_dump({"Pendulum-v1": {"n_steps": 48, "batch_size": 48, "n_epochs": 1}}))
    run_dir = tmp_path / "run"
    args = ["--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "200", "--n-envs", "1", "--vec", "dummy"]
    args += ["--hyperparams", str(hp), "--eval-freq", "0", "--checkpoint-freq", "32", "--out", str(run_dir)]
    assert main([*args, "--no-progress"]) == 0
    steps = sorted(int(p.name.split("_")[2]) for p in (run_dir / "checkpoints").glob("rl_model_*_steps.zip"))
    assert steps == [48, 96, 144, 192, 240]


@pytest.mark.slow
def test_rus_cardiac_ppo_interrupt_and_resume(tmp_path: Path) -> None:
    """The issue's acceptance run, with the shipped hyperparameters (needs RusCardiac-v0)."""
    import rus_gym  # noqa: F401

    if "RusCardiac-v0" not in gym.registry:
        pytest.skip("RusCardiac-v0 is not registered yet")
    run_dir = tmp_path / "run"
    args = ["--algo", "ppo", "--env", "RusCardiac-v0", "--timesteps", "4096", "--n-envs", "2"]
    args += [
        "--checkpoint-freq",
        "1024",
        "--eval-freq",
        "2048",
        "--eval-episodes",
        "1",
        "--out",
        str(run_dir),
    ]
    interrupt_after_first_checkpoint(run_train(args), run_dir, signal.SIGINT, timeout=1800)
    saved = latest_checkpoint(run_dir / "checkpoints")
    assert 1024 <= saved.steps < 4096
    finish(run_train(["--resume", str(run_dir)]), timeout=3600)
    assert final_timesteps(run_dir) >= 4096
    assert yaml.safe_load((run_dir / "config.yaml").read_text())["resumes"][0]["num_timesteps"] == saved.steps
