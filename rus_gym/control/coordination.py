"""Coordination of admittance control and ISC, Tang et al. 2024 section 2.4.3.

The two laws run independently (force at 200 Hz, image at 50 Hz, robot targets at 30 Hz, Tang section 3);
this rule merges their latest outputs into one probe command per robot period:

* contact-force safety first: if the measured force exceeds ``force_threshold``, only the axial
  compensation Δz is applied and the orientation is held (no new steering);
* image second: otherwise, when the image quality is below standard (the ISC gate passed and ``Φ ≠ 0``),
  the steering increment is applied *together with* Δz, so the force loop keeps the contact stable;
* else only Δz is applied.

The paper names no force threshold; we use ``force_threshold = 8 N`` (60 % above the 5 N admittance
reference of :class:`~rus_gym.control.admittance.AdmittanceController`, well below ARUS's 15 N abort level).
``max_steer_step`` bounds the orientation change per robot period (the paper's iterative compensation; the
yellow area of Fig. 13B shows image loss when the compensated angle jumps too far): 2° per 30 Hz step.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

__all__ = ["CoordinatedCommand", "CoordinationMode", "coordinate"]


class CoordinationMode(enum.Enum):
    """Which law governs the current command."""

    FORCE_PRIORITY = "force_priority"
    """Force above threshold: Δz only, orientation held."""
    FORCE_AND_IMAGE = "force_and_image"
    """Force in range, image below standard: Δz and steering."""
    FORCE_ONLY = "force_only"
    """Force in range, image good (or ISC gated): Δz only."""


@dataclass(frozen=True)
class CoordinatedCommand:
    """Output of :func:`coordinate`: the axial compensation and the steering increment to apply now."""

    delta_z: float
    """Δz of Eq. 12, metres (positive away from the skin)."""
    delta_phi: float
    """Steering increment about the image-plane normal, radians (added to rx as in Eq. 16)."""
    mode: CoordinationMode


def coordinate(
    force_measured: float,
    delta_z: float,
    phi: float,
    isc_active: bool,
    *,
    force_threshold: float = 8.0,
    max_steer_step: float = float(np.deg2rad(2.0)),
    phi_tolerance: float = 0.0,
) -> CoordinatedCommand:
    """Tang 2.4.3: force safety first, image second; returns the command for this robot period.

    ``phi`` is the ISC's Φ (Eq. 15) and ``isc_active`` whether its μ0 gate passed; ``|Φ| <= phi_tolerance``
    counts as "image at standard". The steering increment is Φ clipped to ``±max_steer_step``.
    """
    vals = {"force_measured": force_measured, "delta_z": delta_z, "phi": phi}
    for name, v in vals.items():
        if not np.isfinite(v):
            raise ValueError(f"{name}={v!r} is not allowed; allowed: a finite number")
    if not (force_threshold > 0 and max_steer_step >= 0 and phi_tolerance >= 0):
        raise ValueError(
            f"force_threshold={force_threshold!r}, max_steer_step={max_steer_step!r}, "
            f"phi_tolerance={phi_tolerance!r}; allowed: force_threshold > 0, the others >= 0"
        )
    if force_measured > force_threshold:
        return CoordinatedCommand(float(delta_z), 0.0, CoordinationMode.FORCE_PRIORITY)
    if isc_active and abs(phi) > phi_tolerance:
        step = float(np.clip(phi, -max_steer_step, max_steer_step))
        return CoordinatedCommand(float(delta_z), step, CoordinationMode.FORCE_AND_IMAGE)
    return CoordinatedCommand(float(delta_z), 0.0, CoordinationMode.FORCE_ONLY)
