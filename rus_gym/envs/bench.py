"""Benchmarks of the environments: ``env.<id>.steps_per_s``, ``env.<id>.reset_s``, ``env.<id>.async2_speedup``."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import rus_gym
from rus_gym.bench import Result, median_time, register

_CARDIAC = "RusCardiac-v0"
_SWEEP = "RusSweep3D-v0"


def _subject() -> int:
    from rus_gym.anatomy import subject_ids

    return subject_ids("test")[0]


def _steps_per_s(env: gym.Env, n: int) -> float:
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(rng.uniform(-0.2, 0.2, 3))
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t0)


def _rate(env_id: str) -> Result:
    """Env steps per second in one process, image observations, random residual actions (median of 5)."""
    env = gym.make(env_id, subjects=[_subject()], obs_mode="image")
    _steps_per_s(env, 50)  # warm-up: subject, plan, compiled kernels
    rates = [_steps_per_s(env, 300) for _ in range(5)]
    env.close()
    return Result(float(np.median(rates)), extra={"min": float(np.min(rates)), "max": float(np.max(rates))})


@register(f"env.{_CARDIAC}.steps_per_s", unit="1/s")
def cardiac_steps_per_s() -> Result:
    """RusCardiac-v0 steps per second (see :func:`_rate`); target ≥ 500."""
    return _rate(_CARDIAC)


@register(f"env.{_SWEEP}.steps_per_s", unit="1/s")
def sweep_steps_per_s() -> Result:
    """RusSweep3D-v0 steps per second (see :func:`_rate`); target ≥ 500 (issue #15)."""
    return _rate(_SWEEP)


@register(f"env.{_CARDIAC}.reset_s", unit="s")
def cardiac_reset_s() -> Result:
    """Median reset time with the subject's task cached (scene, simulator and plan built once)."""
    env = gym.make(_CARDIAC, subjects=[_subject()])
    t0 = time.perf_counter()
    env.reset(seed=0)
    first = time.perf_counter() - t0
    med = median_time(lambda: env.reset(), warmup=1, repeat=7)
    env.close()
    return Result(med, extra={"first_reset_s": first})


@register(f"env.{_CARDIAC}.async2_speedup", unit="x")
def cardiac_async_speedup() -> Result:
    """Throughput of 2 async workers over 1 (``gymnasium.make_vec(vectorization_mode='async')``)."""
    sid = _subject()

    def rate(n_envs: int) -> float:
        venv = gym.make_vec(f"rus_gym:{_CARDIAC}", num_envs=n_envs, vectorization_mode="async",
                            subjects=[sid], obs_mode="image")
        venv.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(30):
            venv.step(rng.uniform(-0.2, 0.2, (n_envs, 3)))
        n = 300
        t0 = time.perf_counter()
        for _ in range(n):
            venv.step(rng.uniform(-0.2, 0.2, (n_envs, 3)))
        r = n * n_envs / (time.perf_counter() - t0)
        venv.close()
        return r

    one, two = rate(1), rate(2)
    return Result(two / one, extra={"steps_per_s_1": one, "steps_per_s_2": two})


assert {_CARDIAC, _SWEEP} <= {s["id"] for s in rus_gym.ENVIRONMENTS}
