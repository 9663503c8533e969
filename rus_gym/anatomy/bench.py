"""Benchmarks of rus_gym.anatomy: ``python -m rus_gym.bench --only anatomy``.

``anatomy.build_s``: seconds to build a subject from its id with no cache — parameters, shapes, the
skin height map and mesh, the 3 mm whole-body volume and both cardiac volumes (0.5 mm near field and
1 mm deep field), i.e. what a cardiac environment needs. The issue's budget is ≤ 2 s. ``extra`` also
reports all windows, a disk-cache read and the memory of the cardiac set.
"""

from __future__ import annotations

import tempfile
import time

from rus_gym.anatomy.params import draw_params
from rus_gym.anatomy.subject import build_subject, clear_memory_cache, make_subject
from rus_gym.bench import Result, median_time, register


def _build_cardiac() -> int:
    s = build_subject(draw_params(1100), 1100, cache=False)
    vols = s.volumes_for("cardiac")
    return sum(v.labels.nbytes for v in vols)


@register("anatomy.build_s", unit="s")
def build_s() -> Result:
    """Build one subject (surface + coarse + cardiac volumes) without any cache."""
    t = median_time(_build_cardiac, warmup=1, repeat=3)
    nbytes = _build_cardiac()
    t0 = time.perf_counter()
    s = build_subject(draw_params(1101), 1101, cache=False)
    for name in s.windows:
        s.windows[name]
    t_all = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        make_subject(1102, cache=d).volumes_for("cardiac")
        clear_memory_cache()
        t0 = time.perf_counter()
        make_subject(1102, cache=d).volumes_for("cardiac")
        t_read = time.perf_counter() - t0
        clear_memory_cache()
    return Result(
        t,
        extra={
            "all_windows_s": round(t_all, 3),
            "cache_read_cardiac_s": round(t_read, 3),
            "cardiac_set_MB": round(nbytes / 1e6, 1),
        },
    )
