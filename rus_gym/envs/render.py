"""The composite ``rgb_array`` frame of every environment: the B-mode image on the left, the scene view on the
right, and a strip of traces (force, tilt, …) with their current values underneath."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Label", "Trace", "composite_frame"]

Color = tuple[int, int, int]


@dataclass(frozen=True)
class Trace:
    """A line of the strip: ``values`` mapped from ``[lo, hi]`` onto rows ``[base, base − span]``."""

    values: Sequence[float] | NDArray[np.float64]
    lo: float
    hi: float
    base: int
    span: int
    color: Color


@dataclass(frozen=True)
class Label:
    """A text of the strip at pixel column ``x``."""

    text: str
    x: int
    color: Color


def composite_frame(bmode: NDArray[np.uint8], scene_rgb: NDArray[np.uint8], traces: Sequence[Trace],
                    labels: Sequence[Label], size: int = 256, strip_height: int = 96) -> NDArray[np.uint8]:
    """B-mode (resized to ``size``²) beside the scene view (same height), over a white strip of traces."""
    import cv2

    bm = cv2.resize(bmode, (size, size), interpolation=cv2.INTER_LINEAR)
    left = cv2.cvtColor(bm, cv2.COLOR_GRAY2RGB)
    h, w = scene_rgb.shape[:2]
    right = cv2.resize(scene_rgb, (int(size * w / h), size))
    top = np.concatenate([left, right], axis=1)
    strip = np.full((strip_height, top.shape[1], 3), 255, np.uint8)
    for tr in traces:
        vals = np.asarray(tr.values[-top.shape[1]:], dtype=np.float64)
        if len(vals) > 1:
            xs = np.linspace(0, top.shape[1] - 1, len(vals)).astype(np.int32)
            frac = np.clip((vals - tr.lo) / (tr.hi - tr.lo), 0, 1)
            ys = (tr.base - frac * tr.span).astype(np.int32)
            cv2.polylines(strip, [np.stack([xs, ys], 1)], False, tr.color, 1)
    for lab in labels:
        cv2.putText(strip, lab.text, (lab.x, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, lab.color, 1)
    return np.concatenate([top, strip], axis=0)
