"""Command line: ``python -m rus_gym.anatomy show ID|PHANTOM --out fig.png``, ``… params ID`` and ``… check``.

``build`` builds and plans them into the disk cache without resetting (before a long training run);
``cache info`` tells the cache's size per kind and ``cache prune [--kind K] [--older-than-days D]`` frees it.

``show`` draws the skin height map with the keypoints and label slices through the heart, liver and
kidneys (phantoms: through the block); ``params`` prints a subject's parameters (lengths in mm, angles
in degrees, as the CLI edge of the project requires); ``check --split {train,val,test,all} [--env ID]``
builds and plans every subject of a split for each env (:mod:`rus_gym.envs.check`), writes a JSON summary
and exits with status 1 when any subject fails.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import numpy as np

from rus_gym.anatomy.params import RANGES, draw_params
from rus_gym.anatomy.phantoms import PHANTOMS, phantom
from rus_gym.anatomy.subject import Subject, make_subject
from rus_gym.errors import UnknownNameError


def _subject(spec: str) -> Subject:
    if spec.lstrip("-").isdigit():
        return make_subject(int(spec))
    if spec in PHANTOMS:
        return phantom(spec)
    raise UnknownNameError("subject", spec, ["<integer id>", *PHANTOMS])


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rus_gym.anatomy", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sh = sub.add_parser("show", help="draw a subject or phantom to a PNG")
    sh.add_argument("subject", help="subject id (0–1199) or phantom name: " + ", ".join(PHANTOMS))
    sh.add_argument("--out", required=True, help="output PNG path")
    sh.add_argument("--dpi", type=int, default=110)
    pp = sub.add_parser("params", help="print the drawn parameters of a subject id")
    pp.add_argument("subject", type=int)
    ck = sub.add_parser("check", help="build, plan and reset every subject of a split for each env (JSON summary)")
    bd = sub.add_parser("build", help="build and plan a split's subjects into the disk cache (no reset)")
    for p in (ck, bd):
        _subject_set_arguments(p)
    ca = sub.add_parser("cache", help="the disk cache: info, or prune")
    ca.add_argument("action", choices=["info", "prune"])
    ca.add_argument("--kind", default="all", help="all, anatomy or plans (prune)")
    ca.add_argument("--older-than-days", type=float, default=None, help="prune only entries unused this long")
    ca.add_argument("--dry-run", action="store_true", help="prune: say what would go, delete nothing")
    args = ap.parse_args(argv)
    try:
        if args.cmd in ("check", "build"):
            return _check(args)
        if args.cmd == "cache":
            return _cache(args)
        if args.cmd == "show":
            from rus_gym.anatomy.views import render_subject

            out = render_subject(_subject(args.subject), args.out, dpi=args.dpi)
            print(f"wrote {out}")
        else:
            for name, value in draw_params(args.subject).as_dict().items():
                unit = RANGES.get(name, (0, 0, ""))[2]
                if unit == "m":
                    print(f"{name}_mm = {float(value) * 1e3:.1f}")
                elif unit == "rad":
                    print(f"{name}_deg = {np.rad2deg(float(value)):.1f}")
                else:
                    print(f"{name} = {value}")
    except (UnknownNameError, ValueError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def _subject_set_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``check`` and ``build``: which subjects, which envs, how, and where the summary goes."""
    p.add_argument("--split", default="all", help="train, val, test or all (default: all)")
    p.add_argument("--subjects", default=None, help="explicit ids 1,2,3 instead of a split")
    p.add_argument("--env", action="append", default=None, metavar="ID",
                   help="env id (repeatable; default: every env of the suite that plans per subject)")
    p.add_argument("--sample", type=int, default=None, help="K subjects spread evenly over the split")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: the machine's cores)")
    p.add_argument("--out", default=None, help="JSON summary path (default: <command>_<split>.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _check(args: argparse.Namespace) -> int:
    # the check needs the envs, a layer above anatomy: imported here, at the command line's edge only
    from rus_gym.envs.check import print_summary, run_check

    ids = [int(x) for x in args.subjects.split(",") if x.strip()] if args.subjects else None
    out = args.out or f"{args.cmd}_{args.split if ids is None else 'subjects'}.json"
    doc = run_check(args.split, args.env, subjects=ids, sample=args.sample, workers=args.workers, out=out,
                    progress=not args.no_progress, reset=args.cmd == "check")
    print_summary(doc)
    print(f"wrote {out}")
    return 1 if doc["n_failed"] else 0


def _cache(args: argparse.Namespace) -> int:
    from rus_gym.envs.check import cache_summary, prune_cache

    if args.action == "info":
        doc = cache_summary()
        print(f"cache root: {doc['root']}  ({doc['bytes'] / 1e6:.1f} MB in all)")
        for kind, k in sorted(doc["kinds"].items()):
            print(f"  {kind:<16} {int(k['files']):6d} files  {k['bytes'] / 1e6:9.1f} MB")
        return 0
    files, nbytes = prune_cache(args.kind, args.older_than_days, dry_run=args.dry_run)
    verb = "would remove" if args.dry_run else "removed"
    print(f"{verb} {files} files ({nbytes / 1e6:.1f} MB) of kind {args.kind}; they are rebuilt on demand")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
