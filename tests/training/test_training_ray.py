"""``training.train --backend ray``: the training envs in Ray actors (:class:`training.ray_vec_env.RayVecEnv`)
train exactly as the local vector envs do, resume from a checkpoint, and the option names the extra without Ray."""

from __future__ import annotations

import importlib.util
import sys

import numpy as np
import pytest
import torch
import yaml

from training import train as train_module
from training.config import algo_class
from training.envs import make_vec_env

HAVE_RAY = importlib.util.find_spec("ray") is not None
NO_RAY = "ray is not installed: pip install -e .[distributed]"
HP = {"Pendulum-v1": {"policy": "MlpPolicy", "n_steps": 32, "batch_size": 32, "n_epochs": 1,
                      "policy_kwargs": {"net_arch": [16]}}}


def _params(vec: str) -> list[np.ndarray]:
    torch.set_num_threads(1)
    venv = make_vec_env("Pendulum-v1", {}, 2, seed=5, vec=vec)
    try:
        assert venv.num_envs == 2 and [s.id for s in venv.get_attr("spec")] == ["Pendulum-v1"] * 2
        assert venv.env_method("get_wrapper_attr", "render_mode") == [None, None] and venv.has_attr("spec")
        model = algo_class("ppo")("MlpPolicy", venv, n_steps=32, batch_size=32, n_epochs=1, seed=5, device="cpu",
                                  policy_kwargs={"net_arch": [16]})
        model.learn(128)
        return [p.detach().numpy().copy() for p in model.policy.parameters()]
    finally:
        venv.close()


@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_ray_vec_env_trains_as_the_local_one():
    from eval.ray_backend import init

    init(num_cpus=2)
    local, remote = _params("dummy"), _params("ray")
    assert all(np.array_equal(a, b) for a, b in zip(local, remote, strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(local, _params_untrained(), strict=True))


def _params_untrained() -> list[np.ndarray]:
    venv = make_vec_env("Pendulum-v1", {}, 1, seed=5, vec="dummy")
    model = algo_class("ppo")("MlpPolicy", venv, n_steps=32, batch_size=32, seed=5, device="cpu",
                              policy_kwargs={"net_arch": [16]})
    venv.close()
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_cli_backend_ray_trains_and_resumes(tmp_path):
    from eval.ray_backend import init

    init(num_cpus=2)
    hp = tmp_path / "hp.yml"
    hp.write_text(yaml.safe_dump(HP))
    out = tmp_path / "run"
    assert train_module.main(["--algo", "ppo", "--env", "Pendulum-v1", "--hyperparams", str(hp), "--n-envs", "2",
                              "--timesteps", "64", "--eval-freq", "0", "--out", str(out), "--backend", "ray",
                              "--no-progress"]) == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["config"]["vec"] == "ray"
    assert sorted(p.name for p in (out / "monitor").iterdir()) == ["train_0.monitor.csv", "train_1.monitor.csv"]
    assert train_module.main(["--resume", str(out), "--timesteps", "128", "--no-progress"]) == 0
    assert yaml.safe_load((out / "status.json").read_text())["num_timesteps"] == 128


def test_backend_ray_without_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    from eval.ray_backend import MissingExtraError

    with pytest.raises(MissingExtraError, match=r"pip install -e \.\[distributed\]"):
        train_module.main(["--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "64", "--out", str(tmp_path),
                           "--backend", "ray"])
    with pytest.raises(ValueError, match="--backend ray with --vec dummy"):
        train_module.main(["--algo", "ppo", "--env", "Pendulum-v1", "--out", str(tmp_path), "--backend", "ray",
                           "--vec", "dummy"])
