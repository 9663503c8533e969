"""training.callbacks: signal handling, checkpoint files, the resumable evaluation log."""

from __future__ import annotations

import os
import signal
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from training.callbacks import GracefulStop, ResumableEvalCallback, latest_checkpoint, save_checkpoint

th.set_num_threads(1)


def test_graceful_stop_records_the_first_signal_and_raises_on_the_second() -> None:
    before = signal.getsignal(signal.SIGINT)
    with GracefulStop() as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested and stop.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before


def test_checkpoint_files_and_latest(tmp_path: Path) -> None:
    env = gym.make("Pendulum-v1")
    model = SAC(
        "MlpPolicy",
        env,
        buffer_size=50,
        learning_starts=5,
        batch_size=4,
        device="cpu",
        seed=0,
        policy_kwargs={"net_arch": [4]},
    )
    model.learn(10)
    first = save_checkpoint(model, tmp_path)
    assert first.steps == 10 and first.model.name == "rl_model_10_steps.zip"
    assert first.replay_buffer is not None and first.replay_buffer.is_file() and first.vecnormalize is None
    model.learn(5, reset_num_timesteps=False)
    second = save_checkpoint(model, tmp_path)
    (tmp_path / "rl_model_999_steps.zip.tmp").write_bytes(b"")  # an unfinished write is no checkpoint
    (tmp_path / ".tmp-1-rl_model_998_steps.zip").write_bytes(b"")
    latest = latest_checkpoint(tmp_path)
    assert latest == second and latest.steps == 15
    assert not first.replay_buffer.exists()  # only the newest replay buffer is kept
    assert first.model.is_file()
    with pytest.raises(FileNotFoundError, match="nothing to resume"):
        latest_checkpoint(tmp_path / "empty")


def test_resumable_eval_callback_continues_the_log(tmp_path: Path) -> None:
    np.savez(
        tmp_path / "evaluations.npz",
        timesteps=np.array([10, 20]),
        results=np.array([[-5.0, -7.0], [-1.0, -3.0]]),
        ep_lengths=np.array([[4, 4], [4, 4]]),
    )
    env = DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1", max_episode_steps=4))])
    cb = ResumableEvalCallback(env, log_path=str(tmp_path), n_eval_episodes=2, eval_freq=1, verbose=0)
    cb.restore()
    assert cb.evaluations_timesteps == [10, 20]
    assert cb.best_mean_reward == pytest.approx(-2.0)
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=8,
        batch_size=8,
        n_epochs=1,
        device="cpu",
        seed=0,
        policy_kwargs={"net_arch": [4]},
    )
    model.num_timesteps = 20
    model.learn(1, callback=cb, reset_num_timesteps=False)
    with np.load(tmp_path / "evaluations.npz") as data:
        assert list(data["timesteps"][:2]) == [10, 20] and len(data["timesteps"]) > 2
    fine_tuned = ResumableEvalCallback(env, log_path=str(tmp_path), verbose=0)
    fine_tuned.restore(since=10)  # the task changed at 10: only the evaluation at 20 scored the new one
    assert fine_tuned.evaluations_timesteps[:2] == [10, 20]
    assert fine_tuned.best_mean_reward == pytest.approx(-2.0)
    fresh = ResumableEvalCallback(env, log_path=str(tmp_path), verbose=0)
    fresh.restore(since=int(fresh_max := max(fine_tuned.evaluations_timesteps)))
    assert fresh.best_mean_reward == -np.inf, fresh_max  # nothing after the change yet: any model is the best
    earlier = ResumableEvalCallback(env, log_path=str(tmp_path), verbose=0)
    earlier.restore(until=15)  # resumed from the checkpoint at 15: the evaluation at 20 was of a discarded future
    assert earlier.evaluations_timesteps == [10] and earlier.best_mean_reward == pytest.approx(-6.0)
    assert len(earlier.evaluations_results) == len(earlier.evaluations_length) == 1
    (tmp_path / "evaluations.npz").write_bytes(b"garbage")
    from rus_gym.errors import CorruptFileError

    with pytest.raises(CorruptFileError, match="evaluations"):
        ResumableEvalCallback(env, log_path=str(tmp_path)).restore()


def test_a_stop_signal_abandons_a_running_evaluation(tmp_path: Path) -> None:
    env = DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1", max_episode_steps=50))])
    stop = GracefulStop()
    cb = ResumableEvalCallback(
        env, log_path=str(tmp_path), n_eval_episodes=3, eval_freq=1, verbose=0, stop=stop
    )
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=8,
        batch_size=8,
        n_epochs=1,
        device="cpu",
        seed=0,
        policy_kwargs={"net_arch": [4]},
    )
    steps_in_eval = []

    def count(locals_: dict, globals_: dict) -> None:
        steps_in_eval.append(1)
        if len(steps_in_eval) == 10:
            stop.signum = signal.SIGTERM  # as GracefulStop's handler would

    original = cb._log_success_callback
    cb._log_success_callback = lambda l, g: (count(l, g), original(l, g))  # type: ignore[method-assign]
    model.learn(8, callback=cb)
    assert len(steps_in_eval) == 10  # abandoned at the step the signal came in, not after 150 steps
    assert cb.evaluations_timesteps == [] and not (tmp_path / "evaluations.npz").exists()
    assert model.num_timesteps == 1


def test_skipped_subjects_are_collected_from_every_worker():
    """The callback merges the workers' ``failed_subjects`` and ignores envs that have none (asking a
    SubprocVecEnv worker for a missing attribute would kill it)."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from training.callbacks import SkippedSubjects

    class WithRecord(gym.Wrapper):
        def __init__(self, env, failed):
            super().__init__(env)
            self.failed_subjects = failed

    venv = DummyVecEnv([lambda: WithRecord(gym.make("Pendulum-v1"), {3: "no view"}),
                        lambda: WithRecord(gym.make("Pendulum-v1"), {3: "no view", 5: "IK"})])
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8, device="cpu")
    cb = SkippedSubjects()
    cb.init_callback(model)
    cb.collect()
    assert cb.failed == {3: "no view", 5: "IK"}
    plain = PPO("MlpPolicy", DummyVecEnv([lambda: gym.make("Pendulum-v1")]), n_steps=8, batch_size=8, device="cpu")
    cb2 = SkippedSubjects()
    cb2.init_callback(plain)
    cb2.collect()
    assert cb2.failed == {}


@pytest.mark.parametrize("eval_seed", [None, 7])
def test_eval_seed_makes_every_evaluation_play_the_same_episodes(tmp_path: Path, eval_seed: int | None) -> None:
    """Eight evaluations of one policy (PPO collects its 8-step rollout before the first update): with
    ``eval_seed`` they score the same, episode by episode; without it each draws new start states."""
    env = DummyVecEnv([lambda: Monitor(gym.make("Pendulum-v1", max_episode_steps=20))])
    cb = ResumableEvalCallback(env, log_path=str(tmp_path), n_eval_episodes=2, eval_freq=1, verbose=0,
                               eval_seed=eval_seed)
    model = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=8, batch_size=8, n_epochs=1, device="cpu", seed=0,
                policy_kwargs={"net_arch": [4]})
    model.learn(4, callback=cb)
    results = np.array(cb.evaluations_results)
    assert results.shape == (8, 2)
    same = bool(np.all(results == results[0]))
    assert same == (eval_seed is not None), results
    assert results[0, 0] != results[0, 1]  # two different episodes within an evaluation
