"""Contact-force safety monitor with the thresholds of ARUS (003_5c615332ef8e7054.txt, section E).

ARUS: "if a force f_mz > 6 N is measured, the robot stops momentarily and reduces the force before
continuing, whereas if a force f_mz > 15 N is measured, the scan is aborted and the robot goes back to the
initial pose". MORUSS (002) scans at 2.5 N and uses the same kind of guard; the thresholds are parameters.

State machine: ``OK`` → ``PAUSE`` when ``F > pause_force``; ``PAUSE`` → ``OK`` once ``F`` has fallen below
``resume_force`` (our choice: 80 % of the pause level, a hysteresis so the monitor does not chatter);
any state → ``ABORT`` when ``F > abort_force``. ``ABORT`` latches until :meth:`SafetyMonitor.reset`.

ARUS's pause is "momentary"; it does not say what happens when the force cannot be brought down (the probe
wedged against a bone where the surface curves, a law at its travel limit). With ``max_pause_s`` set (our
addition; ``update`` then needs the time step) a pause longer than that aborts as the 15 N rule does
(``abort_reason`` ``"pause_timeout"``), so a scan cannot stand paused for ever.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ABORT_FORCE_N", "PAUSE_FORCE_N", "SafetyMonitor", "SafetyState"]

PAUSE_FORCE_N = 6.0
"""ARUS: stop momentarily and reduce the force above 6 N."""
ABORT_FORCE_N = 15.0
"""ARUS: abort the scan and return to the initial pose above 15 N."""


class SafetyState(enum.Enum):
    OK = "ok"
    PAUSE = "pause"
    ABORT = "abort"


@dataclass
class SafetyMonitor:
    """``update(force) → SafetyState``; the force is the compressive contact force in N."""

    pause_force: float = PAUSE_FORCE_N
    abort_force: float = ABORT_FORCE_N
    resume_force: float | None = None
    max_pause_s: float | None = None
    state: SafetyState = field(default=SafetyState.OK, init=False)
    abort_reason: str | None = field(default=None, init=False)  # "force" or "pause_timeout" once aborted
    paused_s: float = field(default=0.0, init=False)  # time in the current pause

    def __post_init__(self) -> None:
        if self.resume_force is None:
            self.resume_force = 0.8 * self.pause_force
        if not (0 < self.resume_force <= self.pause_force < self.abort_force):
            raise ValueError(
                f"resume_force={self.resume_force!r}, pause_force={self.pause_force!r}, "
                f"abort_force={self.abort_force!r}; "
                "allowed: 0 < resume_force <= pause_force < abort_force (N)"
            )
        if self.max_pause_s is not None and not (np.isfinite(self.max_pause_s) and self.max_pause_s > 0):
            raise ValueError(f"max_pause_s={self.max_pause_s!r} is not allowed; allowed: a positive duration in s, "
                             "or None")

    def reset(self) -> None:
        """Clear a latched abort (a new scan from the initial pose)."""
        self.state = SafetyState.OK
        self.abort_reason = None
        self.paused_s = 0.0

    def update(self, force: float, dt: float | None = None) -> SafetyState:
        """The state after a force sample (N); ``dt`` (s, the time since the last sample) is needed only with
        ``max_pause_s``."""
        f = float(force)
        if not np.isfinite(f):
            raise ValueError(f"force={force!r} is not allowed; allowed: a finite force in N")
        if self.state is SafetyState.ABORT:
            return self.state
        if f > self.abort_force:
            self.state, self.abort_reason = SafetyState.ABORT, "force"
            return self.state
        was_paused = self.state is SafetyState.PAUSE
        if f > self.pause_force:
            self.state = SafetyState.PAUSE
        elif was_paused and f < float(self.resume_force):  # type: ignore[arg-type]
            self.state = SafetyState.OK
        if self.state is not SafetyState.PAUSE:
            self.paused_s = 0.0
        elif self.max_pause_s is not None:
            if dt is None or not (np.isfinite(dt) and dt > 0):
                raise ValueError(f"dt={dt!r} is not allowed with max_pause_s; allowed: a finite time step > 0 s")
            if was_paused:
                self.paused_s += float(dt)
            if self.paused_s > self.max_pause_s:
                self.state, self.abort_reason = SafetyState.ABORT, "pause_timeout"
        return self.state
