"""What the tilt headroom commands share (:mod:`eval.muscle_headroom`, :mod:`eval.cardiac_headroom`): the tilt
grid's parser, the check of a grid against the env's limit, and the CLI's subject argument."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


def parse_tilts(spec: str) -> list[tuple[float, float]]:
    """``"-8:0,8:0,0:8"`` → [(-8, 0), (8, 0), (0, 8)] (degrees); the upright (0, 0) is always added."""
    out: list[tuple[float, float]] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        try:
            a, b = (float(x) for x in part.split(":"))
        except ValueError:
            raise ValueError(f"tilts={spec!r}: {part!r} is not IN:OUT in degrees; allowed: e.g. -8:0,8:0,0:8") \
                from None
        if not (np.isfinite(a) and np.isfinite(b)):
            raise ValueError(f"tilts={spec!r}: {part!r} is not finite")
        out.append((a, b))
    if (0.0, 0.0) not in out:
        out.insert(0, (0.0, 0.0))
    return out


def check_tilts(tilts: Sequence[tuple[float, float]], max_tilt_rad: float) -> None:
    """Raise ``ValueError`` naming the tilts (deg) beyond the env's ``max_tilt`` (rad)."""
    lim = float(np.rad2deg(max_tilt_rad))
    bad = [t for t in tilts if max(abs(t[0]), abs(t[1])) > lim + 1e-9]
    if bad:
        raise ValueError(f"tilts={bad}: beyond the env's max_tilt_deg {lim:g}")


def cli_subjects(spec: str) -> Any:
    """``--subjects``: a split or a phantom's name as is, ids and ranges (``1000-1004``) as a list of ints."""
    from rus_gym.cli_args import parse_ids

    return parse_ids(spec) if any(c.isdigit() for c in spec) else spec


def write_report(out_dir: str, doc: dict[str, Any], md: str) -> None:
    """``results.json`` (``doc``) and ``headroom.md`` (``md``) into ``out_dir``, each whole or not at all; the
    table printed."""
    import json
    from pathlib import Path

    from rus_gym.files import write_atomic

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_atomic(out / "results.json", json.dumps(doc, indent=1).encode())
    write_atomic(out / "headroom.md", md.encode())
    print(md, end="")
    print(f"wrote {out / 'results.json'} and {out / 'headroom.md'}")
