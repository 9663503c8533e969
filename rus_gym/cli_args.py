"""Command-line values shared by the suite's CLIs (``training.train``, ``eval.compare``, ``eval.cardiac_views``,
``rus_gym.anatomy ct-accuracy``)."""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, Sequence
from typing import Any

import yaml

from rus_gym.errors import RusGymError

__all__ = ["USER_ERRORS", "parse_env_kwargs", "parse_ids", "run_cli"]

USER_ERRORS: tuple[type[BaseException], ...] = (RusGymError, ValueError, FileNotFoundError, FileExistsError,
                                               ImportError)
"""What a CLI reports as one line (``error: …``, exit status 2) rather than a traceback: rus_gym's own errors, a
wrong argument, a missing or existing path, a missing optional extra."""


def run_cli(main: Callable[[], int]) -> int:
    """``main()``, with a user's error (:data:`USER_ERRORS`) printed as one line on stderr and exit status 2."""
    try:
        return main()
    except USER_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def parse_env_kwargs(items: Sequence[str] | None) -> dict[str, Any]:
    """``["obs_mode:dict", "subjects:[1,2,3]"]`` → ``{"obs_mode": "dict", "subjects": [1, 2, 3]}``.

    Each value is read as YAML (a scalar or a flow list/mapping, ``yaml.safe_load``): ``3`` → int, ``0.5`` →
    float, ``true`` → bool, ``[1, 2]`` → list, other text → str; only the first ``:`` splits, so
    ``url:x:y`` → ``{"url": "x:y"}``. An empty value (``key:``) is YAML's null, ``None``, which gives the env
    that argument's default where the env treats ``None`` so.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, text = item.partition(":")
        if not sep or not key.strip():
            raise ValueError(f"--env-kwargs item {item!r} is malformed; allowed: key:value, e.g. obs_mode:dict")
        try:
            out[key.strip()] = yaml.safe_load(text)
        except yaml.YAMLError as e:
            why = " ".join(str(getattr(e, "problem", None) or e).split())  # one line: the CLIs print it as is
            raise ValueError(f"--env-kwargs {key.strip()}: value {text!r} is not valid YAML ({why})") from e
    return out


def parse_ids(spec: str) -> list[int]:
    """Subject ids from ``1100-1119``, ``1,2,3`` or a mix (``1,5-7``); negative ids stand alone (``-5``)."""
    out: list[int] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        m = re.fullmatch(r"(-?\d+)-(-?\d+)", part)
        if m:
            out.extend(range(int(m.group(1)), int(m.group(2)) + 1))
        elif re.fullmatch(r"-?\d+", part):
            out.append(int(part))
        else:
            raise ValueError(f"subjects={spec!r}: {part!r} is not an id or a range; allowed: 1100-1119 or 1,2,3")
    if not out:
        raise ValueError(f"subjects={spec!r} names no subject; allowed: ids like 1100-1119 or 1,2,3")
    return out
