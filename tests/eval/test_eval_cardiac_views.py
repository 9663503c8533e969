"""eval.cardiac_views --heart-prior: the fit's offsets and distances agree with the env's own prior."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import rus_gym  # noqa: F401  (registers the ids)
from eval.cardiac_views import heart_prior_fit, main
from rus_gym.anatomy import make_subject, subject_ids
from rus_gym.envs.cardiac import HEART_PRIOR_OFFSET
from rus_gym.geometry import apply, invert

SUBJECT = subject_ids("test")[0]


def test_heart_prior_fit_on_one_subject_is_its_offset_and_measures_the_envs_prior():
    env = gym.make("RusCardiac-v0", subjects=[SUBJECT], obs_mode="features")
    try:
        fit = heart_prior_fit(env, [SUBJECT])
        task = env.unwrapped._build_task(SUBJECT)
    finally:
        env.close()
    assert fit["offset_m"] == pytest.approx(fit["per_subject_offset_m"][0])
    assert fit["sd_m"] == pytest.approx([0.0, 0.0, 0.0]) and fit["residual_mm"]["max"] == pytest.approx(0.0)
    heart_world = apply(invert(task.scene.T_body_world), make_subject(SUBJECT).landmarks["heart"])
    miss_mm = float(np.linalg.norm(task.heart_prior - heart_world)) * 1e3
    assert fit["shipped_prior_to_heart_mm"]["mean"] == pytest.approx(miss_mm, abs=1e-6)
    off = np.asarray(fit["offset_m"]) - np.asarray(HEART_PRIOR_OFFSET["parasternal"])
    assert miss_mm == pytest.approx(float(np.linalg.norm(off)) * 1e3, abs=1e-6)


def test_heart_prior_cli_writes_its_json(tmp_path, capsys):
    out = tmp_path / "prior.json"
    assert main(["--heart-prior", "--subjects", str(SUBJECT), "--out", str(out)]) == 0
    assert "the env's prior to heart" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["roi"] == "parasternal" and doc["subjects"] == [SUBJECT]
