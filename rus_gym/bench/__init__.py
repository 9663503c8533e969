"""Benchmark harness: ``python -m rus_gym.bench [--only PREFIX] [--json FILE]``.

Subpackages register benchmarks in a module named ``bench`` (``rus_gym/ultrasound/bench.py``,
``policies/bench.py``, …) with :func:`register`; the harness discovers those modules, runs the
benchmarks and writes JSON of this shape (a contract other tools read)::

    {"machine": {"cpu": str, "cores": int, "python": str, "commit": str},
     "results": [{"name": "ultrasound.frames_per_s", "value": 1234.5, "unit": "1/s",
                  "reference": {"name": "pymust.simus", "value": 0.017, "unit": "1/s"} | null,
                  "ratio": 72617.6 | null}]}

A benchmark warms up, repeats and reports the median (:func:`median_time` does that); a reference,
where there is one, is measured in the same run and ``ratio = value / reference.value``.
"""

from __future__ import annotations

import importlib
import pkgutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Benchmark", "Reference", "Result", "discover", "median_time", "register", "registry"]


@dataclass(frozen=True)
class Reference:
    """A measurement of the reference implementation, taken in the same run."""

    name: str
    value: float
    unit: str


@dataclass(frozen=True)
class Result:
    """What a benchmark function returns. ``extra`` is free-form detail printed and saved beside it."""

    value: float
    reference: Reference | None = None
    extra: dict[str, float | str] = field(default_factory=dict)

    @property
    def ratio(self) -> float | None:
        if self.reference is None or self.reference.value == 0:
            return None
        return self.value / self.reference.value


@dataclass(frozen=True)
class Benchmark:
    name: str
    unit: str
    fn: Callable[[], Result | float]
    doc: str


_REGISTRY: dict[str, Benchmark] = {}


def register(name: str, unit: str) -> Callable[[Callable[[], Result | float]], Callable[[], Result | float]]:
    """Decorator: register ``fn()`` (returning a :class:`Result` or a float) as benchmark ``name``."""

    def deco(fn: Callable[[], Result | float]) -> Callable[[], Result | float]:
        if name in _REGISTRY and _REGISTRY[name].fn is not fn:
            raise ValueError(f"benchmark name {name!r} is registered twice")
        doc_lines = (fn.__doc__ or "").strip().splitlines()
        _REGISTRY[name] = Benchmark(name, unit, fn, doc_lines[0] if doc_lines else "")
        return fn

    return deco


def registry() -> dict[str, Benchmark]:
    """The registered benchmarks by name (call :func:`discover` first)."""
    return dict(_REGISTRY)


_PACKAGES = ("rus_gym", "policies", "training", "eval")


def discover() -> list[str]:
    """Import every ``<package>.….bench`` module of the project; returns their names."""
    found: list[str] = []
    for pkg_name in _PACKAGES:
        try:
            pkg = importlib.import_module(pkg_name)
        except ModuleNotFoundError:
            continue
        for info in pkgutil.walk_packages(pkg.__path__, prefix=f"{pkg_name}."):
            if info.name.rsplit(".", 1)[-1] == "bench" and info.name != "rus_gym.bench":
                importlib.import_module(info.name)
                found.append(info.name)
    return found


def median_time(fn: Callable[[], object], *, warmup: int = 2, repeat: int = 7, number: int = 1) -> float:
    """Median wall time of one call of ``fn`` in seconds: ``warmup`` untimed runs, then ``repeat`` timed
    batches of ``number`` calls each."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return float(np.median(times))
