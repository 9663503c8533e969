"""The compiled chain (rus_gym.world._chain) against pinocchio, the reference: kinematics, log3 and the IK
iteration step for step."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rus_gym.geometry import rotation_about, transform
from rus_gym.world import ROBOTS, RobotKinematics, ik_dls, pose_error
from rus_gym.world._chain import Chain, log3
from rus_gym.world.controllers import IKResult, _dls_step


def _kin(robot: str) -> RobotKinematics:
    # a rotated, offset root and a tilted probe mount, so that neither frame is the identity
    return RobotKinematics(robot, T_world_root=transform(rotation_about([0.3, -0.2, 1.0], 0.7), [0.4, -1.1, 0.2]),
                           T_flange_probe=transform(rotation_about([1.0, 0.0, 0.0], 0.2), [0.0, 0.01, 0.12]))


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_the_compiled_chain_gives_pinocchios_pose_and_jacobian(robot: str) -> None:
    kin = _kin(robot)
    assert kin.chain is not None, f"{robot}: every shipped robot is a chain of axis-aligned 1-DoF joints"
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(np.maximum(kin.lower, -3), np.minimum(kin.upper, 3))
        T_ref, J_ref = kin.fk_jacobian(q)
        T, J = kin.chain.fk_jacobian(q)
        np.testing.assert_allclose(T, T_ref, atol=1e-12)
        np.testing.assert_allclose(J, J_ref, atol=1e-12)


def test_log3_is_pinocchios_at_small_moderate_and_near_pi_angles() -> None:
    rng = np.random.default_rng(1)
    for th in [0.0, 1e-7, 1e-5, 1e-3, 0.3, 1.5, 3.0, np.pi - 1e-2, np.pi - 1e-4, np.pi]:
        for _ in range(5):
            a = rng.normal(size=3)
            R = rotation_about(a, th)
            np.testing.assert_allclose(log3(R), pin.log3(R), atol=1e-7, err_msg=f"theta={th}")


def _reference_ik(kin: RobotKinematics, Tt: np.ndarray, q: np.ndarray, max_iter: int, active: np.ndarray | None
                  ) -> IKResult:
    """The pinocchio iteration of controllers._ik_dls (kept here verbatim as the reference)."""
    mask = np.ones(kin.nq, dtype=bool) if active is None else np.asarray(active, dtype=bool)
    lo, hi = kin.lower, kin.upper
    q = np.clip(q, lo, hi)
    it = 0
    for it in range(1, max_iter + 1):
        T, J = kin.fk_jacobian(q)
        e = pose_error(T, Tt)
        ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
        if ep < 1e-4 and er < 1e-3:
            return IKResult(q, True, ep, er, it - 1)
        at_lo, at_hi = q <= lo + 1e-9, q >= hi - 1e-9
        g = J.T @ e
        free = mask & ~((at_lo & (g < 0)) | (at_hi & (g > 0)))
        q[free] += _dls_step(np.ascontiguousarray(J[:, free]), e, 1e-2, 0.4)
        np.clip(q, lo, hi, out=q)
    e = pose_error(kin.fk(q), Tt)
    ep, er = float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    return IKResult(q, ep < 1e-4 and er < 1e-3, ep, er, it)


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_the_compiled_ik_iterates_as_the_pinocchio_one(robot: str) -> None:
    kin = _kin(robot)
    rng = np.random.default_rng(2)
    active = None
    if ROBOTS[robot].mobile:
        active = np.ones(kin.nq, bool)
        active[:3] = False
    n_converged = n_at_limit = 0
    for _ in range(40):
        q0 = rng.uniform(np.maximum(kin.lower, -3), np.minimum(kin.upper, 3))
        # a target near q0 (a control period's move) or far (a reset), some beyond the joint limits
        dq = rng.normal(scale=rng.choice([0.05, 0.5, 2.0]), size=kin.nq)
        if active is not None:
            dq[:3] = 0.0
        Tt = kin.fk(np.clip(q0 + dq, kin.lower - 0.3, kin.upper + 0.3))
        ref = _reference_ik(kin, Tt, q0.copy(), 60, active)
        got = ik_dls(kin, Tt, q0, max_iter=60, active=active)
        assert got.iterations == ref.iterations and got.converged == ref.converged
        # rounding apart, the same iterates: to 1e-9 where it converged, 1e-6 after 60 iterations without
        tol = 1e-9 if ref.converged else 1e-6
        np.testing.assert_allclose(got.q, ref.q, atol=tol)
        assert got.position_error == pytest.approx(ref.position_error, abs=tol)
        n_converged += ref.converged
        n_at_limit += bool(np.any(np.isclose(ref.q, kin.lower) | np.isclose(ref.q, kin.upper)))
    assert n_converged >= 10 and n_converged < 40  # both outcomes were compared
    assert n_at_limit >= 1  # and the joint-limit branch


def test_a_model_with_another_joint_type_has_no_chain_and_keeps_the_pinocchio_path() -> None:
    model = pin.Model()
    j = model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    model.addFrame(pin.Frame("tip", j, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    assert Chain.from_model(model, model.getFrameId("tip"), np.eye(4)) is None
