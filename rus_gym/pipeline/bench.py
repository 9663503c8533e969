"""Benchmarks of rus_gym.pipeline: ``python -m rus_gym.bench --only pipeline``."""

from __future__ import annotations

import os
import time

import numpy as np

from rus_gym.bench import Result, median_time, register
from rus_gym.pipeline.synthetic import synthetic_views
from rus_gym.pipeline.tang import plan_cardiac


@register("pipeline.tang.plan_s", unit="s")
def plan_s() -> Result:
    """Tang 2.2–2.3 from three raw 300k-point views (synthetic torso + couch + clutter) to probe poses;
    target ≤ 2 s."""
    views, kp, _ = synthetic_views(np.random.default_rng(0), n_views=3, points_per_view=300_000)
    out: dict[str, int] = {}

    def run() -> None:
        plan = plan_cardiac(views, kp)
        out["paths"] = len(plan.paths)
        out["poses"] = sum(len(p.poses.positions) for p in plan.paths)

    t = median_time(run, warmup=1, repeat=5)
    # process CPU time of one run (all threads): what the wall time would be on an otherwise idle core
    c0 = time.process_time()
    run()
    cpu = time.process_time() - c0
    return Result(
        t,
        extra={"target_s": 2.0, "cpu_s": cpu, "load_avg_1min": os.getloadavg()[0],
               "points_per_view": float(views[0].shape[0]), "paths": float(out["paths"]),
               "poses": float(out["poses"])},
    )
