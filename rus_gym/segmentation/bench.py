"""Benchmarks of the ARUS segmentation (``python -m rus_gym.bench --only segmentation``), one torch thread.

* ``segmentation.fast_ms_per_frame`` — :meth:`Segmenter.predict` of the shipped fast net (depth 4, 8 filters,
  64 × 64 input) on one 128 × 128 uint8 frame, resize and softmax included.
* ``segmentation.paper_ms_per_frame`` — the same call for the paper's U-Net (depth 4, 64 filters, 128 × 128;
  weights untrained: the time does not depend on them).

The issue's names ``segmentation.unet_fast_ms`` / ``segmentation.unet_paper_ms`` are registered as aliases.
"""

from __future__ import annotations

import numpy as np
import torch

from rus_gym.bench import Result, median_time, register
from rus_gym.segmentation.segmenter import Segmenter, load_segmenter, shipped_weights


def _ms_per_frame(seg: Segmenter, repeat: int, number: int) -> float:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(16, 128, 128), dtype=np.uint8)
    state = {"i": 0}

    def one() -> None:
        seg.predict(frames[state["i"] % 16])
        state["i"] += 1

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return median_time(one, warmup=3, repeat=repeat, number=number) * 1e3
    finally:
        torch.set_num_threads(threads)


@register("segmentation.fast_ms_per_frame", unit="ms")
def fast_ms_per_frame() -> Result:
    """Fast U-Net predict() on one 128 × 128 frame, 1 thread (shipped forearm weights)."""
    shipped = shipped_weights("forearm", "fast").is_file()
    seg = load_segmenter("forearm", "fast", pretrained=shipped)
    ms = _ms_per_frame(seg, repeat=9, number=20)
    return Result(ms, extra={"parameters": float(seg.model.n_parameters()), "input_px": float(seg.input_size),
                             "weights": "shipped" if shipped else "untrained"})


@register("segmentation.paper_ms_per_frame", unit="ms")
def paper_ms_per_frame() -> Result:
    """Paper U-Net (depth 4, 64 filters) predict() on one 128 × 128 frame, 1 thread."""
    seg = load_segmenter("forearm", "paper", pretrained=False)
    ms = _ms_per_frame(seg, repeat=5, number=2)
    return Result(ms, extra={"parameters": float(seg.model.n_parameters()), "input_px": float(seg.input_size)})


register("segmentation.unet_fast_ms", unit="ms")(fast_ms_per_frame)
register("segmentation.unet_paper_ms", unit="ms")(paper_ms_per_frame)
