"""Benchmarks of rus_gym.control: ``python -m rus_gym.bench --only control``."""

from __future__ import annotations

import numpy as np

from rus_gym.bench import Result, median_time, register
from rus_gym.control.isc import ImageSteeringController, default_region


@register("control.isc_us_per_frame", unit="us")
def isc_us_per_frame() -> Result:
    """ISC (Tang Algorithm 1) on one 128×128 uint8 frame, m = 24, index maps precomputed; target ≤ 200 µs."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(64, 128, 128), dtype=np.uint8)
    isc = ImageSteeringController(default_region((128, 128), m=24))
    state = {"i": 0}

    def one() -> None:
        isc(frames[state["i"] % 64])
        state["i"] += 1

    t = median_time(one, warmup=50, repeat=15, number=200)
    return Result(t * 1e6, extra={"target_us": 200.0, "pixels_in_omega": float(isc.region.counts.sum())})
