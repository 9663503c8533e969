"""Image steering control (ISC) of Tang et al. 2024, section 2.4.2: Eq. 14–16 and Algorithm 1 (Table 1).

The observation area is the annulus sector ``Ω = [r_min, r_max] × [θ_min, θ_max]`` around the sector
apex ``p`` of the B-mode window, split into ``m`` sub-regions of central angle ``α = (θ_max − θ_min)/m``
(Fig. 8B uses ``m = 24``). Ω is the suite's one definition,
:class:`rus_gym.ultrasound.metrics.ObservationRegion` (index maps precomputed once per geometry, so one
frame costs a gather and a ``bincount``; Eq. 14's ``r dr dθ`` is the pixel area, μ_j the mean grey value
in [0, 1] of sub-region j, μ0 the mean over Ω).

Image conventions (pixels, ``I[row, col]``, as in that module): the polar centre is ``(row, col)``;
``θ`` is 0 along the image's downward centre line (the beam axis) and positive towards increasing columns
(the image's right, the rus_gym probe's ``+x``). Sub-region ``j = 0`` touches ``θ_min`` (the left edge).

Choices where the paper is silent, written down:

* threshold ``σ = sigma_ratio · μ0`` with ``sigma_ratio = 1`` ("based on the mean grayscale value across the
  observation area"); sub-regions with ``μ_j < σ`` are invalid;
* ``a`` (``b``) is the number of consecutive invalid sub-regions from the left (right) edge of Ω inwards,
  i.e. the invalid zone that borders the central valid region on each side. Invalid sub-regions *inside*
  the valid region (dark heart chambers) do not count. If every sub-region is invalid, ``a = b = m`` and
  ``Φ = 0``. With ``K = 1``, Eq. 15 ``Φ = K (a − b) α / 2`` is exactly the angle from the window centre
  line to the centre of the valid region. ``side_rule="half_counts"`` takes the reading of
  :func:`rus_gym.ultrasound.metrics.invalid_sides` instead (all invalid sub-regions in each half of Ω);
  both agree when the valid region is one block straddling the centre line;
* the gate of Algorithm 1 line 5: steering only when ``μ0 > 0.16`` (``mu0_gate``); otherwise ``Φ = 0``.

``Φ > 0`` means the valid region lies to the right (``+x`` of the rus_gym probe); rotating the probe by
``+Φ`` about its ``y`` axis (the normal of the image plane, Tang's probe ``X`` axis of Eq. 16) turns the beam
towards it — :func:`steered_transform`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import check_choice
from rus_gym.geometry import pose6_from_transform, roty, transform_from_pose6
from rus_gym.ultrasound.metrics import ObservationRegion, invalid_sides

__all__ = [
    "MU0_GATE",
    "SIDE_RULES",
    "ImageSteeringController",
    "IscResult",
    "ObservationRegion",
    "ObservationWindow",
    "default_region",
    "invalid_edge_counts",
    "steered_pose6",
    "steered_transform",
    "steering_angle",
]

MU0_GATE = 0.16
"""Algorithm 1, line 5: the steering angle is computed only when ``μ0 > 0.16`` (grey values in [0, 1])."""


class IscResult(NamedTuple):
    """One frame of Algorithm 1."""

    phi: float
    """Steering angle Φ of Eq. 15, radians (0 when gated)."""
    mu0: float
    """Mean grey value over Ω, in [0, 1]."""
    mu: NDArray[np.float64]
    """Eq. 14, the m sub-region means."""
    a: int
    """Invalid sub-regions bordering the valid region on the ``θ_start`` (left) side."""
    b: int
    """Invalid sub-regions bordering the valid region on the ``θ_end`` (right) side."""
    active: bool
    """Whether the μ0 gate passed (``μ0 > mu0_gate``)."""


ObservationWindow = ObservationRegion
"""Alias: Ω is :class:`rus_gym.ultrasound.metrics.ObservationRegion` (one definition for the suite)."""


def default_region(
    shape: tuple[int, int],
    m: int = 24,
    half_angle: float = float(np.deg2rad(40.0)),
    r_min_frac: float = 0.25,
    r_max_frac: float = 0.75,
) -> ObservationRegion:
    """A default Ω for a sector image of ``shape``: apex at the top centre, radii as fractions of the
    image height (between the skin-fat layer and the poor deep field, Tang 2.4.2), ``±half_angle``."""
    rows, cols = int(shape[0]), int(shape[1])
    for name, v in (("r_min_frac", r_min_frac), ("r_max_frac", r_max_frac), ("half_angle", half_angle)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name}={v!r} is not allowed; allowed: a finite number > 0")
    return ObservationRegion(
        shape=(rows, cols),
        center=(0.0, (cols - 1) / 2.0),
        r_min=r_min_frac * rows,
        r_max=r_max_frac * rows,
        theta_min=-float(half_angle),
        theta_max=float(half_angle),
        m=m,
    )


def invalid_edge_counts(mu: ArrayLike, sigma: float) -> tuple[int, int]:
    """``(a, b)``: consecutive sub-regions with ``μ_j < σ`` from the left and right edges inwards."""
    invalid = np.asarray(mu, dtype=np.float64) < sigma
    m = invalid.size
    if m == 0:
        raise ValueError("mu must hold at least one sub-region mean")
    if invalid.all():
        return m, m
    a = int(np.argmin(invalid))  # index of the first valid region from the left
    b = int(np.argmin(invalid[::-1]))
    return a, b


def steering_angle(a: int, b: int, alpha: float, gain: float = 1.0) -> float:
    """Eq. 15: ``Φ = K (a − b) α / 2`` in radians."""
    return float(gain) * (int(a) - int(b)) * float(alpha) / 2.0


SIDE_RULES = ("edge_runs", "half_counts")
"""How a and b are counted: ``edge_runs`` (default, :func:`invalid_edge_counts`) or ``half_counts`` (all
invalid sub-regions in each half of Ω, :func:`rus_gym.ultrasound.metrics.invalid_sides`)."""


@dataclass
class ImageSteeringController:
    """Algorithm 1 of Tang et al. (Table 1) on one observation region; ``__call__(frame) → IscResult``.

    ``region`` is Ω (:class:`~rus_gym.ultrasound.metrics.ObservationRegion`, precomputed index maps);
    ``gain`` is K of Eq. 15 (1 by default: Φ is then the angular offset of the valid region),
    ``sigma_ratio`` sets ``σ = sigma_ratio · μ0``, ``mu0_gate`` is the 0.16 gate of line 5, ``side_rule``
    one of :data:`SIDE_RULES`.
    """

    region: ObservationRegion
    gain: float = 1.0
    sigma_ratio: float = 1.0
    mu0_gate: float = MU0_GATE
    side_rule: str = "edge_runs"

    def __post_init__(self) -> None:
        if not isinstance(self.region, ObservationRegion):
            raise TypeError(f"region must be an ObservationRegion, got {type(self.region).__name__}")
        for name in ("gain", "sigma_ratio", "mu0_gate"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}={v!r} is not allowed; allowed: a finite number >= 0")
        check_choice("side_rule", self.side_rule, SIDE_RULES)

    def __call__(self, frame: ArrayLike) -> IscResult:
        mu, mu0 = self.region.means(frame)
        if not mu0 > self.mu0_gate:
            return IscResult(0.0, mu0, mu, 0, 0, False)
        sigma = self.sigma_ratio * mu0
        a, b = invalid_edge_counts(mu, sigma) if self.side_rule == "edge_runs" else invalid_sides(mu, sigma)
        return IscResult(steering_angle(a, b, self.region.alpha, self.gain), mu0, mu, a, b, True)


def steered_transform(T_ref_probe: ArrayLike, phi: float) -> NDArray[np.float64]:
    """Eq. 16 in the rus_gym probe frame (x along the array, z along the beam): rotate the probe by Φ about
    its own ``y`` axis, the normal of the image plane (Tang's probe ``X``), keeping the contact point."""
    T = np.asarray(T_ref_probe, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_ref_probe must have shape (4, 4), got {T.shape}")
    out = T.copy()
    out[:3, :3] = T[:3, :3] @ roty(float(phi))
    return out


def steered_pose6(pose: ArrayLike, phi: float) -> NDArray[np.float64]:
    """Eq. 16 literally on a Tang pose vector: ``(x, y, z, rx + Φ, ry, rz)`` (metres, radians).

    With ``R = Rz Ry Rx`` (Eq. 3) adding Φ to rx is a rotation about the probe's own X axis.
    """
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be 6 finite numbers (x, y, z, rx, ry, rz), got {p.tolist()}")
    out = p.copy()
    out[3] += float(phi)
    return pose6_from_transform(transform_from_pose6(out))
