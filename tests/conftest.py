"""Suite-wide test set-up: headless MuJoCo, a private on-disk cache, and single-threaded BLAS."""

from __future__ import annotations

import os
import tempfile

os.environ.setdefault("MUJOCO_GL", "egl")
# Subject and texture caches go to a per-run temporary directory so tests never read a stale user cache.
os.environ.setdefault("RUS_GYM_CACHE", tempfile.mkdtemp(prefix="rus_gym_test_cache_"))
os.environ.setdefault("OMP_NUM_THREADS", "1")
