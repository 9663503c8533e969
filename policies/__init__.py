"""Policies: the papers' control laws as SB3-style policies (``policies.baselines``), feature extractors
for the suite's observations (``policies.extractors``) and trained agents (``policies.zoo``).

``policies.load("RusCardiac-v0/ppo")`` returns a shipped agent; a model file runs code when it is
loaded, so load only trusted files.
"""

from __future__ import annotations

from .zoo import available, load, load_file

__all__ = ["available", "load", "load_file"]
