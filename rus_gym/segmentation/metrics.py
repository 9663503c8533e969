"""Dice and IoU per class, as in ARUS Tables II–III (003_5c615332ef8e7054.txt, II-I item 1.3).

For class ``c`` with predicted pixels ``P`` and true pixels ``T`` pooled over all evaluated frames:
``Dice = 2|P∩T| / (|P| + |T|)``, ``IoU = |P∩T| / |P∪T|``. "Overall" is the mean over the foreground classes
(the paper's tables list the foreground classes and an overall row). A class absent from both prediction and
truth has no score (NaN) and is left out of the mean.

Note: per class IoU ≤ Dice always (IoU = Dice / (2 − Dice)); the paper's tables report IoU above Dice, which
only a different IoU (e.g. Keras' ``MeanIoU`` averaged with the background class) can give. We report the
per-class definitions above and, beside them, ``mean_iou_with_background`` for comparison.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ConfusionCounter", "dice_iou", "markdown_table"]


class ConfusionCounter:
    """Accumulates the ``C × C`` confusion matrix (rows = truth, columns = prediction) over batches."""

    def __init__(self, n_classes: int):
        self.n = int(n_classes)
        self.matrix = np.zeros((self.n, self.n), np.int64)

    def update(self, pred: NDArray[np.integer[Any]], truth: NDArray[np.integer[Any]]) -> None:
        p = np.asarray(pred).ravel().astype(np.int64)
        t = np.asarray(truth).ravel().astype(np.int64)
        if p.shape != t.shape:
            raise ValueError(f"pred and truth must have the same size, got {p.size} and {t.size}")
        if p.size and (min(p.min(), t.min()) < 0 or max(p.max(), t.max()) >= self.n):
            raise ValueError(f"class indices must lie in [0, {self.n - 1}]")
        self.matrix += np.bincount(t * self.n + p, minlength=self.n * self.n).reshape(self.n, self.n)

    def scores(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per-class ``(dice, iou)``, NaN for a class with no predicted and no true pixel."""
        m = self.matrix.astype(np.float64)
        tp = np.diag(m)
        fp = m.sum(axis=0) - tp
        fn = m.sum(axis=1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            dice = np.where(tp + fp + fn > 0, 2 * tp / (2 * tp + fp + fn), np.nan)
            iou = np.where(tp + fp + fn > 0, tp / (tp + fp + fn), np.nan)
        return dice, iou


def dice_iou(pred: NDArray[np.integer[Any]], truth: NDArray[np.integer[Any]], n_classes: int,
             ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Per-class Dice and IoU of one prediction (pooled over all its pixels)."""
    c = ConfusionCounter(n_classes)
    c.update(pred, truth)
    return c.scores()


def report(counter: ConfusionCounter, classes: Sequence[str]) -> dict[str, Any]:
    """The JSON-able report of a counter: per-class Dice/IoU/true-pixel share and the overall means."""
    dice, iou = counter.scores()
    support = counter.matrix.sum(axis=1)
    total = max(int(support.sum()), 1)
    per = {name: {"dice": _num(dice[k]), "iou": _num(iou[k]), "pixels": int(support[k]),
                  "share": float(support[k]) / total} for k, name in enumerate(classes)}
    fg = slice(1, None)
    return {
        "classes": per,
        "overall": {"dice": _num(np.nanmean(dice[fg])) if np.isfinite(dice[fg]).any() else None,
                    "iou": _num(np.nanmean(iou[fg])) if np.isfinite(iou[fg]).any() else None},
        "mean_iou_with_background": _num(np.nanmean(iou)),
        "pixel_accuracy": float(np.trace(counter.matrix)) / total,
    }


def _num(v: Any) -> float | None:
    return None if not np.isfinite(v) else float(v)


def markdown_table(rep: dict[str, Any], title: str = "") -> str:
    """Table II/III layout: Class | Dice Score | IoU, foreground classes then Overall."""
    def f(v: float | None) -> str:
        return "—" if v is None else f"{v:.2f}"

    lines = [f"**{title}**", ""] if title else []
    lines += ["| Class | Dice Score | IoU | true pixels |", "|---|---|---|---|"]
    for k, (name, s) in enumerate(rep["classes"].items()):
        if k == 0:
            continue
        lines.append(f"| {name} (class {k}) | {f(s['dice'])} | {f(s['iou'])} | {100 * s['share']:.2f} % |")
    lines.append(f"| Overall | {f(rep['overall']['dice'])} | {f(rep['overall']['iou'])} | |")
    return "\n".join(lines)
