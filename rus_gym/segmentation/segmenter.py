"""Inference: a trained U-Net behind ``predict(bmode) -> (labels, prob)``, and its weights files.

A weights file is a ``torch.save`` dict read with ``weights_only=True`` (no pickled code)::

    {"format": "rus_gym.segmentation/1", "task": str, "classes": [str], "variant": str,
     "config": UNetConfig fields, "state_dict": {name: tensor (float16 for shipped files)}, "meta": {...}}

A file that does not read as such raises :class:`~rus_gym.errors.CorruptFileError` naming the path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import numpy as np
import torch
import torch.nn.functional as F
from numpy.typing import NDArray

from rus_gym.errors import CorruptFileError
from rus_gym.segmentation.data import SegmentationTask, get_task
from rus_gym.segmentation.unet import UNet, UNetConfig, check_variant

__all__ = ["FORMAT", "WEIGHTS_DIR", "Segmenter", "load_segmenter", "read_weights", "save_weights",
           "shipped_weights"]

FORMAT: Final = "rus_gym.segmentation/1"
WEIGHTS_DIR: Final = Path(__file__).parent / "weights"


def shipped_weights(task: str, variant: str = "fast") -> Path:
    """Path of the shipped weights of ``task`` / ``variant`` (may not exist)."""
    return WEIGHTS_DIR / f"{get_task(task).name}_{variant}.pt"


class Segmenter:
    """A U-Net for one :class:`~rus_gym.segmentation.data.SegmentationTask`, in eval mode on the CPU.

    Attributes:
        task: the task; ``classes`` its class names (index 0 = background).
        model: the :class:`~rus_gym.segmentation.unet.UNet`.
        variant: ``"fast"``, ``"paper"`` or ``"custom"``.
        meta: what the weights file records (training data, epochs, validation Dice, …).
    """

    def __init__(self, task: str | SegmentationTask, model: UNet, variant: str = "custom",
                 meta: dict[str, Any] | None = None):
        self.task = get_task(task)
        if model.n_classes != self.task.n_classes:
            raise ValueError(f"model has {model.n_classes} classes, task {self.task.name!r} has "
                             f"{self.task.n_classes}")
        self.model = model.eval()
        self.variant = variant
        self.meta = dict(meta or {})

    @property
    def classes(self) -> tuple[str, ...]:
        return self.task.classes

    @property
    def input_size(self) -> int:
        return self.model.config.input_size

    def _net(self, x: torch.Tensor) -> torch.Tensor:
        """Net-resolution logits of a float ``(B, 1, H, W)`` batch in [0, 1] resized (area) to the input size."""
        h, w = x.shape[-2:]
        s = self.input_size
        if h == w == 2 * s:
            x = F.avg_pool2d(x, 2)  # = "area" for the exact factor, 3× faster
        elif (h, w) != (s, s):
            x = F.interpolate(x, size=(s, s), mode="area")
        return self.model(x)

    @staticmethod
    def _resize(t: torch.Tensor, h: int, w: int) -> torch.Tensor:
        if t.shape[-2:] == (h, w):
            return t
        return F.interpolate(t, size=(h, w), mode="bilinear", align_corners=False)

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Logits ``(B, C, H, W)`` of a float ``(B, 1, H, W)`` batch in [0, 1]: resized to the net's input
        (area) and the logits back to ``H × W`` (bilinear). Training takes its loss on these."""
        return self._resize(self._net(x), *x.shape[-2:])

    def predict(self, bmode: NDArray[np.uint8]) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        """Segment uint8 B-mode frames ``(H, W)`` or ``(B, H, W)``.

        Returns ``labels`` int64 ``(…, H, W)`` (argmax class) and ``prob`` float32 ``(…, C, H, W)`` (softmax).
        """
        a = np.asarray(bmode)
        if a.dtype != np.uint8 or a.ndim not in (2, 3) or min(a.shape[-2:]) < 8:
            raise ValueError(f"bmode must be a uint8 image (H, W) or batch (B, H, W) with H, W ≥ 8, got dtype "
                             f"{a.dtype} shape {a.shape}")
        single = a.ndim == 2
        x = torch.from_numpy(np.ascontiguousarray(a)).reshape(-1, 1, *a.shape[-2:]).float().mul_(1.0 / 255.0)
        with torch.inference_mode():
            # softmax at the net's resolution, then bilinear: a convex combination, so still a distribution
            prob = self._resize(self._net(x).softmax(dim=1), *x.shape[-2:])
            labels = prob.max(dim=1).indices  # argmax over a non-inner dim is ~7× slower on the CPU
        p, lab = prob.numpy(), labels.numpy()
        return (lab[0], p[0]) if single else (lab, p)

    def label_map(self, frame_labels: NDArray[np.integer[Any]],
                  coupling: NDArray[np.floating[Any]] | None = None) -> NDArray[np.uint8]:
        """The simulator's tissue label image → class indices (see :meth:`SegmentationTask.label_map`)."""
        return self.task.label_map(frame_labels, coupling)


def save_weights(path: str | Path, model: UNet, task: str | SegmentationTask, variant: str,
                 meta: dict[str, Any] | None = None, half: bool = True) -> Path:
    """Write ``model`` as a weights file (float16 tensors when ``half``: half the size, same predictions to
    within rounding)."""
    from rus_gym.files import write_atomic

    tk = get_task(task)
    sd = {k: (v.detach().half() if half and v.is_floating_point() else v.detach()).clone()
          for k, v in model.state_dict().items()}
    payload = {"format": FORMAT, "task": tk.name, "classes": list(tk.classes), "variant": variant,
               "config": model.config.as_dict(), "state_dict": sd, "meta": dict(meta or {})}
    out = write_atomic(path, lambda p: torch.save(payload, p))
    out.chmod(0o644)  # a weights file is meant to be shared (the temporary file was private)
    return out


def read_weights(path: str | Path) -> dict[str, Any]:
    """Read and check a weights file; :class:`CorruptFileError` if it is not one."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"weights={str(p)!r}: no such file")
    try:
        d = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises RuntimeError, UnpicklingError, EOFError, … on a damaged file
        raise CorruptFileError(f"weights file {p} is damaged or not a torch file ({type(e).__name__}: {e})") from e
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise CorruptFileError(f"weights file {p} is not a rus_gym segmentation file (format {FORMAT!r})")
    missing = [k for k in ("task", "classes", "variant", "config", "state_dict") if k not in d]
    if missing:
        raise CorruptFileError(f"weights file {p} lacks {missing}")
    return d


def model_from_weights(d: dict[str, Any], path: str | Path = "<memory>") -> UNet:
    try:
        model = UNet(len(d["classes"]), UNetConfig(**d["config"]))
        sd = {k: v.float() if v.is_floating_point() else v for k, v in d["state_dict"].items()}
        model.load_state_dict(sd, strict=True)
    except (TypeError, ValueError, RuntimeError, AttributeError) as e:
        raise CorruptFileError(f"weights file {path}: the tensors do not fit the stored U-Net config ({e})") from e
    return model


def load_segmenter(task: str = "forearm", variant: str = "fast", weights: str | Path | None = None, *,
                   pretrained: bool = True) -> Segmenter:
    """The segmenter of ``task`` (:data:`~rus_gym.segmentation.data.SEGMENTATION_TASKS`).

    Args:
        task: ``"forearm"``, ``"arus_simple"`` or ``"arus_realistic"``.
        variant: ``"fast"`` (shipped weights) or ``"paper"`` (train it: ``python -m rus_gym.segmentation
            train --variant paper``).
        weights: a weights file to load instead of the shipped one.
        pretrained: ``False`` gives an untrained net of the variant (for timing, or to train).
    """
    tk = get_task(task)
    cfg = check_variant(variant)
    if not pretrained:
        torch.manual_seed(0)
        return Segmenter(tk, UNet(tk.n_classes, cfg), variant)
    path = Path(weights) if weights is not None else shipped_weights(tk.name, variant)
    if weights is None and not path.is_file():
        raise FileNotFoundError(
            f"no shipped {variant!r} weights for task {tk.name!r} ({path}); train them with "
            f"`python -m rus_gym.segmentation train --task {tk.name} --variant {variant} --out DIR` and pass "
            "weights=DIR/best.pt")
    d = read_weights(path)
    if d["task"] != tk.name:
        raise ValueError(f"weights {path} are for task {d['task']!r}, not task={tk.name!r}")
    return Segmenter(tk, model_from_weights(d, path), str(d["variant"]), d.get("meta"))
