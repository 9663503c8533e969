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

:class:`HybridForceImpedance` composes the whole of Fig. 6: the PI law at the rate the force arrives (ARUS
estimates it from the joint torques, Eq. 10, at most 30 Hz: ``force_period``), Eq. 7–8 on the reference pose,
the safety rules of :mod:`rus_gym.control.safety` (> 6 N: stop and back off, > 15 N: abort and return to the
initial pose) and a torque law evaluated at every call — the Cartesian impedance controller of section II-E
(:class:`rus_gym.world.controllers.CartesianImpedanceController`: ``τ_d = Jᵀ(−K_cart p_e − D_cart J q̇) +
τ_nullspace + τ_coriolis`` with ``D_cart = 2√K_cart``, ζ = 1), at the Panda's 1 kHz torque rate. Any object
with a ``torque(q, qd, T_world_desired)`` method will do, so the composition runs on a real robot's joint
interface as well (one call with the impedance controller: 0.15 ms on this machine, within the 1 ms period).
Eq. 7 maps the adjustment with the reference pose's rotation (the controller keeps
``q̃_r``, Eq. 8; the measured and reference rotations differ by the impedance's small orientation error).
While paused, the offset is reduced at ``retract_speed`` (our choice: 5 mm/s) until the force has fallen below
the resume level; the caller holds the trajectory still meanwhile (:attr:`HybridForceImpedance.advancing`).

:data:`VS_FORCE_TOLERANCE_N` is the [1, 5] N band (``f_dz ± 2 N``) that ARUS's local visual servoing
(section II-G) requires of a frame's force.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.control.safety import SafetyMonitor, SafetyState

__all__ = [
    "ARUS_FORCE_N",
    "VS_FORCE_TOLERANCE_N",
    "HybridForceImpedance",
    "PIForceController",
    "TorqueLaw",
    "adjusted_position",
    "within_force_tolerance",
]

ARUS_FORCE_N: Final = 3.0
"""ARUS II-E: the desired contact force f_dz, N."""
VS_FORCE_TOLERANCE_N: Final = (1.0, 5.0)
"""ARUS II-G: a frame is acceptable to local visual servoing only if its force lies in f_dz ± 2 N = [1, 5] N."""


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

    def hold(self, offset: float) -> None:
        """Set the integral so that the output at zero force error is ``offset`` (m): a bumpless restart after
        the safety monitor moved the probe."""
        self._integral = float(offset) / self.k_i if self.k_i > 0 else 0.0

    @property
    def integral(self) -> float:
        """∫ f_ez dt so far (N·s)."""
        return self._integral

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


def within_force_tolerance(
    force: ArrayLike, tolerance: tuple[float, float] = VS_FORCE_TOLERANCE_N
) -> NDArray[np.bool_]:
    """Whether each force (N, compressive) lies in ``tolerance`` (default ARUS's [1, 5] N, section II-G)."""
    lo, hi = float(tolerance[0]), float(tolerance[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
        raise ValueError(f"tolerance={tolerance!r} is not allowed; allowed: (low, high) with low <= high (N)")
    f = np.asarray(force, dtype=np.float64)
    return np.asarray((f >= lo) & (f <= hi))


class TorqueLaw(Protocol):
    """A joint-torque law toward a Cartesian set-point, e.g. the Cartesian impedance controller."""

    def torque(self, q: ArrayLike, qd: ArrayLike, T_world_desired: ArrayLike) -> NDArray[np.float64]: ...


@dataclass
class HybridForceImpedance:
    """ARUS Fig. 6: PI force law (Eq. 6) → pose adjustment (Eq. 7–8) → Cartesian impedance torque, with the
    6 N pause and 15 N abort rules (see the module docstring).

    Call :meth:`torque` at the torque rate (1 kHz on the Panda) with the reference pose of the trajectory and,
    whenever a new force sample arrives, the measured compressive force ``f_mz`` (N); or drive the force loop
    yourself with :meth:`update_force` and feed :meth:`desired_pose` to any position interface.
    ``T_initial``: where an abort sends the probe (default: the first reference pose seen).
    """

    impedance: TorqueLaw | None = None
    force: PIForceController = field(default_factory=PIForceController)
    safety: SafetyMonitor = field(default_factory=SafetyMonitor)
    force_period: float = 1.0 / 30.0
    retract_speed: float = 0.005
    T_initial: NDArray[np.float64] | None = None
    offset: float = field(default=0.0, init=False)
    _since_force: float = field(default=np.inf, init=False, repr=False)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.force_period) and self.force_period > 0):
            raise ValueError(f"force_period={self.force_period!r} is not allowed; allowed: a finite period > 0 s")
        if not (np.isfinite(self.retract_speed) and self.retract_speed > 0):
            raise ValueError(f"retract_speed={self.retract_speed!r} is not allowed; allowed: a finite speed > 0 m/s")
        if self.T_initial is not None:
            self.T_initial = _pose(self.T_initial, "T_initial")

    @property
    def state(self) -> SafetyState:
        return self.safety.state

    @property
    def advancing(self) -> bool:
        """Whether the trajectory may advance (no pause, no abort)."""
        return self.safety.state is SafetyState.OK

    def reset(self, T_initial: ArrayLike | None = None) -> None:
        """A new scan: PI and safety cleared, offset zero, ``T_initial`` replaced if given."""
        self.force.reset()
        self.safety.reset()
        self.offset = 0.0
        self._since_force = np.inf
        if T_initial is not None:
            self.T_initial = _pose(T_initial, "T_initial")

    def update_force(self, f_measured: float, dt: float, in_contact: bool = True) -> float:
        """One force sample: safety rules, then Eq. 6 (or the pause's back-off); returns the offset (m, along
        the probe's z) that :meth:`desired_pose` applies."""
        if not np.isfinite(f_measured):
            raise ValueError(f"f_measured={f_measured!r} is not allowed; allowed: a finite force in N")
        state = self.safety.update(f_measured)
        if state is SafetyState.ABORT:
            self.force.reset()
            self.offset = 0.0
        elif state is SafetyState.PAUSE:
            if not (np.isfinite(dt) and dt > 0):
                raise ValueError(f"dt={dt!r} is not allowed; allowed: a finite time step > 0 s")
            self.offset -= self.retract_speed * dt
            self.force.hold(self.offset)
        else:
            self.offset = self.force.step(f_measured, dt, in_contact)
        return self.offset

    def desired_pose(self, T_ref: ArrayLike) -> NDArray[np.float64]:
        """Eq. 7–8: the reference pose moved by the offset along its z axis; after an abort, ``T_initial``."""
        T = _pose(T_ref, "T_ref")
        if self.T_initial is None:
            self.T_initial = T.copy()
        if self.safety.state is SafetyState.ABORT:
            return self.T_initial.copy()
        out = T.copy()
        out[:3, 3] = adjusted_position(T[:3, 3], T, self.offset)
        return out

    def torque(
        self,
        q: ArrayLike,
        qd: ArrayLike,
        T_ref: ArrayLike,
        dt: float,
        f_measured: float | None = None,
        in_contact: bool = True,
    ) -> NDArray[np.float64]:
        """Joint torques (N·m) for this torque period ``dt`` (s). A force sample is used once at least
        ``force_period`` has passed since the last one (the force estimate's rate); between samples the
        offset is held."""
        if self.impedance is None:
            raise ValueError("impedance=None: pass a torque law (e.g. CartesianImpedanceController) to use torque()")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r} is not allowed; allowed: a finite time step > 0 s")
        self._since_force += dt
        if f_measured is not None and self._since_force >= self.force_period - 1e-12:
            period = self._since_force if np.isfinite(self._since_force) else self.force_period
            self.update_force(f_measured, min(period, 10 * self.force_period), in_contact)
            self._since_force = 0.0
        return self.impedance.torque(q, qd, self.desired_pose(T_ref))


def _pose(T: ArrayLike, name: str) -> NDArray[np.float64]:
    m = np.asarray(T, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be a finite 4×4 pose, got shape {m.shape}")
    return m
