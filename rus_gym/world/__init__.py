"""rus_gym.world — MuJoCo scenes of a robotic ultrasound scan: robots, probes, sensors, cameras, controllers.

``MUJOCO_GL`` defaults to ``egl`` (headless rendering) unless the caller set it before importing.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from rus_gym.world.build import build_scene
from rus_gym.world.camera import CAMERA_PRESETS, SKIN_TONES, CameraIntrinsics, DepthNoise, RGBDCamera
from rus_gym.world.controllers import (
    BaseNavigator,
    CartesianImpedanceController,
    IKResult,
    ik_dls,
    manipulability,
    pose_error,
)
from rus_gym.world.keypoints import COCO17, VISIBILITY, KeypointDetector, KeypointSource
from rus_gym.world.kinematics import RobotKinematics
from rus_gym.world.probes import PROBE_SHAPES, ProbeShape, face_points
from rus_gym.world.robots import ROBOTS, RobotSpec
from rus_gym.world.scene import CAMERA_MOUNTS, CONTROL_PERIOD, N_SUBSTEPS, Scene

__all__ = [
    "CAMERA_MOUNTS",
    "CAMERA_PRESETS",
    "COCO17",
    "CONTROL_PERIOD",
    "N_SUBSTEPS",
    "PROBE_SHAPES",
    "ROBOTS",
    "SKIN_TONES",
    "VISIBILITY",
    "BaseNavigator",
    "CameraIntrinsics",
    "CartesianImpedanceController",
    "DepthNoise",
    "IKResult",
    "KeypointDetector",
    "KeypointSource",
    "ProbeShape",
    "RGBDCamera",
    "RobotKinematics",
    "RobotSpec",
    "Scene",
    "build_scene",
    "face_points",
    "ik_dls",
    "manipulability",
    "pose_error",
]
