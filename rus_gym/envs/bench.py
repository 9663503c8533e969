"""Benchmarks of the environments: ``env.<id>.steps_per_s``, ``env.<id>.reset_s``, ``env.<id>.async2_speedup``,
``env.RusCardiac-v0.reset_new_subject_s`` (issue #18: median reset onto a built subject of the store that this
process has not loaded yet — its volumes memory-mapped, its plan read — against the same with private copies)."""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import rus_gym
from rus_gym.bench import Result, median_time, register

_CARDIAC = "RusCardiac-v0"
_SWEEP = "RusSweep3D-v0"
_FORENSIC = "RusForensic-v0"
_MUSCLE = "RusMuscle-v0"


def _subject() -> int:
    from rus_gym.anatomy import subject_ids

    return subject_ids("test")[0]


def _steps_per_s(env: gym.Env, n: int) -> tuple[float, float]:
    """``n`` random residual steps from a reset: (steps per wall second, steps per CPU second of the process)."""
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        _, _, term, trunc, _ = env.step(rng.uniform(-0.2, 0.2, 3))
        if term or trunc:
            env.reset()
    return n / (time.perf_counter() - t0), n / max(time.process_time() - c0, 1e-9)


def _rate(env_id: str) -> Result:
    """Env steps per second in one process, image observations, random residual actions (median of 5).
    ``cpu_steps_per_s``: the same steps per CPU second of the process — what one unshared core gives, the
    figure to compare across runs on a shared host, where the wall rate moves with the neighbours."""
    env = gym.make(env_id, subjects=[_subject()], obs_mode="image")
    _steps_per_s(env, 50)  # warm-up: subject, plan, compiled kernels
    runs = [_steps_per_s(env, 300) for _ in range(5)]
    env.close()
    rates = [w for w, _ in runs]
    return Result(float(np.median(rates)), extra={"min": float(np.min(rates)), "max": float(np.max(rates)),
                                                  "cpu_steps_per_s": float(np.median([c for _, c in runs]))})


@register(f"env.{_CARDIAC}.steps_per_s", unit="1/s")
def cardiac_steps_per_s() -> Result:
    """RusCardiac-v0 steps per second (see :func:`_rate`); target ≥ 500."""
    return _rate(_CARDIAC)


@register(f"env.{_SWEEP}.steps_per_s", unit="1/s")
def sweep_steps_per_s() -> Result:
    """RusSweep3D-v0 steps per second (see :func:`_rate`); target ≥ 500 (issue #15)."""
    return _rate(_SWEEP)


@register(f"env.{_FORENSIC}.steps_per_s", unit="1/s")
def forensic_steps_per_s() -> Result:
    """RusForensic-v0 steps per second (see :func:`_rate`; the episode's target drawn by the reset seed)."""
    return _rate(_FORENSIC)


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


def _new_subject_resets(conn: object, env_id: str, ids: list[int], mmap: bool) -> None:
    """In a fresh process: warm up on ``ids[0]``, then reset once onto each other subject; send the times."""
    import os

    os.environ["RUS_GYM_MMAP"] = "1" if mmap else "0"
    import rus_gym  # noqa: F401

    env = gym.make(env_id, subjects=ids)
    env.reset(seed=0, options={"subject": ids[0]})  # compiled kernels, first MuJoCo model
    times = []
    for s in ids[1:]:
        t0 = time.perf_counter()
        env.reset(seed=0, options={"subject": s})
        times.append(time.perf_counter() - t0)
    env.close()
    conn.send(times)  # type: ignore[attr-defined]


def _fresh_process_resets(env_id: str, ids: list[int], mmap: bool) -> list[float]:
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    parent, child = ctx.Pipe()
    p = ctx.Process(target=_new_subject_resets, args=(child, env_id, ids, mmap))
    p.start()
    times: list[float] = parent.recv()
    p.join()
    return times


@register(f"env.{_CARDIAC}.reset_new_subject_s", unit="s")
def cardiac_reset_new_subject_s() -> Result:
    """Median reset onto a built train subject not yet in the process (store: volumes memory-mapped, plan
    cached); reference: the same subjects with private copies (``RUS_GYM_MMAP=0``). Target ≤ 0.5 s (#18)."""
    from rus_gym.anatomy import subject_ids
    from rus_gym.anatomy.bench import prepare_store
    from rus_gym.bench import Reference

    ids = subject_ids("train")[:7]
    prepare_store(_CARDIAC, ids)
    mapped = _fresh_process_resets(_CARDIAC, ids, mmap=True)
    private = _fresh_process_resets(_CARDIAC, ids, mmap=False)
    return Result(
        float(np.median(mapped)),
        reference=Reference("private copies (RUS_GYM_MMAP=0)", float(np.median(private)), "s"),
        extra={"max_s": float(np.max(mapped)), "n_subjects": len(mapped)},
    )


assert {_CARDIAC, _SWEEP, _FORENSIC, _MUSCLE} <= {s["id"] for s in rus_gym.ENVIRONMENTS}


@register(f"env.{_MUSCLE}.steps_per_s", unit="1/s")
def muscle_steps_per_s() -> Result:
    """RusMuscle-v0 steps per second (see :func:`_rate`: image observations, the default ``label_noise``
    segmentation, the Panda's torque law at 1020 Hz); target ≥ 500 (issue #17)."""
    return _rate(_MUSCLE)
