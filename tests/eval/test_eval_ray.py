"""``eval.compare --backend ray``: the same results.json as the local backend (apart from ``created_utc``), the
same frames, and a clear message naming the extra when Ray is not installed.

The Ray tests run on a local instance with ``ray.init(num_cpus=2)`` (:func:`eval.ray_backend.init`) and are
skipped, with the install command as the reason, when Ray is absent."""

from __future__ import annotations

import importlib.util
import json
import sys
from typing import Any

import numpy as np
import pytest

from eval import ray_backend
from eval.compare import evaluate, main
from rus_gym.errors import UnknownNameError

HAVE_RAY = importlib.util.find_spec("ray") is not None
NO_RAY = f"ray is not installed: {ray_backend.EXTRA}"
ENV = "EvalToyKwargs-v0"
# a learnt-like policy, a registered one, a baseline in the user's env, one with env kwargs of its own, and one
# whose envs cannot set up subject 8 (dropped for all) — every route of a policy to a worker
POLICIES = ["toy_track", "toy_zero", "admittance", "rigid_probe", "fragile"]
ARGS: dict[str, Any] = {"subjects": "7,8,9", "episodes": 2, "seed": 3, "n_resamples": 200, "progress": False,
                        "n_frames": 3}


@pytest.fixture(scope="module")
def ray_local():
    import ray

    if ray.is_initialized():  # started by an earlier test module without this module's import path
        ray.shutdown()
    ray = ray_backend.init(num_cpus=2, modules=["eval_toyenvs"])
    yield ray


def _without_time(doc: dict[str, Any]) -> str:
    """The document without its timing field, and without the git state (commit, dirty): the shared tree may
    change between the two runs of a test (the backends record the same state of one tree)."""
    return json.dumps({k: v for k, v in doc.items() if k not in ("created_utc", "commit", "dirty")}, sort_keys=True)


@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_ray_backend_equals_local(ray_local):
    local = evaluate(ENV, POLICIES, **ARGS)
    remote = evaluate(ENV, POLICIES, backend="ray", workers=2, modules=["eval_toyenvs"], **ARGS)
    assert _without_time(remote.results) == _without_time(local.results)
    assert [f["subject"] for f in remote.results["failed_subjects"]] == [8]
    assert local.results["episodes"]["toy_track"] != local.results["episodes"]["toy_zero"]  # not trivially equal
    for name in POLICIES:
        a, b = local.episodes[name][0], remote.episodes[name][0]
        assert a.frame_steps == b.frame_steps and len(a.frames) == 3
        assert all(np.array_equal(x, y) for x, y in zip(a.frames, b.frames, strict=True))
        assert all(np.array_equal(a.traces[k], b.traces[k]) for k in a.traces)


@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_cli_ray_writes_the_local_results_json(ray_local, tmp_path):
    common = ["--env", ENV, "--policies", "toy_track,rigid_probe", "--subjects", "7,9", "--episodes", "2",
              "--frames", "2", "--bootstrap-resamples", "100", "--no-progress", "--gym-packages", "eval_toyenvs"]
    assert main([*common, "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray", "--workers", "2"]) == 0
    docs = [json.loads((tmp_path / d / "results.json").read_text()) for d in ("local", "ray")]
    assert _without_time(docs[0]) == _without_time(docs[1])


@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_a_failing_worker_raises_the_policys_error(ray_local):
    with pytest.raises(RuntimeError, match="policy failed mid-run"):
        evaluate(ENV, ["toy_fail"], backend="ray", workers=1, modules=["eval_toyenvs"],
                 **{**ARGS, "subjects": "7", "episodes": 2})


def test_without_ray_the_backend_names_the_extra(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as when it is absent
    with pytest.raises(ray_backend.MissingExtraError, match=r"pip install -e \.\[distributed\]"):
        evaluate(ENV, ["toy_zero"], backend="ray", **ARGS)
    status = main(["--env", ENV, "--policies", "toy_zero", "--subjects", "7", "--out", str(tmp_path / "r"),
                   "--backend", "ray", "--no-progress"])
    assert status == 2 and "pip install -e .[distributed]" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
    # the local backend does not need Ray
    assert evaluate(ENV, ["toy_zero"], **{**ARGS, "subjects": "7", "episodes": 1}).results["subjects"] == [7]


def test_backend_and_workers_are_checked():
    with pytest.raises(UnknownNameError, match="backend"):
        evaluate(ENV, ["toy_zero"], backend="dask", **ARGS)
    if HAVE_RAY:
        with pytest.raises(ValueError, match="workers=0"):
            evaluate(ENV, ["toy_zero"], backend="ray", workers=0, **ARGS)


@pytest.mark.slow
@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason=NO_RAY)
def test_ray_backend_equals_local_on_rus_cardiac(ray_local):
    """The suite's env: the paper's law and the random baseline (its own generator, reseeded per episode)."""
    args: dict[str, Any] = {"subjects": "test", "n_subjects": 2, "episodes": 2, "seed": 0, "n_resamples": 100,
                            "progress": False, "n_frames": 2, "max_steps": 15}
    local = evaluate("RusCardiac-v0", ["isc_admittance", "random"], **args)
    remote = evaluate("RusCardiac-v0", ["isc_admittance", "random"], backend="ray", workers=2, **args)
    assert _without_time(remote.results) == _without_time(local.results)
    returns = [e["metrics"]["return"] for e in local.results["episodes"]["random"]]
    assert len(set(returns)) == len(returns)  # the random baseline's episodes differ: it is not trivially equal
