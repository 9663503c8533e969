"""eval.rollout: episode metrics, traces, frames, and fixing subjects in any env."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from eval_toyenvs import LENGTH, TrackPolicy, ZeroPolicy

from eval.rollout import (
    EnvFactory,
    EpisodePlan,
    FrameSampler,
    episode_metrics,
    episode_seeds,
    rollout,
    run_episode,
    scalar,
    to_uint8_image,
)


def test_episode_metrics_from_hand_made_steps():
    infos = [
        {
            "force_error": 1.0,
            "reward_a": 0.5,
            "q": np.float32(0.25),
            "pos": np.zeros(3),
            "name": "x",
            "subject": 3,
        },
        {"force_error": -3.0, "reward_a": 1.5, "q": np.array(0.75), "flag": True, "bad": math.nan},
    ]
    m = episode_metrics([1.0, 2.5], infos, terminated=True, truncated=False)
    assert m["return"] == 3.5 and m["length"] == 2.0
    assert m["terminated"] == 1.0 and m["truncated"] == 0.0
    assert m["force_rmse"] == pytest.approx(math.sqrt((1.0 + 9.0) / 2))
    assert m["mean_force_error"] == -1.0
    assert m["mean_reward_a"] == 1.0
    assert m["mean_q"] == 0.5
    assert m["mean_flag"] == 1.0  # only steps that report a key count
    assert not {"mean_pos", "mean_name", "mean_bad", "mean_subject"} & set(m)


def test_no_force_rmse_without_force_error():
    assert "force_rmse" not in episode_metrics([0.0], [{"force": 5.0}], False, True)


def test_scalar_accepts_only_real_scalars():
    assert scalar(3) == 3.0 and scalar(np.int64(2)) == 2.0 and scalar(np.array([4.0])) == 4.0
    assert scalar(np.bool_(True)) == 1.0
    assert scalar("1") is None and scalar(np.zeros(2)) is None and scalar(None) is None


def test_to_uint8_image_layouts():
    chw = np.ones((3, 8, 10)) * 0.5
    out = to_uint8_image(chw)
    assert out.shape == (8, 10, 3) and out.dtype == np.uint8 and out.max() == 127
    assert to_uint8_image(np.zeros((1, 8, 8), dtype=np.uint8)).shape == (8, 8)
    assert to_uint8_image(np.zeros((8, 8, 4), dtype=np.uint8)).shape == (8, 8, 3)
    big = to_uint8_image(np.full((400, 300), 200.0), max_side=100)
    assert max(big.shape) <= 100 and big[0, 0] == 200
    assert to_uint8_image(np.zeros(5)) is None
    assert to_uint8_image(None) is None


def test_frame_sampler_is_bounded_and_even():
    s = FrameSampler(5)
    offered = 0
    for step in range(1001):
        if s.wants(step):
            offered += 1
            s.add(step, np.array(step))
        assert len(s._kept) <= 10
    frames = [int(f) for f in s.frames()]
    assert len(frames) == 5 and frames[0] == 0
    gaps = np.diff(frames)
    assert gaps.min() > 0 and gaps.max() <= 2 * gaps.min()
    assert frames[-1] >= 800
    assert offered < 100  # frames off the stride are never rendered
    with pytest.raises(ValueError, match="k=0"):
        FrameSampler(0)


def test_run_episode_records_signals_traces_and_frames():
    env = gym.make("EvalToyRus-v0", subjects=[7, 9], render_mode="rgb_array")
    ep = run_episode(env, TrackPolicy(env), policy_name="t", seed=4, reset_options={"subject": 9}, n_frames=4)
    assert ep.subject == 9 and ep.seed == 4 and ep.key == (9, 4)
    assert ep.metrics["length"] == LENGTH and ep.metrics["terminated"] == 1.0
    for key in ("progress", "steering_angle", "force", "force_error", "image_quality", "mu0"):
        assert ep.traces[key].shape == (LENGTH,)
    assert ep.traces["progress"][-1] == 1.0
    assert ep.traces["probe_position"].shape == (LENGTH, 3)
    assert ep.metrics["mean_image_quality"] == pytest.approx(ep.traces["image_quality"].mean())
    assert ep.metrics["force_rmse"] == pytest.approx(np.sqrt(np.mean(ep.traces["force_error"] ** 2)))
    assert len(ep.frames) == 4 and ep.frames[0].shape == (24, 32, 3)
    assert (
        ep.frame_steps[0] == 0 and ep.frame_steps[-1] == LENGTH and ep.frame_steps == sorted(ep.frame_steps)
    )
    again = run_episode(env, TrackPolicy(env), policy_name="t", seed=4, reset_options={"subject": 9})
    assert again.metrics == ep.metrics and again.frames == []
    env.close()


def test_image_observation_frames_and_step_cap():
    env = gym.make("EvalToyPlain-v0")
    ep = run_episode(env, ZeroPolicy(env), policy_name="z", seed=0, n_frames=3, max_steps=4)
    assert ep.metrics["length"] == 4 and ep.metrics["truncated"] == 1.0 and ep.metrics["terminated"] == 0.0
    assert [f.shape for f in ep.frames] == [(16, 16)] * 3
    assert int(ep.frames[-1][0, 0]) == 80  # the last kept frame is the observation after step 4
    assert ep.frame_steps == [0, 2, 4]
    with pytest.raises(ValueError, match="max_steps=0"):
        run_episode(env, ZeroPolicy(env), policy_name="z", seed=0, max_steps=0)
    env.close()


def test_factory_fixes_subjects_with_the_reset_option():
    with EnvFactory("EvalToyRus-v0", [7, 9]) as f:
        env, opts = f.env_for(9)
        assert opts == {"subject": 9} and f.takes_subjects and f.takes_subject_option
        assert f.env_for(7)[0] is env  # one env for all subjects
        eps = rollout(f, ZeroPolicy(env), EpisodePlan(f.fixed_subjects(), [0, 1]), policy_name="z")
    assert [ep.key for ep in eps] == [(7, 0), (7, 1), (9, 0), (9, 1)]
    assert len(eps[0].frames) > 0 and all(not ep.frames for ep in eps[1:])


def test_factory_notices_an_ignored_subject_option():
    with EnvFactory("EvalToyIgnoreOption-v0", [7, 9]) as f:
        env7, opts7 = f.env_for(7)
        env9, opts9 = f.env_for(9)
        assert f.takes_subject_option is False and opts7 is None and opts9 is None
        assert env7 is not env9
        ep = run_episode(env9, ZeroPolicy(env9), policy_name="z", seed=0, reset_options=opts9)
    assert ep.subject == 9


def test_factory_without_subjects_keyword_warns_and_runs_unfixed():
    with EnvFactory("EvalToyPlain-v0", [1, 2]) as f, pytest.warns(UserWarning, match="takes no 'subjects'"):
        env, opts = f.env_for(None)
    assert f.fixed_subjects() == [None] and opts is None and env is not None


def test_episode_seeds():
    assert episode_seeds(5, 3) == [5, 6, 7]
    with pytest.raises(ValueError, match="episodes=0"):
        episode_seeds(0, 0)
    with pytest.raises(ValueError, match="seed=-1"):
        episode_seeds(-1, 2)


def test_declared_signals_are_traced_beyond_the_default_keys():
    """An env's declared signals get per-step traces even when they are not among TRACE_KEYS."""
    from eval.rollout import TRACE_KEYS, run_episode
    from rus_gym.envs.base import Signal

    class WithTilt(gym.Wrapper):
        def step(self, action):
            obs, r, term, trunc, info = self.env.step(action)
            return obs, r, term, trunc, {**info, "tilt": 0.5 * info["steering_angle"]}

    env = WithTilt(gym.make("EvalToyRus-v0"))
    env.unwrapped.signals = (*type(env.unwrapped).signals, Signal("tilt", "rad"))
    assert "tilt" not in TRACE_KEYS
    ep = run_episode(env, ZeroPolicy(env), policy_name="zero", seed=0)
    np.testing.assert_allclose(ep.traces["tilt"], 0.5 * ep.traces["steering_angle"])
    env.close()
