"""Training and evaluation of the ARUS U-Net on simulated frames (003_5c615332ef8e7054.txt, II-F, III).

The paper trained for 200 epochs on 200 (simple phantom) or 50 (realistic) augmented images and gives no loss
or optimiser. Our choices, written down: loss = cross-entropy + soft Dice over the foreground classes
(:func:`~rus_gym.segmentation.unet.segmentation_loss`, the usual pairing for small, imbalanced classes), Adam
(lr 1e-3, halved when the validation Dice has not improved for 4 epochs), batch 16, and an intensity
augmentation on the fly (gain ×U(0.8, 1.25), gamma U(0.8, 1.25)) on top of the pose, force and speckle
variation of the rendered frames (:mod:`.data`); no flips, since the classes are lateralised (ulnar vs
radial extensors). The loss is taken on the full 128 × 128 class map (the fast net's logits upsampled).

Each epoch writes ``OUT/last.pt`` (model, optimiser and history, for ``--resume``), ``OUT/history.json``, and
``OUT/best.pt`` (a weights file, float16) when the mean foreground validation Dice improves.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rus_gym.errors import CorruptFileError
from rus_gym.segmentation.data import FrameSet, get_task, load_dataset
from rus_gym.segmentation.metrics import ConfusionCounter, report
from rus_gym.segmentation.segmenter import Segmenter, save_weights
from rus_gym.segmentation.unet import UNet, UNetConfig, check_variant, segmentation_loss

__all__ = ["augment", "evaluate_frames", "train"]


def augment(x: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Random gain and gamma per frame of a ``(B, 1, H, W)`` batch in [0, 1]."""
    b = x.shape[0]
    gain = torch.empty(b, 1, 1, 1).uniform_(0.8, 1.25, generator=gen)
    gamma = torch.empty(b, 1, 1, 1).uniform_(0.8, 1.25, generator=gen)
    return (x.clamp_min(1e-6) ** gamma * gain).clamp_(0.0, 1.0)


def evaluate_frames(seg: Segmenter, frames: FrameSet, batch: int = 32) -> dict[str, Any]:
    """Dice/IoU report (:func:`rus_gym.segmentation.metrics.report`) of ``seg`` on ``frames``."""
    counter = ConfusionCounter(seg.task.n_classes)
    was_training = seg.model.training
    seg.model.eval()
    for i in range(0, len(frames), batch):
        labels, _ = seg.predict(frames.bmode[i:i + batch])
        counter.update(labels, frames.target[i:i + batch])
    seg.model.train(was_training)
    rep = report(counter, seg.classes)
    rep["n_frames"] = len(frames)
    return rep


def _save_checkpoint(path: Path, model: UNet, opt: torch.optim.Optimizer, sched: Any, epoch: int,
                     history: list[dict[str, Any]], info: dict[str, Any]) -> None:
    from rus_gym.files import write_atomic

    payload = {"model": model.state_dict(), "optimizer": opt.state_dict(), "scheduler": sched.state_dict(),
               "epoch": epoch, "history": history, "info": info}
    write_atomic(path, lambda p: torch.save(payload, p))


def train(task: str, variant: str = "fast", epochs: int = 30, out: str | Path = "runs/segmentation", *,
          resume: bool = False, batch_size: int = 16, lr: float = 1e-3, n_train: int | None = None,
          n_val: int | None = None, per_source: int | None = None, seed: int = 0,
          max_batches: int | None = None, config: UNetConfig | None = None,
          log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train ``variant`` (``fast``/``paper``, or an explicit ``config``) on ``task``; returns the history.

    ``n_train``/``n_val``: subjects (or phantom speckle seeds) of the train/val splits, ``per_source`` frames
    each (defaults: :data:`rus_gym.segmentation.data.DEFAULT_SIZES`). ``max_batches`` caps the batches per
    epoch (smoke tests).
    """
    tk = get_task(task)
    cfg = config if config is not None else check_variant(variant)
    if int(epochs) != epochs or epochs < 1:
        raise ValueError(f"epochs={epochs!r} must be a positive integer")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    log(f"[{tk.name}/{variant}] data: train {n_train or 'default'} sources, val {n_val or 'default'}")
    tr = load_dataset(tk, "train", n_train, per_source, seed=seed)
    va = load_dataset(tk, "val", n_val, per_source, seed=seed)
    torch.manual_seed(seed)
    model = UNet(tk.n_classes, cfg)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="max", factor=0.5, patience=4)
    history: list[dict[str, Any]] = []
    start = 0
    best = -1.0
    last = out / "last.pt"
    if resume and last.is_file():
        try:
            ck = torch.load(last, map_location="cpu", weights_only=True)
            model.load_state_dict(ck["model"])
            opt.load_state_dict(ck["optimizer"])
            sched.load_state_dict(ck["scheduler"])
        except Exception as e:
            raise CorruptFileError(f"checkpoint {last} cannot be resumed ({type(e).__name__}: {e})") from e
        start, history = int(ck["epoch"]) + 1, list(ck["history"])
        best = max((h["val_dice"] for h in history if h["val_dice"] is not None), default=-1.0)
        log(f"resumed from {last} at epoch {start}")
    info = {"task": tk.name, "variant": variant, "config": cfg.as_dict(), "n_train_frames": len(tr),
            "n_val_frames": len(va), "seed": seed, "batch_size": batch_size, "lr": lr}
    seg = Segmenter(tk, model, variant)
    n = len(tr)
    for epoch in range(start, int(epochs)):
        t0 = time.process_time()
        model.train()
        rng = np.random.default_rng([seed, epoch])
        gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
        order = rng.permutation(n)
        losses = []
        for b, i in enumerate(range(0, n, batch_size)):
            if max_batches is not None and b >= max_batches:
                break
            idx = np.sort(order[i:i + batch_size])
            x = torch.from_numpy(tr.bmode[idx]).float().div_(255.0).unsqueeze(1)
            y = torch.from_numpy(tr.target[idx].astype(np.int64))
            loss = segmentation_loss(seg.logits(augment(x, gen)), y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        rep = evaluate_frames(seg, va)
        vd = rep["overall"]["dice"]
        sched.step(vd if vd is not None else 0.0)
        h = {"epoch": epoch, "loss": float(np.mean(losses)), "val_dice": vd, "val_iou": rep["overall"]["iou"],
             "val_per_class_dice": {k: v["dice"] for k, v in rep["classes"].items()},
             "lr": opt.param_groups[0]["lr"], "cpu_s": time.process_time() - t0}
        history.append(h)
        log(f"epoch {epoch + 1}/{epochs}: loss {h['loss']:.4f}  val Dice {vd if vd is None else round(vd, 4)}  "
            f"IoU {h['val_iou'] if h['val_iou'] is None else round(h['val_iou'], 4)}  ({h['cpu_s']:.0f} s CPU)")
        if vd is not None and vd > best:
            best = vd
            save_weights(out / "best.pt", model, tk, variant,
                         {**info, "epoch": epoch, "val": {"dice": vd, "iou": rep["overall"]["iou"]}})
        _save_checkpoint(last, model, opt, sched, epoch, history, info)
        (out / "history.json").write_text(json.dumps({"info": info, "history": history}, indent=1))
    return {"info": info, "history": history, "best_val_dice": best}
