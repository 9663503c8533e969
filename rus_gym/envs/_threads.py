"""Keep the OpenBLAS thread pools idle while an environment steps.

An env step makes many tiny linear-algebra calls (the IK's damped least squares in numba, which calls scipy's
OpenBLAS, 3×3 and 4×4 products in numpy). Some of them wake an OpenBLAS worker thread, which then spins for
work that never pays off at these sizes: about 10–20 % more CPU per step in one process, and with several
vector-env workers on few cores the spinning threads compete with the workers themselves. :func:`single_blas`
limits every loaded OpenBLAS to one thread for the duration of a call and restores the previous counts
afterwards (no lasting change to the process; results are bit-identical, the small calls never split work).
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager

# (setter, getter) symbol pairs of the OpenBLAS builds shipped with numpy (64-bit ints), scipy and OpenCV
_SYMBOLS = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)
_pools: list[tuple[Callable[[int], None], Callable[[], int]]] | None = None
_seen: frozenset[str] = frozenset()


def _loaded_openblas() -> frozenset[str]:
    """Paths of the OpenBLAS libraries mapped into this process (Linux; empty elsewhere)."""
    try:
        with open(f"/proc/{os.getpid()}/maps") as f:
            return frozenset(line.split()[-1] for line in f if "openblas" in line.lower() and "/" in line)
    except OSError:
        return frozenset()


def refresh() -> None:
    """Look for OpenBLAS libraries loaded since the last call (cheap to repeat; call after building a task)."""
    global _pools, _seen
    paths = _loaded_openblas()
    if _pools is not None and paths == _seen:
        return
    pools = []
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for set_name, get_name in _SYMBOLS:
            setter, getter = getattr(lib, set_name, None), getattr(lib, get_name, None)
            if setter is not None and getter is not None:
                setter.argtypes, setter.restype = [ctypes.c_int], None
                getter.argtypes, getter.restype = [], ctypes.c_int
                pools.append((setter, getter))
                break
    _pools, _seen = pools, paths


@contextmanager
def single_blas() -> Iterator[None]:
    """Run the body with every known OpenBLAS pool at one thread; the previous counts are restored after."""
    if _pools is None:
        refresh()
    changed = []
    for setter, getter in _pools or ():
        n = getter()
        if n != 1:
            setter(1)
            changed.append((setter, n))
    try:
        yield
    finally:
        for setter, n in changed:
            setter(n)
