"""One probe reading per control period, shared by every environment: the wrench on the probe, the contact
force along the beam, the per-scanline face gap and acoustic coupling, the edge force sensors (Huang's two
skin-inspired sensors, where an env needs them) and whether the probe is in contact."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from rus_gym.world.scene import Scene

__all__ = ["CONTACT_COUPLING", "CONTACT_FORCE", "ProbeReading"]

CONTACT_COUPLING = 0.5
"""The probe is in contact when more than this share of its scanlines couple to the skin …"""
CONTACT_FORCE = 0.5
"""… or when it presses with more than this force (N)."""


@dataclass
class ProbeReading:
    """What the probe's sensors tell at one instant."""

    wrench: NDArray[np.float64]
    """Force (N) and torque (N·m) the environment exerts on the probe, in the probe frame (F/T sensor)."""
    force: float
    """Contact force along the beam, N (positive pressing)."""
    gaps: NDArray[np.float64]
    """Height of each scanline's face point above the skin, m (< 0: indenting)."""
    coupling: NDArray[np.float64]
    """Per-scanline acoustic coupling in [0, 1] (0 where the face does not touch the skin)."""
    in_contact: bool
    edges: NDArray[np.float64] | None = None
    """Forces (N) of the two edge sensors, when read."""

    @classmethod
    def read(cls, scene: Scene, n_lines: int, *, edges: bool = False,
             rng: np.random.Generator | None = None) -> ProbeReading:
        """Read ``scene``'s probe: ``n_lines`` face points (one per scanline), the edge sensors if asked, sensor
        noise from ``rng`` if given."""
        from rus_gym.ultrasound import coupling_from_gaps

        wrench = scene.probe_wrench(rng)
        force = scene.contact_force_normal()
        gaps = scene.face_gap(n_lines)
        coupling = coupling_from_gaps(gaps)
        in_contact = bool(coupling.mean() > CONTACT_COUPLING or force > CONTACT_FORCE)
        return cls(wrench=wrench, force=force, gaps=gaps, coupling=coupling, in_contact=in_contact,
                   edges=scene.edge_forces(rng) if edges else None)
