"""rus_gym.control — the papers' force and image laws; pure numpy (arrays in, arrays out).

* :mod:`.admittance` — Tang et al. 2024 Eq. 11–13, axial admittance control;
* :mod:`.isc` — Tang et al. 2024 Eq. 14–16 / Table 1, image steering control;
* :mod:`.coordination` — Tang et al. 2024 section 2.4.3, force safety first, image second;
* :mod:`.two_sensor` — Huang et al.'s two edge force sensors rule (Fig. 7);
* :mod:`.hybrid_force` — ARUS's PI hybrid force law (Eq. 6–8);
* :mod:`.safety` — ARUS/MORUSS pause (6 N) and abort (15 N) monitor.
"""

from rus_gym.control.admittance import AdmittanceController, admittance_step, compensated_pose
from rus_gym.control.coordination import CoordinatedCommand, CoordinationMode, coordinate
from rus_gym.control.hybrid_force import PIForceController, adjusted_position
from rus_gym.control.isc import (
    MU0_GATE,
    SIDE_RULES,
    ImageSteeringController,
    IscResult,
    ObservationRegion,
    ObservationWindow,
    default_region,
    invalid_edge_counts,
    steered_pose6,
    steered_transform,
    steering_angle,
)
from rus_gym.control.safety import ABORT_FORCE_N, PAUSE_FORCE_N, SafetyMonitor, SafetyState
from rus_gym.control.two_sensor import TwoSensorCommand, two_sensor_adjustment

__all__ = [
    "ABORT_FORCE_N",
    "MU0_GATE",
    "PAUSE_FORCE_N",
    "SIDE_RULES",
    "AdmittanceController",
    "CoordinatedCommand",
    "CoordinationMode",
    "ImageSteeringController",
    "IscResult",
    "ObservationRegion",
    "ObservationWindow",
    "PIForceController",
    "SafetyMonitor",
    "SafetyState",
    "TwoSensorCommand",
    "adjusted_position",
    "admittance_step",
    "compensated_pose",
    "coordinate",
    "default_region",
    "invalid_edge_counts",
    "steered_pose6",
    "steered_transform",
    "steering_angle",
    "two_sensor_adjustment",
]
