"""Benchmarks of evaluation: ``python -m rus_gym.bench --only eval.``

``eval.ray_scaling`` (issue #18): episodes per second of ``eval.compare``'s Ray backend with 2 workers over 1
(a local Ray instance with 2 CPUs; RusCardiac-v0, the paper's ``isc_admittance`` law, 150-step episodes on two
built test subjects, alternating; the workers warmed up on both first, so the figure is the steady-state rate, not
the start-up). Target ≥ 1.7 on a 2-core machine — which it can only reach when nothing else runs on the cores.
"""

from __future__ import annotations

import os
import time

from rus_gym.bench import Result, register

_ENV = "RusCardiac-v0"
_STEPS = 150


def _jobs(n: int, ids: list[int], start: int = 0) -> list:
    from eval.ray_backend import EpisodeJob

    return [EpisodeJob(index=start + i, env_id=_ENV, env_kwargs={}, subjects=ids, policy_name="isc_admittance",
                       policy="isc_admittance", subject=ids[i % len(ids)], seed=i, n_frames=0, max_steps=_STEPS)
            for i in range(n)]


def episodes_per_s(workers: int, ids: list[int], n: int) -> float:
    """Episodes per second of ``n`` episodes on ``workers`` (already warm) Ray workers."""
    from eval.ray_backend import run_episodes

    t0 = time.perf_counter()
    out = run_episodes(_jobs(n, ids), workers=workers)
    dt = time.perf_counter() - t0
    if any(o.episode is None for o in out):
        raise RuntimeError(f"an episode of the scaling bench failed: {[o.error for o in out if o.error]}")
    return n / dt


@register("eval.ray_scaling", unit="x")
def ray_scaling() -> Result:
    """Episodes/s of the Ray backend with 2 workers over 1 (see the module docstring); target ≥ 1.7."""
    from eval.ray_backend import _actors, init
    from rus_gym.anatomy import subject_ids
    from rus_gym.anatomy.bench import prepare_store

    ids = subject_ids("test")[:2]
    prepare_store(_ENV, ids)
    ray = init(num_cpus=2)
    for actor in _actors(ray, 2, ()):  # each worker: the tasks of both subjects built, kernels compiled
        ray.get([actor.run.remote(job) for job in _jobs(2, ids)])
    one = episodes_per_s(1, ids, 8)
    two = episodes_per_s(2, ids, 16)
    return Result(two / one, extra={"episodes_per_s_1": round(one, 3), "episodes_per_s_2": round(two, 3),
                                    "steps_per_episode": _STEPS, "load_average_1min": os.getloadavg()[0]})
