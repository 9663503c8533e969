"""Command line of the ARUS segmentation.

``python -m rus_gym.segmentation train --task forearm --variant fast --epochs 30 --out runs/seg_forearm``
trains (checkpoint each epoch; ``--resume`` continues from ``OUT/last.pt``); ``--variant paper`` is the
paper's depth-4, 64-filter U-Net.

``python -m rus_gym.segmentation evaluate --task forearm --subjects test`` prints Dice and IoU per class as in
ARUS Tables II–III (a markdown table, then JSON; ``--json FILE`` also writes it) for the shipped weights or
``--weights FILE``. ``--subjects`` is a split (``train``, ``val``, ``test``) or ids (``1100-1115``; for a
phantom task: speckle seeds).

``python -m rus_gym.segmentation data --task forearm --split train`` renders and caches a dataset.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import torch


def _parser() -> argparse.ArgumentParser:
    from rus_gym.segmentation.data import SEGMENTATION_TASKS

    ap = argparse.ArgumentParser(prog="python -m rus_gym.segmentation", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    tasks = sorted(SEGMENTATION_TASKS)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--task", default="forearm", help=f"one of {tasks}")
        p.add_argument("--per-source", type=int, default=None, help="frames per subject / speckle seed")
        p.add_argument("--seed", type=int, default=0, help="seed of the pose draws")
        p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")

    t = sub.add_parser("train", help="train a U-Net")
    common(t)
    t.add_argument("--variant", default="fast", help="fast or paper")
    t.add_argument("--epochs", type=int, default=30)
    t.add_argument("--out", required=True, help="run directory (last.pt, best.pt, history.json)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.add_argument("--batch-size", type=int, default=16)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--n-train", type=int, default=None, help="train subjects / seeds (default 64)")
    t.add_argument("--n-val", type=int, default=None, help="val subjects / seeds (default 8)")
    t.add_argument("--max-batches", type=int, default=None, help="cap batches per epoch (smoke runs)")

    e = sub.add_parser("evaluate", help="Dice and IoU per class (Tables II–III)")
    common(e)
    e.add_argument("--weights", default=None, help="weights file (default: the shipped fast weights)")
    e.add_argument("--variant", default="fast", help="shipped variant when --weights is not given")
    e.add_argument("--subjects", default="test", help="train, val, test, or ids like 1100-1115")
    e.add_argument("--n-sources", type=int, default=None, help="subjects / seeds of the split (default 16)")
    e.add_argument("--json", default=None, help="also write the JSON report here")

    d = sub.add_parser("data", help="render and cache a dataset")
    common(d)
    d.add_argument("--split", default="train")
    d.add_argument("--n-sources", type=int, default=None)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    torch.set_num_threads(max(1, int(args.threads)))
    from rus_gym.segmentation.data import get_task, load_dataset

    task = get_task(args.task)
    if args.cmd == "train":
        from rus_gym.segmentation.train import train

        res = train(task.name, args.variant, args.epochs, args.out, resume=args.resume, batch_size=args.batch_size,
                    lr=args.lr, n_train=args.n_train, n_val=args.n_val, per_source=args.per_source, seed=args.seed,
                    max_batches=args.max_batches)
        print(f"best val Dice {res['best_val_dice']:.4f}; weights {Path(args.out) / 'best.pt'}")
        return 0
    if args.cmd == "data":
        fs = load_dataset(task, args.split, args.n_sources, args.per_source, seed=args.seed, verbose=True)
        print(f"{task.name} {args.split}: {len(fs)} frames")
        return 0
    from rus_gym.cli_args import parse_ids
    from rus_gym.segmentation.metrics import markdown_table
    from rus_gym.segmentation.segmenter import load_segmenter
    from rus_gym.segmentation.train import evaluate_frames

    seg = load_segmenter(task.name, args.variant, args.weights)
    if args.subjects in ("train", "val", "test"):
        frames = load_dataset(task, args.subjects, args.n_sources, args.per_source, seed=args.seed)
        which = f"{args.subjects} split"
    else:
        ids = parse_ids(args.subjects)
        frames = load_dataset(task, "test", per_source=args.per_source, seed=args.seed, sources=ids)
        which = f"sources {args.subjects}"
    rep = evaluate_frames(seg, frames)
    rep.update(task=task.name, weights=str(args.weights or "shipped"), variant=seg.variant, subjects=which)
    print(markdown_table(rep, f"U-Net ({seg.variant}) on {task.name}, {which}, {len(frames)} frames"))
    print()
    text = json.dumps(rep, indent=1)
    print(text)
    if args.json:
        from rus_gym.files import write_atomic

        write_atomic(args.json, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
