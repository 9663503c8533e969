"""Declared feature tables: one list of (name, low, high, how computed) builds the ``features`` observation's
``Box`` and fills its vector, instead of hand-indexed arrays.

A :class:`Feature` of ``size`` > 1 is a block of entries named ``name_0 … name_{size-1}`` (e.g. Tang's 24
sub-region means). ``compute(env)`` returns the block's value(s) in the units the table declares; the table
writes them in order into one float32 vector and clips it into ``[low, high]``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

__all__ = ["Feature", "FeatureTable"]


@dataclass(frozen=True)
class Feature:
    """One entry (or block of ``size`` entries) of a features observation."""

    name: str
    low: float
    high: float
    compute: Callable[[Any], Any]
    """``compute(env)`` → a float, or ``size`` floats for a block."""
    doc: str = ""
    size: int = 1

    def names(self) -> list[str]:
        return [self.name] if self.size == 1 else [f"{self.name}_{j}" for j in range(self.size)]


class FeatureTable:
    """The features of an env: names, bounds, the observation space and the vector."""

    def __init__(self, features: Sequence[Feature]):
        if not features:
            raise ValueError("features=[] is empty; allowed: at least one Feature")
        self.features = tuple(features)
        names: list[str] = []
        lows: list[float] = []
        highs: list[float] = []
        self._slices: list[tuple[int, int]] = []
        for f in self.features:
            if f.size < 1 or not (f.low < f.high):
                raise ValueError(f"feature {f.name!r}: size={f.size}, low={f.low}, high={f.high}; allowed: "
                                 "size >= 1 and low < high")
            self._slices.append((len(names), len(names) + f.size))
            names += f.names()
            lows += [f.low] * f.size
            highs += [f.high] * f.size
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"feature names {dup} are declared twice; allowed: unique names")
        self.names: tuple[str, ...] = tuple(names)
        self.index: dict[str, int] = {n: i for i, n in enumerate(names)}
        self.low = np.array(lows, np.float32)
        self.high = np.array(highs, np.float32)
        self._scalar = [f.size == 1 for f in self.features]

    def __len__(self) -> int:
        return len(self.names)

    def space(self) -> gym.spaces.Box:
        """``Box(low, high, (n,), float32)``."""
        return gym.spaces.Box(self.low, self.high, (len(self.names),), np.float32)

    def vector(self, env: Any) -> NDArray[np.float32]:
        """Every feature computed on ``env``, as one float32 vector clipped into the bounds."""
        out = np.empty(len(self.names), np.float32)
        for f, (a, b), scalar in zip(self.features, self._slices, self._scalar):
            if scalar:
                out[a] = f.compute(env)
            else:
                out[a:b] = f.compute(env)
        np.clip(out, self.low, self.high, out=out)
        return out

    def describe(self) -> list[tuple[str, float, float, str]]:
        """``(name, low, high, doc)`` per entry, for docs and reports."""
        rows = []
        for f in self.features:
            for n in f.names():
                rows.append((n, f.low, f.high, f.doc))
        return rows
