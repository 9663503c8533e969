"""``python -m rus_gym.bench [--only PREFIX] [--json FILE] [--list]`` — run the registered benchmarks."""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import traceback
from pathlib import Path
from typing import Any

from rus_gym.bench import Result, discover, registry
from rus_gym.files import git_state, write_atomic


def _cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info() -> dict[str, Any]:
    return {
        "cpu": _cpu_name(),
        "cores": os.cpu_count() or 1,
        "python": platform.python_version(),
        "commit": git_state()["commit"] or "unknown",
    }


def run(only: list[str] | None = None) -> tuple[list[dict[str, Any]], list[str]]:
    discover()
    rows: list[dict[str, Any]] = []
    failures: list[str] = []
    for name, bench in sorted(registry().items()):
        if only and not any(name.startswith(p) for p in only):
            continue
        print(f"[bench] {name} …", flush=True)
        try:
            res = bench.fn()
        except Exception:  # a failing benchmark is reported, the others still run
            traceback.print_exc()
            failures.append(name)
            continue
        if not isinstance(res, Result):
            res = Result(float(res))
        row: dict[str, Any] = {
            "name": name,
            "value": float(res.value),
            "unit": bench.unit,
            "reference": None if res.reference is None else {
                "name": res.reference.name, "value": float(res.reference.value), "unit": res.reference.unit},
            "ratio": res.ratio,
        }
        if res.extra:
            row["extra"] = dict(res.extra)
        rows.append(row)
        ref = "" if res.reference is None else (
            f"  (reference {res.reference.name}: {res.reference.value:.6g} {res.reference.unit}; "
            f"ratio {res.ratio:.4g})")
        print(f"[bench] {name} = {res.value:.6g} {bench.unit}{ref}", flush=True)
        for k, v in res.extra.items():
            print(f"          {k}: {v}")
    return rows, failures


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rus_gym.bench", description=__doc__)
    ap.add_argument("--only", action="append", metavar="PREFIX",
                    help="run only benchmarks whose name starts with PREFIX (repeatable)")
    ap.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON to FILE")
    ap.add_argument("--list", action="store_true", help="list the registered benchmarks and exit")
    args = ap.parse_args(argv)
    if args.list:
        discover()
        for name, b in sorted(registry().items()):
            print(f"{name:50s} [{b.unit}] {b.doc}")
        return 0
    rows, failures = run(args.only)
    if args.only and not rows and not failures:
        print(f"no benchmark matches {args.only}; see --list", file=sys.stderr)
        return 2
    doc = {"machine": machine_info(), "results": rows}
    if args.json:
        write_atomic(args.json, json.dumps(doc, indent=2))  # written whole or not at all
        print(f"[bench] wrote {args.json}")
    if failures:
        print(f"[bench] failed: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
