"""Shared pieces of ``python -m eval.paper``: result rows, the results.json contract, atomic writers."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from rus_gym.errors import check_choice
from rus_gym.files import git_state, write_atomic

__all__ = ["RELATIONS", "Row", "markdown_table", "write_results"]

RELATIONS = ("<=", ">=", "~")
"""How ``ours`` is compared with ``paper``: at most, at least, or about (within ``tolerance``, relative)."""


@dataclass(frozen=True)
class Row:
    """One reported figure: our value beside the paper's."""

    metric: str
    ours: float
    paper: float | None
    relation: str
    unit: str
    tolerance: float = 0.5
    """For ``"~"``: |ours − paper| ≤ tolerance · |paper| holds."""

    def __post_init__(self) -> None:
        check_choice("relation", self.relation, RELATIONS)

    @property
    def holds(self) -> bool:
        if self.paper is None or not math.isfinite(self.ours):
            return False
        if self.relation == "<=":
            return self.ours <= self.paper
        if self.relation == ">=":
            return self.ours >= self.paper
        return abs(self.ours - self.paper) <= self.tolerance * abs(self.paper)

    def as_json(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("tolerance")
        d["ours"] = float(self.ours) if math.isfinite(self.ours) else None
        d["holds"] = self.holds
        return d


def scan_speed_option(args: Any, name: str, quick: bool, quick_value: float, full_value: float) -> float:
    """The ``--NAME`` scan speed (m/s) of a reproduction: the option's value, else ``quick_value`` in its quick
    mode and ``full_value`` otherwise; ``ValueError`` naming the option unless positive."""
    v = getattr(args, name.replace("-", "_"), None)
    speed = float(v) if v is not None else (quick_value if quick else full_value)
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"--{name}={speed!r}; allowed: a positive speed in m/s")
    return speed


def _fmt(v: float | None) -> str:
    if v is None or not math.isfinite(v):
        return "–"
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.1f}"


def markdown_table(paper: str, rows: list[Row], notes: str = "") -> str:
    """The rows as a markdown table (metric, ours, relation, paper, unit, holds)."""
    lines = [
        f"# {paper}: reproduced figures",
        "",
        "| metric | ours | relation | paper | unit | holds |",
        "|---|---:|:---:|---:|---|:---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.metric} | {_fmt(r.ours)} | {r.relation} | {_fmt(r.paper)} | {r.unit} | "
            f"{'yes' if r.holds else 'no'} |"
        )
    if notes:
        lines += ["", notes.strip()]
    return "\n".join(lines) + "\n"


def write_results(
    out_dir: str | Path, paper: str, rows: list[Row], notes: str = "", extra: dict[str, Any] | None = None
) -> Path:
    """Write ``results.json`` ({"paper", "commit", "rows"} plus ``extra``) and ``results.md`` atomically."""
    out = Path(out_dir)
    commit = git_state()["commit"] or "unknown"
    doc: dict[str, Any] = {"paper": paper, "commit": commit, "rows": [r.as_json() for r in rows]}
    if extra:
        doc.update({k: v for k, v in extra.items() if k not in doc})
    write_atomic(out / "results.json", json.dumps(doc, indent=1))
    write_atomic(out / "results.md", markdown_table(paper, rows, notes))
    return out / "results.json"
