"""Exceptions and argument checks shared by the whole suite.

Every bad argument raises a specific exception whose message names the argument, the value and what is
allowed. Name look-ups suggest the closest valid names (as mink and rl-baselines3-zoo do).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import Any

import numpy as np


class RusGymError(Exception):
    """Base class of rus_gym's own exceptions."""


class UnknownNameError(RusGymError, KeyError):
    """A name (env id, subject split, probe, policy, algorithm, …) that is not one of the allowed ones."""

    def __init__(self, argument: str, value: Any, allowed: Iterable[str]):
        self.argument = argument
        self.value = value
        self.allowed = sorted(str(a) for a in allowed)
        close = difflib.get_close_matches(str(value), self.allowed, n=3, cutoff=0.5)
        hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        super().__init__(f"{argument}={value!r} is not known{hint} Allowed: {', '.join(self.allowed)}")

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0])

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # rebuilt from its arguments, so that it crosses a process pool or a Ray task whole
        return (type(self), (self.argument, self.value, self.allowed))


class CorruptFileError(RusGymError, ValueError):
    """A file (cache entry, model, video, label map) that exists but cannot be read as what it claims."""


class DegenerateInputError(RusGymError, ValueError):
    """Input of the right type but unusable: an empty or collinear cloud, a singular plane fit, …"""


class SubjectSetupError(RusGymError, RuntimeError):
    """A subject whose task (scene, simulator, scripted plan) cannot be built; ``cause`` says why.

    Not a ``ValueError``: the subject id itself is valid, the failure lies in what the subject's body does
    to the paper's pipeline (e.g. no camera pose sees its keypoints).
    """

    def __init__(self, subject: int | str, cause: BaseException):
        self.subject = subject
        self.cause = cause
        super().__init__(f"subject {subject} cannot be set up: {type(cause).__name__}: {cause}")

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # rebuilt from (subject, cause), so that it crosses a process pool or a Ray task whole
        return (type(self), (self.subject, self.cause))


class SubjectSkippedWarning(UserWarning):
    """An env drew a subject that cannot be set up and drew another in its place."""


def check_choice(argument: str, value: Any, allowed: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``allowed``, else raise :class:`UnknownNameError` with suggestions."""
    allowed = list(allowed)
    if value not in allowed:
        raise UnknownNameError(argument, value, allowed)
    return str(value)


def check_range(argument: str, value: float, lo: float, hi: float, unit: str = "") -> float:
    """Return ``value`` if ``lo <= value <= hi`` (and finite), else raise ``ValueError`` naming the range."""
    v = float(value)
    if not (lo <= v <= hi):  # also false for NaN
        u = f" {unit}" if unit else ""
        raise ValueError(f"{argument}={value!r} is out of range; allowed: [{lo}, {hi}]{u}")
    return v


def check_bool(argument: str, value: Any) -> bool:
    """Return ``value`` as a ``bool`` if it is one (Python or NumPy), else raise ``TypeError`` naming it."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{argument}={value!r}; allowed: True or False")
    return bool(value)
