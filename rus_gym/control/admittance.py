"""Axial admittance control of Tang et al. 2024, section 2.4.1 (Eq. 11–13).

Eq. 11 ``M_d(Z̈_d − Z̈) + B_d(Ż_d − Ż) + K_d(Z_d − Z) = F_c`` is a mass–spring–damper driven by the force
error ``F_c = F_measured − F_ref``; its state is the compensation ``Δz = Z_d − Z`` (Eq. 12), which is added to
the planned probe height (Eq. 13, :func:`compensated_pose`).

Sign convention (Eq. 13 adds Δz to the base-frame ``z`` of a probe pressing downwards on a supine body):
``Δz > 0`` moves the probe *away* from the skin. Too much force (``F_c > 0``) therefore yields a positive Δz
(retract) and too little force a negative one (press). Callers whose axis points into the tissue (the rus_gym
probe ``z``, along the beam) use ``−Δz``.

Discretisation: the linear ODE is integrated exactly under a zero-order hold of ``F_c`` over each step
(matrix exponential of the 2×2 state matrix, cached per ``dt``), so the law is stable for every
``dt`` and every positive parameter set, and matches the continuous response at the sample instants.

Parameters (the paper gives none; chosen for a 200 Hz force loop, Tang section 3): ``M_d = 1 kg``,
``B_d = 60 N·s/m``, ``K_d = 100 N/m``, ``F_ref = 5 N``. With a tissue stiffness of about 1 kN/m the closed
loop ``M ë + B ė + (K_d + k_tissue) e`` is then nearly critically damped (ζ ≈ 0.9), settles in about 0.2 s,
and leaves ``K_d/(K_d + k_tissue) ≈ 9 %`` of a force step as steady-state error (``K_d`` keeps the probe
from drifting away when it loses contact). ``|Δz|`` is clipped to ``max_offset = 30 mm`` as a safety bound
(the velocity is zeroed when the clip is active).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import expm

from rus_gym.geometry import pose6_from_transform, transform_from_pose6

__all__ = ["AdmittanceController", "admittance_step", "compensated_pose"]


def _check_positive(name: str, value: float, allow_zero: bool = False) -> float:
    v = float(value)
    ok = (v >= 0.0 if allow_zero else v > 0.0) and np.isfinite(v)
    if not ok:
        rel = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}={value!r} is not allowed; allowed: a finite number {rel}")
    return v


def _zoh_matrices(m: float, b: float, k: float, dt: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact zero-order-hold discretisation of ``x = (Δz, Δż)``, ``ẋ = A x + B F_c``."""
    A = np.array([[0.0, 1.0], [-k / m, -b / m]])
    Bc = np.array([0.0, 1.0 / m])
    # Augmented exponential gives Φ = e^{A dt} and Γ = ∫ e^{A s} ds B in one call (valid for singular A too).
    aug = np.zeros((3, 3))
    aug[:2, :2] = A
    aug[:2, 2] = Bc
    E = expm(aug * dt)
    return E[:2, :2].copy(), E[:2, 2].copy()


def admittance_step(
    state: ArrayLike, force_error: float, dt: float, m_d: float, b_d: float, k_d: float
) -> NDArray[np.float64]:
    """One exact step of Eq. 11 from ``state = (Δz, Δż)`` under a constant ``force_error = F_c`` (N).

    Returns the new ``(Δz, Δż)`` in m and m/s. Stateless functional form of :class:`AdmittanceController`.
    """
    x = np.asarray(state, dtype=np.float64)
    if x.shape != (2,) or not np.all(np.isfinite(x)):
        raise ValueError(f"state must be 2 finite numbers (dz, dz_dot), got {x.tolist()}")
    fc = float(force_error)
    if not np.isfinite(fc):
        raise ValueError(f"force_error={force_error!r} is not allowed; allowed: a finite force in N")
    Phi, Gam = _zoh_matrices(
        _check_positive("m_d", m_d), _check_positive("b_d", b_d, True), _check_positive("k_d", k_d, True),
        _check_positive("dt", dt),
    )
    return Phi @ x + Gam * fc


@dataclass
class AdmittanceController:
    """Discrete-time admittance law of Eq. 11–12 with state ``(Δz, Δż)``; see the module docstring.

    ``step(force_measured, dt)`` returns the compensation Δz (m, positive = away from the skin).
    ``force_measured`` is the compressive axial contact force in N (positive when the probe presses).
    """

    m_d: float = 1.0
    b_d: float = 60.0
    k_d: float = 100.0
    f_ref: float = 5.0
    max_offset: float = 0.03
    _x: NDArray[np.float64] = field(default_factory=lambda: np.zeros(2), init=False, repr=False)
    _cache: dict[float, tuple[NDArray[np.float64], NDArray[np.float64]]] = field(
        default_factory=dict, init=False, repr=False
    )

    def __post_init__(self) -> None:
        _check_positive("m_d", self.m_d)
        _check_positive("b_d", self.b_d, allow_zero=True)
        _check_positive("k_d", self.k_d, allow_zero=True)
        _check_positive("max_offset", self.max_offset)
        if not np.isfinite(self.f_ref):
            raise ValueError(f"f_ref={self.f_ref!r} is not allowed; allowed: a finite force in N")

    @property
    def delta_z(self) -> float:
        """Current compensation Δz = Z_d − Z (Eq. 12), metres."""
        return float(self._x[0])

    @property
    def velocity(self) -> float:
        """Current Δż, m/s."""
        return float(self._x[1])

    def reset(self, delta_z: float = 0.0) -> None:
        """Start again from ``Δz = delta_z`` at rest (Tang 2.4.3: at the initial point of each path)."""
        self._x = np.array([float(delta_z), 0.0])

    def step(self, force_measured: float, dt: float) -> float:
        """Advance Eq. 11 by ``dt`` seconds with ``F_c = force_measured − f_ref``; return Δz (m)."""
        f = float(force_measured)
        if not np.isfinite(f):
            raise ValueError(
                f"force_measured={force_measured!r} is not allowed; allowed: a finite force in N"
            )
        h = _check_positive("dt", dt)
        mats = self._cache.get(h)
        if mats is None:
            mats = _zoh_matrices(self.m_d, self.b_d, self.k_d, h)
            if len(self._cache) > 16:
                self._cache.clear()
            self._cache[h] = mats
        Phi, Gam = mats
        x = Phi @ self._x + Gam * (f - self.f_ref)
        if abs(x[0]) > self.max_offset:
            x = np.array([np.copysign(self.max_offset, x[0]), 0.0])
        self._x = x
        return float(x[0])


def compensated_pose(pose: ArrayLike, delta_z: float) -> NDArray[np.float64]:
    """Eq. 13: ``P′_probe = (x, y, z + Δz, rx, ry, rz)`` for a Tang pose vector (m, rad)."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be 6 finite numbers (x, y, z, rx, ry, rz), got {p.tolist()}")
    out = p.copy()
    out[2] += float(delta_z)
    # round-trip keeps the Euler angles in their canonical ranges
    return pose6_from_transform(transform_from_pose6(out))
