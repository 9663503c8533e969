"""rus_gym.control — the papers' force and image laws; pure numpy (arrays in, arrays out).

* :mod:`.admittance` — Tang et al. 2024 Eq. 11–13, axial admittance control;
* :mod:`.isc` — Tang et al. 2024 Eq. 14–16 / Table 1, image steering control;
* :mod:`.coordination` — Tang et al. 2024 section 2.4.3, force safety first, image second;
* :mod:`.two_sensor` — Huang et al.'s two edge force sensors rule (Fig. 7);
* :mod:`.hybrid_force` — ARUS's PI hybrid force law (Eq. 6–8) over the Cartesian impedance law
  (:class:`HybridForceImpedance`, Fig. 6); MORUSS's proportional law at 2.5 N is
  ``PIForceController(f_desired=2.5, k_i=0.0)``;
* :mod:`.safety` — ARUS/MORUSS pause (6 N) and abort (15 N) monitor;
* :mod:`.visual_servoing` — ARUS's local (re-queue frames out of tolerance, Eq. 9) and global (gaps in the
  reconstruction) visual servoing, section III-G.
"""

from rus_gym.control.admittance import AdmittanceController, admittance_step, compensated_pose
from rus_gym.control.coordination import CoordinatedCommand, CoordinationMode, coordinate
from rus_gym.control.hybrid_force import (
    ARUS_FORCE_N,
    VS_FORCE_TOLERANCE_N,
    HybridForceImpedance,
    PIForceController,
    adjusted_position,
    within_force_tolerance,
)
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
from rus_gym.control.visual_servoing import LocalVisualServo, gap_targets, reconstruction_gaps

__all__ = [
    "ABORT_FORCE_N",
    "ARUS_FORCE_N",
    "MU0_GATE",
    "PAUSE_FORCE_N",
    "SIDE_RULES",
    "VS_FORCE_TOLERANCE_N",
    "AdmittanceController",
    "CoordinatedCommand",
    "CoordinationMode",
    "HybridForceImpedance",
    "ImageSteeringController",
    "IscResult",
    "LocalVisualServo",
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
    "gap_targets",
    "invalid_edge_counts",
    "reconstruction_gaps",
    "steered_pose6",
    "steered_transform",
    "steering_angle",
    "two_sensor_adjustment",
    "within_force_tolerance",
]
