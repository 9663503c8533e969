"""Suite-wide test set-up: headless MuJoCo, a private on-disk cache, and single-threaded BLAS."""

from __future__ import annotations

import atexit
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# Subject and texture caches go to a per-run temporary directory so tests never read a stale user cache; it is
# removed when the run ends (a suite run builds 3-4 GB of subjects there, and every run left its copy in /tmp).
# A cache the caller names in RUS_GYM_CACHE is theirs and stays.
if "RUS_GYM_CACHE" not in os.environ:
    _run_cache = tempfile.mkdtemp(prefix="rus_gym_test_cache_")
    os.environ["RUS_GYM_CACHE"] = _run_cache
    atexit.register(shutil.rmtree, _run_cache, ignore_errors=True)
os.environ.setdefault("OMP_NUM_THREADS", "1")


@pytest.fixture(autouse=True, scope="module")
def _ray_shut_down_after_the_module() -> Iterator[None]:
    """A Ray instance a test module started (and its live actors, which hold the CPUs a 2-CPU instance has)
    ends with the module, so the next module's actors can be scheduled and its import path is its own."""
    yield
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()
