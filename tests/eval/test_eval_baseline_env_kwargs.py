"""A baseline's own env kwargs (``Baseline.env_kwargs``): evaluation builds that policy's envs with them merged
over the user's (the baseline wins a shared key, with a warning) and reports them per policy in results.json."""

from __future__ import annotations

import dataclasses
import json
import warnings
from typing import Any

import pytest

from eval.compare import evaluate, main
from eval.rollout import EnvFactory
from policies.baselines import BaselineEnvKwargsWarning, baseline_env_kwargs, make_baseline_env
from policies.registry import policy_env_kwargs
from rus_gym.envs.base import Baseline

ENV = "EvalToyKwargs-v0"
ARGS: dict[str, Any] = {
    "subjects": "7,8", "episodes": 2, "seed": 1, "n_resamples": 50, "progress": False, "n_frames": 0,
}


def _kwargs(results):
    return {p["name"]: p["env_kwargs"] for p in results["policies"]}


def test_baseline_stays_frozen_and_hashable():
    a = Baseline("fixed", "doc", env_kwargs={"base_placement": "fixed_left"})
    b = Baseline("fixed", "doc", env_kwargs={"base_placement": "fixed_left"})
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert hash(Baseline("plain", "doc")) == hash(Baseline("plain", "doc"))
    assert dict(a.env_kwargs) == {"base_placement": "fixed_left"} and dict(Baseline("p", "d").env_kwargs) == {}
    with pytest.raises(TypeError):
        a.env_kwargs["base_placement"] = "learned"  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.env_kwargs = {}  # type: ignore[misc]
    with pytest.raises(TypeError, match="env_kwargs"):
        Baseline("bad", "doc", env_kwargs=[("gain", 0.0)])  # type: ignore[arg-type]


def test_spec_env_kwargs_baseline_wins_with_warning():
    assert baseline_env_kwargs(ENV, "rigid_probe") == {"gain": 0.0}
    assert baseline_env_kwargs(ENV, "admittance") == {} and baseline_env_kwargs(ENV, "toy_zero") == {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert policy_env_kwargs("rigid_probe", ENV, {"image_obs": False}) == {"image_obs": False, "gain": 0.0}
        assert policy_env_kwargs("rigid_probe", ENV, {"gain": 0.0}) == {"gain": 0.0}  # same value: no warning
        assert policy_env_kwargs("admittance", ENV, {"gain": 0.5}) == {"gain": 0.5}
        assert policy_env_kwargs("toy_zero", ENV, {"gain": 0.5}) == {"gain": 0.5}  # registered: not a baseline
    with pytest.warns(BaselineEnvKwargsWarning, match=r"rigid_probe.*gain=0\.0.*gain=0\.5"):
        assert policy_env_kwargs("rigid_probe", ENV, {"gain": 0.5}) == {"gain": 0.0}
    # an env without such baselines (or a name that is none of them) keeps the user's kwargs
    assert policy_env_kwargs("rigid_probe", "EvalToyRus-v0", {"gain": 0.5}) == {"gain": 0.5}


def test_env_factory_and_make_baseline_env_use_the_baseline_kwargs():
    with EnvFactory.for_policy(ENV, [7], "rigid_probe", {"image_obs": True}) as f:
        assert f.user_kwargs == {"image_obs": True, "gain": 0.0}
        toy: Any = f.env_for(7)[0].unwrapped
        assert toy.gain == 0.0 and toy.image_obs
    with EnvFactory.for_policy(ENV, [7], "admittance", {"gain": 0.4}) as f:
        toy = f.env_for(7)[0].unwrapped
        assert toy.gain == 0.4
    env = make_baseline_env(ENV, "rigid_probe", subjects=[7])
    toy = env.unwrapped
    assert toy.gain == 0.0
    env.close()


def test_evaluate_runs_each_policy_in_its_envs_and_reports_them():
    with pytest.warns(BaselineEnvKwargsWarning):
        ev = evaluate(ENV, ["admittance", "rigid_probe", "toy_track"], env_kwargs={"gain": 0.5}, **ARGS)
    r = ev.results
    assert r["env"]["kwargs"] == {"gain": 0.5}
    assert _kwargs(r) == {"admittance": {"gain": 0.5}, "rigid_probe": {"gain": 0.0}, "toy_track": {"gain": 0.5}}
    gains = {name: {ep["metrics"]["mean_gain"] for ep in eps} for name, eps in r["episodes"].items()}
    assert gains == {"admittance": {0.5}, "rigid_probe": {0.0}, "toy_track": {0.5}}
    # the same (subject, seed) episodes for every policy, paired
    keys = {name: [(ep["subject"], ep["seed"]) for ep in eps] for name, eps in r["episodes"].items()}
    assert keys["rigid_probe"] == keys["admittance"] == [(7, 1), (7, 2), (8, 1), (8, 2)]
    assert all(c["paired"] for c in r["comparisons"])
    # both laws act 0; only the env differs — and with gain 0 the tilt stays 0 as with the zero action
    zero = evaluate(ENV, ["toy_zero"], env_kwargs={"gain": 0.0}, **ARGS).results
    assert [e["metrics"] for e in zero["episodes"]["toy_zero"]] == [
        e["metrics"] for e in r["episodes"]["rigid_probe"]
    ]


def test_a_subject_failing_in_a_baselines_envs_is_dropped_for_every_policy():
    ev = evaluate(ENV, ["toy_track", "fragile"], **ARGS)
    r = ev.results
    assert [f["subject"] for f in r["failed_subjects"]] == [8] and r["subjects"] == [7]
    assert {ep["subject"] for eps in r["episodes"].values() for ep in eps} == {7}
    assert _kwargs(r) == {"toy_track": {}, "fragile": {"fail_subjects": [8]}}


def test_a_failing_first_subject_leaves_the_next_subjects_runnable():
    # subject 8 is the first reset of fragile's env (the subject-option probe, then its episode); an env whose reset
    # raised is replaced, else Gymnasium's passive checker fails the first step of subject 9
    r = evaluate(ENV, ["fragile", "toy_track"], **{**ARGS, "subjects": "8,7"}).results
    assert [f["subject"] for f in r["failed_subjects"]] == [8] and r["subjects"] == [7]
    assert [e["subject"] for e in r["episodes"]["fragile"]] == [7, 7]
    assert r["episodes"]["fragile"][0]["metrics"]["length"] > 1


def test_cli_writes_the_kwargs_per_policy(tmp_path):
    out = tmp_path / "rep"
    with pytest.warns(BaselineEnvKwargsWarning):
        status = main(["--env", ENV, "--policies", "rigid_probe,admittance", "--subjects", "7", "--episodes", "1",
                       "--out", str(out), "--env-kwargs", "gain:0.25", "--frames", "1",
                       "--bootstrap-resamples", "20", "--no-progress", "--gym-packages", "eval_toyenvs"])
    assert status == 0
    r = json.loads((out / "results.json").read_text())
    assert _kwargs(r) == {"rigid_probe": {"gain": 0.0}, "admittance": {"gain": 0.25}}
    assert 'rigid_probe (rigid_probe) in envs with {"gain": 0.0}' in (out / "report.md").read_text()
