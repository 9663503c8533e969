"""Ultrasound probe tools: face geometry, contact segments, edge force sensors.

Probe frame (``shared/DESIGN.md``): origin at the centre of the probe face, z along the beam (into the
tissue), x along the transducer array, y across it (elevation). The probe is mounted on the flange with its z
along the flange z, behind a 6-axis force/torque sensor.

Shapes match the simulator's probe geometries:

* ``phased`` — cardiac phased array, flat face 20 mm × 14 mm (Tang 2024 images the heart through an
  intercostal window, which needs a small footprint of about 20 mm);
* ``linear`` — 38 mm linear array (Huang, L9-4/38), face 38 mm × 10 mm, with two edge force sensors of 7 mm
  diameter on the left and right ends of the face, range 0–9.8 N (its Fig. 3 and section II-D);
* ``convex`` — curvilinear abdominal array, face radius 45 mm, 60° aperture (chord 45 mm), 14 mm elevation.

The face is split into *contact segments* along the array (the linear probe's two sensor pads and the strip
between them, one segment for the others). Each segment touches its own local plane fitted to the skin (see
:mod:`rus_gym.world.scene`), so the Winkler-foundation stiffness of the tissue is distributed over the face.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import check_choice

__all__ = ["EDGE_SENSOR_DIAMETER", "EDGE_SENSOR_RANGE", "PROBE_SHAPES", "ProbeShape", "face_points"]

EDGE_SENSOR_RANGE: Final = 9.8
"""Upper end of the range of Huang's RFP-601 edge force sensors, N (1 kgf)."""

EDGE_SENSOR_DIAMETER: Final = 0.007
"""Diameter of the sensitive disk of each edge force sensor, m (Huang section II-D)."""


@dataclass(frozen=True)
class ProbeShape:
    """Geometry of one probe (metres).

    ``aperture`` is the face length along the array (the chord for the convex probe), ``elevation`` the width
    across it, ``radius`` the face curvature radius (``inf`` for flat faces), ``length`` the housing length
    from the face to the F/T sensor, ``mass`` the probe mass in kg.
    """

    name: str
    kind: str  # "phased", "linear", "convex" as the simulator names them
    aperture: float
    elevation: float
    radius: float
    length: float
    mass: float
    edge_sensors: bool = False

    @property
    def segments(self) -> NDArray[np.float64]:
        """(k, 2) x-intervals of the contact segments along the array, probe frame, m."""
        h = self.aperture / 2
        if self.edge_sensors:
            e = EDGE_SENSOR_DIAMETER
            return np.array([[-h, -h + e], [-h + e, h - e], [h - e, h]])
        return np.array([[-h, h]])

    @property
    def face_area(self) -> float:
        """Contact area of the face, m² (the arc length times elevation for the convex probe)."""
        if np.isfinite(self.radius):
            half_angle = np.arcsin(self.aperture / (2 * self.radius))
            return float(2 * half_angle * self.radius * self.elevation)
        return float(self.aperture * self.elevation)

    @property
    def sag(self) -> float:
        """Height of the convex face's arc above its chord ends, m (0 for flat faces)."""
        if not np.isfinite(self.radius):
            return 0.0
        h = self.aperture / 2
        return float(self.radius - np.sqrt(self.radius**2 - h * h))


PROBE_SHAPES: Final[dict[str, ProbeShape]] = {
    "phased": ProbeShape(
        "phased", "phased", aperture=0.020, elevation=0.014, radius=float("inf"), length=0.11, mass=0.15
    ),
    "linear": ProbeShape(
        "linear",
        "linear",
        aperture=0.038,
        elevation=0.010,
        radius=float("inf"),
        length=0.12,
        mass=0.18,
        edge_sensors=True,
    ),
    "convex": ProbeShape(
        "convex", "convex", aperture=0.045, elevation=0.014, radius=0.045, length=0.12, mass=0.20
    ),
}
"""The probes a scene can carry, by name."""


def face_points(probe: str | ProbeShape, n: int = 64) -> NDArray[np.float64]:
    """(n, 3) points along the array on the face, probe frame: the element centres the simulator couples.

    Flat faces: evenly along x at z = 0. Convex face: on the arc of ``radius`` through the face centre, so
    that z = R − √(R² − x²)·… is negative (towards the housing) away from the centre.
    """
    shape = PROBE_SHAPES[check_choice("probe", probe, PROBE_SHAPES)] if isinstance(probe, str) else probe
    if n < 2:
        raise ValueError(f"n={n!r} is out of range; allowed: an integer >= 2")
    if np.isfinite(shape.radius):
        half = np.arcsin(shape.aperture / (2 * shape.radius))
        a = np.linspace(-half, half, n)
        return np.stack([shape.radius * np.sin(a), np.zeros(n), -shape.radius * (1 - np.cos(a))], axis=1)
    x = np.linspace(-shape.aperture / 2, shape.aperture / 2, n)
    return np.stack([x, np.zeros(n), np.zeros(n)], axis=1)
