"""Huang et al.'s two-edge-force-sensor rule (001_42faa4cbf2bf5233.txt, section II-E, Fig. 7–8).

Two force sensors sit on the left and right ends of the probe face. With a target force ``F_target`` and a
floating size ``f``, a reading is *normal* in ``(F_target − f, F_target + f)``:

* both below ``F_target − f`` → move closer to the tissue by ``d`` along ``V_p`` (the scan-point normal);
* both above ``F_target + f`` → move away by ``d``;
* one below ``F_target − f`` and the other normal or above → rotate by ``θ`` about the axis perpendicular to
  ``V_p`` and ``V_e`` (the image-plane normal), *towards the side of the smaller force* (the paper: "in the
  opposite direction of the smaller force" as seen from the reading, i.e. that side is pressed harder);
* both normal → no adjustment ("suspended until both values fall into the normal range").

Cases the paper leaves open, our choice: one above ``F_target + f`` and the other normal → rotate away from
the larger force (the mirror of the rule above). Step sizes: the controller C(s) turns the force error into
an increment whose magnitude the paper bounds by ``d ≤ 0.2 mm`` and ``θ ≤ 0.2°``; we scale linearly with the
error, ``d = d_max · min(1, |e| / f)`` (e the mean error for translations, the left–right difference for
rotations), so the loop slows down near the band and never exceeds the paper's limits.

Signs: ``d > 0`` presses into the tissue; ``θ > 0`` presses the *left* sensor harder (the rus_gym probe's
``−x`` end), i.e. a rotation by ``+θ`` about the probe's own ``y`` axis (``R ← R·R_y(θ)`` with z along the
beam: the ``+x`` end lifts, the ``−x`` end presses; RusSweep3D-v0 checks it in closed loop).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TwoSensorCommand", "two_sensor_adjustment"]

D_MAX = 0.2e-3
"""Huang: the maximum translation step, 0.2 mm."""
THETA_MAX = float(np.deg2rad(0.2))
"""Huang: the maximum rotation step, 0.2°."""


@dataclass(frozen=True)
class TwoSensorCommand:
    d: float
    """Translation along the scan-point normal, metres, positive towards the tissue."""
    theta: float
    """Rotation about the image-plane normal, radians, positive pressing the left sensor harder."""


def two_sensor_adjustment(
    f_left: float,
    f_right: float,
    f_target: float = 4.5,
    f_band: float = 1.0,
    d_max: float = D_MAX,
    theta_max: float = THETA_MAX,
) -> TwoSensorCommand:
    """Huang's Fig. 7 rule for one control period; forces in N. Defaults: the middle of Huang's [1 N, 8 N]
    working range as target, ±1 N band (both are operator settings in the paper)."""
    for name, v in (("f_left", f_left), ("f_right", f_right), ("f_target", f_target)):
        if not np.isfinite(v):
            raise ValueError(f"{name}={v!r} is not allowed; allowed: a finite force in N")
    if not (f_band > 0 and d_max >= 0 and theta_max >= 0):
        raise ValueError(
            f"f_band={f_band!r}, d_max={d_max!r}, theta_max={theta_max!r}; "
            "allowed: f_band > 0, the others >= 0"
        )
    lo, hi = f_target - f_band, f_target + f_band

    def level(f: float) -> int:
        return -1 if f <= lo else (1 if f >= hi else 0)

    ll, lr = level(f_left), level(f_right)
    if ll == 0 and lr == 0:
        return TwoSensorCommand(0.0, 0.0)
    if ll == -1 and lr == -1:
        e = f_target - 0.5 * (f_left + f_right)
        return TwoSensorCommand(d_max * min(1.0, e / f_band), 0.0)
    if ll == 1 and lr == 1:
        e = 0.5 * (f_left + f_right) - f_target
        return TwoSensorCommand(-d_max * min(1.0, e / f_band), 0.0)
    step = theta_max * min(1.0, abs(f_left - f_right) / f_band)
    if ll == -1 or lr == -1:
        # one side too light: press the lighter side
        return TwoSensorCommand(0.0, step if ll == -1 else -step)
    # one side too heavy, the other normal: relieve the heavier side
    return TwoSensorCommand(0.0, -step if ll == 1 else step)
