"""``python -m training.sweep``: the space file, the trial's hyperparameters, a two-trial sweep that finishes and
resumes (locally with Optuna after a real SIGINT mid-trial; on Ray Tune with ``ray.init(num_cpus=2)``), and the
message naming the extra when Ray is absent."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import sys
from pathlib import Path

import pytest
import yaml

import training.train as train_module
from rus_gym.errors import UnknownNameError
from training import sweep

HAVE_RAY = importlib.util.find_spec("ray") is not None
NO_RAY = "ray is not installed: pip install -e .[distributed]"
needs_optuna = pytest.mark.skipif(importlib.util.find_spec("optuna") is None,
                                  reason="optuna is not installed: pip install -e .[distributed]")

# a tiny PPO on Pendulum: 2 updates of 64 steps per trial
HYPERPARAMS = {"Pendulum-v1": {"policy": "MlpPolicy", "n_steps": 64, "batch_size": 64, "n_epochs": 1,
                               "policy_kwargs": {"net_arch": [16]}}}
SPACE = {"evaluations": 2, "eval_episodes": 1,
         "space": {"learning_rate": {"loguniform": [1.0e-4, 1.0e-2]}, "gamma": {"uniform": [0.8, 0.99]},
                   "n_epochs": {"int": [1, 2]}, "normalize": {"choice": [True, False]}}}


@pytest.fixture
def files(tmp_path):
    hp, space = tmp_path / "hp.yml", tmp_path / "space.yml"
    hp.write_text(yaml.safe_dump(HYPERPARAMS))
    space.write_text(yaml.safe_dump(SPACE))
    return hp, space


def _args(hp: Path, space: Path, out: Path, *extra: str) -> list[str]:
    return ["--algo", "ppo", "--env", "Pendulum-v1", "--space", str(space), "--hyperparams", str(hp),
            "--trials", "2", "--timesteps", "128", "--n-envs", "1", "--out", str(out), *extra]


@needs_optuna
def test_space_file_and_trial_hyperparams(files, tmp_path):
    hp, space = files
    s = sweep.load_space(space, "ppo")
    assert set(s["space"]) == {"learning_rate", "gamma", "n_epochs", "normalize"} and s["evaluations"] == 2
    assert s["space"]["learning_rate"].log and s["space"]["n_epochs"].high == 2
    settings = sweep.SweepSettings(algo="ppo", env_id="Pendulum-v1", space_file=str(space), trials=1,
                                   out=str(tmp_path), hyperparams_file=str(hp), timesteps=128)
    h = sweep.trial_hyperparams(settings, {"learning_rate": 3e-3, "n_epochs": 2, "normalize": True})
    assert h.algo_kwargs["learning_rate"] == 3e-3 and h.algo_kwargs["n_steps"] == 64 and h.normalize
    bad = tmp_path / "bad.yml"
    bad.write_text(yaml.safe_dump({"space": {"learning_rte": {"uniform": [0.1, 0.2]}}}))
    with pytest.raises(UnknownNameError, match="learning_rate"):
        sweep.load_space(bad, "ppo")
    bad.write_text(yaml.safe_dump({"space": {"gamma": {"uniform": [0.99, 0.9]}}}))
    with pytest.raises(ValueError, match="low < high"):
        sweep.load_space(bad, "ppo")
    bad.write_text(yaml.safe_dump({"space": {"gamma": {"normal": [0.9, 0.1]}}}))
    with pytest.raises(UnknownNameError, match="uniform"):
        sweep.load_space(bad, "ppo")


@needs_optuna
def test_local_sweep_interrupted_mid_trial_resumes(files, tmp_path, monkeypatch):
    hp, space = files
    out = tmp_path / "sweep"
    calls = {"n": 0}
    learn = train_module.learn

    def interrupted_second_trial(model, config, callbacks, resume):
        calls["n"] += 1
        if calls["n"] == 2:  # a real Ctrl-C during the second trial
            os.kill(os.getpid(), signal.SIGINT)
        return learn(model, config, callbacks, resume)

    monkeypatch.setattr(train_module, "learn", interrupted_second_trial)
    assert sweep.main(_args(hp, space, out)) == 130
    assert not (out / "results.json").exists()
    second = out / "trials" / "trial_0001"
    assert (second / "checkpoints").is_dir() and not (second / "final_model.zip").exists()
    first_eval = (out / "trials" / "trial_0000" / "final_eval.json").read_text()

    assert sweep.main(["--resume", str(out)]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [t["trial"] for t in doc["trials"]] == [0, 2]  # trial 1 was interrupted; 2 continued its run
    assert doc["trials"][1]["run_dir"] == str(second) and (second / "final_model.zip").exists()
    assert len(yaml.safe_load((second / "config.yaml").read_text())["resumes"]) == 1  # resumed, not restarted
    assert (out / "trials" / "trial_0000" / "final_eval.json").read_text() == first_eval  # not retrained
    assert doc["best"] in doc["trials"] and (out / "best_hyperparams.yml").is_file()
    # more trials on a finished sweep: one more, drawn by the sampler
    assert sweep.main(["--resume", str(out), "--trials", "3"]) == 0
    assert len(json.loads((out / "results.json").read_text())["trials"]) == 3


def test_resume_refuses_what_sweep_yaml_fixes(files, tmp_path):
    hp, space = files
    with pytest.raises(FileNotFoundError, match=r"sweep\.yaml"):
        sweep.main(["--resume", str(tmp_path)])
    (tmp_path / "sweep.yaml").write_text("settings: {}\n")
    with pytest.raises(ValueError, match="--seed cannot be combined with --resume"):
        sweep.main(["--resume", str(tmp_path), "--seed", "3"])


def test_ray_backend_without_ray_names_the_extra(files, tmp_path, monkeypatch):
    hp, space = files
    monkeypatch.setitem(sys.modules, "ray", None)
    from eval.ray_backend import MissingExtraError

    with pytest.raises(MissingExtraError, match=r"pip install -e \.\[distributed\]"):
        sweep.main(_args(hp, space, tmp_path / "s", "--backend", "ray"))


@needs_optuna
@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_ray_tune_sweep_finishes_and_resumes(files, tmp_path):
    from eval.ray_backend import init

    init(num_cpus=2)
    hp, space = files
    out = tmp_path / "tune"
    assert sweep.main(_args(hp, space, out, "--backend", "ray", "--workers", "2")) == 0
    doc = json.loads((out / "results.json").read_text())
    assert len(doc["trials"]) == 2 and (out / "tune").is_dir()
    runs = [Path(t["run_dir"]) for t in doc["trials"]]
    assert all((r / "final_model.zip").is_file() and (r / "config.yaml").is_file() for r in runs)
    assert {json.dumps(t["params"], sort_keys=True) for t in doc["trials"]} != {"{}"}
    stamps = [(r / "final_eval.json").stat().st_mtime_ns for r in runs]
    assert sweep.main(["--resume", str(out)]) == 0  # the finished experiment is restored, nothing retrained
    again = json.loads((out / "results.json").read_text())
    assert again["trials"] == doc["trials"]
    assert [(r / "final_eval.json").stat().st_mtime_ns for r in runs] == stamps
