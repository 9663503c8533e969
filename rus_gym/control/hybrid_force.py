"""ARUS hybrid position/force law (003_5c615332ef8e7054.txt, section E, Eq. 6–8).

Eq. 6: ``p_adj^EE = (0, 0, k_p f_ez + k_i ∫ f_ez dt)`` with ``f_ez = f_dz − f_mz`` and ``f_dz = 3 N``, in the
probe (US) frame whose ``z`` points along the beam, into the tissue: too little force gives a positive
adjustment, i.e. the probe presses further. Eq. 7 maps it to the base frame with ``O T_EE``'s rotation;
Eq. 8 adds it to the reference position. The force loop is active only in contact ("hybrid": the force
controller is deactivated whenever the probe does not touch a surface); out of contact the integral is
reset and the adjustment is zero.

The paper's gains are not published ("fine tuned to achieve low steady-state error while maintaining the
robot relatively compliant"); defaults ``k_p = 2e-4 m/N`` and ``k_i = 1e-3 m/(N·s)`` make a 1 N error move the
probe 0.2 mm at once and 1 mm per second, stable against tissue stiffness up to a few kN/m at 100–1000 Hz.
The integral is clamped to ``±max_offset`` (anti wind-up). MORUSS (002) uses proportional force control at
2.5 N: ``PIForceController(f_desired=2.5, k_i=0.0)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["PIForceController", "adjusted_position"]


@dataclass
class PIForceController:
    """Eq. 6 of ARUS; ``step(f_measured, dt, in_contact) → p_adj_z`` (metres along the probe's z)."""

    f_desired: float = 3.0
    k_p: float = 2e-4
    k_i: float = 1e-3
    max_offset: float = 0.02
    _integral: float = field(default=0.0, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.f_desired) and self.k_p >= 0 and self.k_i >= 0 and self.max_offset > 0):
            raise ValueError(
                f"f_desired={self.f_desired!r}, k_p={self.k_p!r}, k_i={self.k_i!r}, "
                f"max_offset={self.max_offset!r}; "
                "allowed: finite f_desired, k_p >= 0, k_i >= 0, max_offset > 0"
            )

    def reset(self) -> None:
        self._integral = 0.0

    def step(self, f_measured: float, dt: float, in_contact: bool = True) -> float:
        """Eq. 6: the z component of ``p_adj^EE`` for this period."""
        if not np.isfinite(f_measured):
            raise ValueError(f"f_measured={f_measured!r} is not allowed; allowed: a finite force in N")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r} is not allowed; allowed: a finite time step > 0 s")
        if not in_contact:
            self._integral = 0.0
            return 0.0
        e = self.f_desired - float(f_measured)
        if self.k_i > 0:
            lim = self.max_offset / self.k_i
            self._integral = float(np.clip(self._integral + e * dt, -lim, lim))
        out = self.k_p * e + self.k_i * self._integral
        return float(np.clip(out, -self.max_offset, self.max_offset))


def adjusted_position(p_ref: ArrayLike, T_base_probe: ArrayLike, p_adj_z: float) -> NDArray[np.float64]:
    """Eq. 7–8: ``p_d = p_r + R(O T_EE) · (0, 0, p_adj_z)`` in the base frame (metres)."""
    p = np.asarray(p_ref, dtype=np.float64)
    T = np.asarray(T_base_probe, dtype=np.float64)
    if p.shape != (3,) or T.shape != (4, 4):
        raise ValueError(f"p_ref must have shape (3,) and T_base_probe (4, 4), got {p.shape} and {T.shape}")
    return p + T[:3, 2] * float(p_adj_z)
