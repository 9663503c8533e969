"""The probe's sensors in the scene: the 6-axis F/T sensor between flange and probe (tool weight compensated),
the total normal contact force, Huang's two edge force sensors, and the face points that sample the skin for
acoustic coupling. Each reading is what a real sensor reports; noise is added only when a generator is given.
"""

from __future__ import annotations

from typing import Final

import mujoco
import numpy as np
from numpy.typing import NDArray

from rus_gym.world.probes import EDGE_SENSOR_RANGE, ProbeShape, face_points

__all__ = ["EDGE_NOISE", "FT_NOISE_STD", "FT_SENSOR_THICKNESS", "ProbeSensors"]

FloatArray = NDArray[np.float64]

FT_SENSOR_THICKNESS: Final = 0.035
"""Flange-to-tool length of the 6-axis F/T sensor, m (Decheng γ82 / ATI Mini45 class)."""
FT_NOISE_STD: Final = (0.05, 0.002)
"""Standard deviation of the F/T sensor's force (N) and torque (N·m) noise (ATI Mini45 / Decheng class)."""
EDGE_NOISE: Final = (0.05, 0.03)
"""Edge force sensor noise: σ = 0.05 N + 3 % of the reading (thin-film force-sensing resistors)."""


def _cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.cross`` of two 3-vectors with the same IEEE operations, without its per-call axis handling
    (two calls per sensor read, ~60 µs each in ``np.cross``)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])



class ProbeSensors:
    """Readings of the probe's sensors from a compiled model's state (``model``, ``data``)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, probe: ProbeShape):
        self.model = model
        self.data = data
        self.probe = probe
        self.probe_body = model.body("probe").id
        self._ft_force = model.sensor("ft_force").adr[0]
        self._ft_torque = model.sensor("ft_torque").adr[0]
        self._edge_adr = (
            [model.sensor("edge_force_left").adr[0], model.sensor("edge_force_right").adr[0]]
            if probe.edge_sensors
            else []
        )
        # probe mass (with the edge pads) for the F/T sensor's tool-weight compensation
        self._probe_mass = float(model.body_subtreemass[self.probe_body])
        self._face_points: dict[int, FloatArray] = {}

    def wrench(self, rng: np.random.Generator | None = None) -> FloatArray:
        """Wrench (N, N·m) the environment exerts on the probe, in the probe frame, about the face centre.

        From the 6-axis F/T sensor between flange and probe, with the tool weight compensated as after a tool
        calibration. Pressing on the skin gives a negative z force (the skin pushes back against the beam).
        With ``rng``, Gaussian sensor noise of :data:`FT_NOISE_STD` is added.
        """
        d = self.data
        f_s = d.sensordata[self._ft_force : self._ft_force + 3]
        t_s = d.sensordata[self._ft_torque : self._ft_torque + 3]
        R = d.xmat[self.probe_body].reshape(3, 3)  # site and probe share orientation
        g = self.model.opt.gravity
        f_g = R.T @ (self._probe_mass * g)
        # sensor: force of the flange on the probe; quasi-statically it balances contact + weight
        f_env = -f_s - f_g
        r_site = np.array([0.0, 0.0, -self.probe.length])
        r_com = self.model.body_ipos[self.probe_body] - r_site
        t_env_site = -t_s - _cross3(r_com, f_g)
        # move the moment from the sensor site to the face centre
        t_env = t_env_site - _cross3(-r_site, f_env)
        w = np.concatenate([f_env, t_env])
        if rng is not None:
            w = w + rng.normal(0.0, 1.0, 6) * np.repeat(FT_NOISE_STD, 3)
        return w

    def contact_force(self) -> float:
        """Total normal contact force between probe face and skin, N (≥ 0)."""
        d = self.data
        n = d.ncon
        if n == 0:
            return 0.0
        adr = d.contact.efc_address[:n]
        return float(np.sum(d.efc_force[adr[adr >= 0]]))

    def edge_forces(self, rng: np.random.Generator | None = None) -> FloatArray:
        """Huang's two edge force sensors (left: −x end, right: +x end of the face), N, clipped to 0–9.8 N.

        With ``rng``, thin-film sensor noise: Gaussian, σ = 0.05 N + 3 % of the reading
        (:data:`EDGE_NOISE`).
        """
        if not self._edge_adr:
            raise ValueError(f"probe={self.probe.name!r} has no edge force sensors; allowed: 'linear'")
        s = self.data.sensordata
        f = np.array([s[a] for a in self._edge_adr])
        if rng is not None:
            f = f + rng.normal(0.0, 1.0, 2) * (EDGE_NOISE[0] + EDGE_NOISE[1] * np.abs(f))
        return np.clip(f, 0.0, EDGE_SENSOR_RANGE)

    def face_points_local(self, n: int = 64) -> FloatArray:
        """(n, 3) element centres on the probe face in the probe frame (computed once per ``n``; do not modify)."""
        p = self._face_points.get(n)
        if p is None:  # fixed in the probe frame
            p = self._face_points[n] = face_points(self.probe, n)
        return p

    def face_points(self, T_world_probe: FloatArray, n: int = 64) -> FloatArray:
        """(n, 3) world points along the array on the probe face (element centres, for coupling)."""
        p = self.face_points_local(n)
        T = T_world_probe
        return p @ T[:3, :3].T + T[:3, 3]
