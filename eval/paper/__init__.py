"""``python -m eval.paper PAPER --out DIR``: reproduce a paper's reported figures in simulation.

Each paper is a module of this package with ``add_arguments(parser)`` and ``run(out_dir, args) -> Path``
registered in :data:`PAPERS`; ``all`` runs every one into ``DIR/<paper>/``.
"""

from __future__ import annotations

from typing import Final

PAPERS: Final[dict[str, str]] = {
    "tang2024": "eval.paper.tang2024",
    "huang": "eval.paper.huang",
    "arus": "eval.paper.arus",
    "moruss": "eval.paper.moruss",
}
"""Paper name → module implementing it. Other papers add a row here."""

__all__ = ["PAPERS"]
