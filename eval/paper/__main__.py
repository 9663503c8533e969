"""``python -m eval.paper {tang2024,…,all} --out DIR [paper options]``."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from pathlib import Path

from eval.paper import PAPERS
from rus_gym.errors import RusGymError, check_choice


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("paper", nargs="?")
    known, _ = pre.parse_known_args(args_list)
    ap = argparse.ArgumentParser(prog="python -m eval.paper", description=__doc__)
    ap.add_argument("paper", help=f"one of {', '.join([*PAPERS, 'all'])}")
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    try:
        if known.paper is not None:
            check_choice("paper", known.paper, [*PAPERS, "all"])
    except RusGymError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    names = list(PAPERS) if known.paper == "all" else ([known.paper] if known.paper else [])
    modules = {n: importlib.import_module(PAPERS[n]) for n in names}
    for m in modules.values():
        m.add_arguments(ap)
    args = ap.parse_args(args_list)
    for name, m in modules.items():
        out = args.out / name if args.paper == "all" else args.out
        path = m.run(out, args)
        print(f"{name}: wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
