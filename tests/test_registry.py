"""Walks the registration table of rus_gym: every id is versioned, constructible and unique."""

from __future__ import annotations

import pickle
import re

import gymnasium as gym
import pytest

import rus_gym
from rus_gym.errors import SubjectSetupError, UnknownNameError, check_choice

IDS = [spec["id"] for spec in rus_gym.ENVIRONMENTS]


def test_table_is_flat_and_versioned():
    assert len(set(IDS)) == len(IDS)
    for spec in rus_gym.ENVIRONMENTS:
        assert re.fullmatch(r"Rus[A-Z][A-Za-z0-9]*-v\d+", spec["id"]), spec["id"]
        assert isinstance(spec["entry_point"], str) and ":" in spec["entry_point"]
        assert spec.get("max_episode_steps") is None or spec["max_episode_steps"] > 0


@pytest.mark.parametrize("env_id", IDS)
def test_registered_and_constructible(env_id):
    assert env_id in gym.registry
    env = gym.make(env_id)
    try:
        obs, info = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def test_unknown_name_suggests_closest():
    with pytest.raises(UnknownNameError, match="did you mean 'RusCardiac-v0'") as e:
        check_choice("env_id", "RusCardaic-v0", ["RusCardiac-v0", "RusMuscle-v0"])
    assert "Allowed: RusCardiac-v0, RusMuscle-v0" in str(e.value)
    assert isinstance(e.value, KeyError)


def test_errors_cross_a_process_boundary_whole():
    """A worker's error reaches the parent (process pool, Ray) with its message and fields, not as a TypeError
    raised while unpickling it."""
    e = pickle.loads(pickle.dumps(UnknownNameError("policy", "nope", ["zoo:ppo", "random"])))
    assert isinstance(e, KeyError) and e.value == "nope" and e.allowed == ["random", "zoo:ppo"]
    assert str(e) == str(UnknownNameError("policy", "nope", ["zoo:ppo", "random"]))
    s = pickle.loads(pickle.dumps(SubjectSetupError(1100, ValueError("no keypoints"))))
    assert isinstance(s, RuntimeError) and s.subject == 1100 and isinstance(s.cause, ValueError)
    assert str(s) == "subject 1100 cannot be set up: ValueError: no keypoints"


def test_parse_ids_takes_lists_ranges_and_negative_ids() -> None:
    import pytest

    from rus_gym.cli_args import parse_ids

    assert parse_ids("1100-1102,5, -7") == [1100, 1101, 1102, 5, -7]
    for bad in ("", "a", "1-2-3"):
        with pytest.raises(ValueError, match="subjects="):
            parse_ids(bad)
