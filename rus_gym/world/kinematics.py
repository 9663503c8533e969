"""Pinocchio kinematics of a scene's robot, from the same URDF text MuJoCo loads.

:class:`RobotKinematics` carries the pinocchio model with an extra ``probe`` frame on the flange, and the
fixed pose of the URDF root in the world (``T_world_root``). Everything is expressed in the world frame.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import check_choice
from rus_gym.geometry import as_transform
from rus_gym.world._chain import Chain
from rus_gym.world.robots import ROBOTS, robot_urdf

__all__ = ["RobotKinematics"]

FloatArray = NDArray[np.float64]


class RobotKinematics:
    """Forward kinematics and Jacobians of ``robot`` with the probe frame ``T_flange_probe`` on its flange."""

    def __init__(
        self, robot: str, T_world_root: ArrayLike | None = None, T_flange_probe: ArrayLike | None = None
    ):
        self.spec = ROBOTS[check_choice("robot", robot, ROBOTS)]
        self.robot = robot
        self.model = pin.buildModelFromXML(robot_urdf(robot))
        self.T_world_root = np.eye(4) if T_world_root is None else as_transform(T_world_root, "T_world_root")
        self.T_flange_probe = (
            np.eye(4) if T_flange_probe is None else as_transform(T_flange_probe, "T_flange_probe")
        )
        flange_id = self.model.getFrameId(self.spec.flange)
        flange = self.model.frames[flange_id]
        placement = flange.placement * pin.SE3(
            self.T_flange_probe[:3, :3].copy(), self.T_flange_probe[:3, 3].copy()
        )
        self.flange_frame = flange_id
        self.probe_frame = self.model.addFrame(
            pin.Frame("probe", flange.parentJoint, flange_id, placement, pin.FrameType.OP_FRAME)
        )
        self.data = self.model.createData()
        self.nq = self.model.nq
        self.lower = np.array(self.model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(self.model.upperPositionLimit, dtype=np.float64)
        self._R_root = self.T_world_root[:3, :3].copy()
        self._root_identity_rotation = bool(np.allclose(self._R_root, np.eye(3), atol=1e-15, rtol=0))
        self.chain = Chain.from_model(self.model, self.probe_frame, self.T_world_root)
        """The model as a compiled serial chain (:mod:`rus_gym.world._chain`) for the control loop's IK, or None
        when a joint is not an axis-aligned 1-DoF joint."""

    def joint_names(self) -> list[str]:
        """Names of the actuated joints in q order."""
        return [str(n) for n in list(self.model.names)[1:]]

    def _q(self, q: ArrayLike) -> FloatArray:
        a = np.asarray(q, dtype=np.float64)
        if a.shape != (self.nq,) or not np.all(np.isfinite(a)):
            raise ValueError(
                f"q must be {self.nq} finite joint positions for robot {self.robot!r}, got {a.tolist()}"
            )
        return a

    def fk(self, q: ArrayLike, frame: str = "probe") -> FloatArray:
        """``T_world_<frame>`` at ``q``; ``frame`` is "probe", "flange" or any URDF link name."""
        qa = self._q(q)
        fid = (
            self.probe_frame
            if frame == "probe"
            else (self.flange_frame if frame == "flange" else self.model.getFrameId(frame))
        )
        if fid >= self.model.nframes:
            raise ValueError(f"frame={frame!r} is not a frame of robot {self.robot!r}")
        pin.forwardKinematics(self.model, self.data, qa)
        M = pin.updateFramePlacement(self.model, self.data, fid)
        return self.T_world_root @ M.homogeneous

    def fk_jacobian(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(T_world_probe, J)`` with ``J`` the 6×nv world-aligned Jacobian of the probe frame origin (rows:
        linear velocity, angular velocity, both in world coordinates)."""
        return self.fk_jacobian_unchecked(self._q(q))

    def fk_jacobian_unchecked(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`fk_jacobian` without validating ``q`` (float64, shape (nq,)) — for inner control loops."""
        J = pin.computeFrameJacobian(self.model, self.data, q, self.probe_frame, pin.LOCAL_WORLD_ALIGNED)
        M = pin.updateFramePlacement(self.model, self.data, self.probe_frame)
        if self._root_identity_rotation:
            T = M.homogeneous
            T[:3, 3] += self.T_world_root[:3, 3]
            return T, J
        R = self._R_root
        Jw = np.empty_like(J)
        Jw[:3] = R @ J[:3]
        Jw[3:] = R @ J[3:]
        return self.T_world_root @ M.homogeneous, Jw

    def coriolis(self, q: ArrayLike, v: ArrayLike) -> FloatArray:
        """Coriolis and centrifugal joint torques ``C(q, q̇) q̇`` (N·m), without gravity."""
        va = np.asarray(v, dtype=np.float64)
        if va.shape != (self.model.nv,):
            raise ValueError(f"v must have shape ({self.model.nv},) for robot {self.robot!r}, got {va.shape}")
        return self.coriolis_unchecked(self._q(q), va)

    def coriolis_unchecked(self, q: FloatArray, v: FloatArray) -> FloatArray:
        """:meth:`coriolis` without validation — for inner control loops."""
        C = pin.computeCoriolisMatrix(self.model, self.data, q, v)
        return np.asarray(C @ v)
