import numpy as np
import pytest

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import apply, invert, rotation_about, transform
from rus_gym.pipeline import (
    adjust_camera,
    camera_target_pose,
    deproject_keypoints,
    pose_difference,
    posture_plane,
)

KP = np.array([[0.17, 0.0, 0.15], [-0.17, 0.0, 0.15], [0.13, -0.55, 0.16], [-0.13, -0.55, 0.16]])


def test_posture_plane_tilted():
    R = rotation_about([1.0, 0.3, 0.0], 0.3)
    kp = KP @ R.T
    kp[:, 2] -= kp[:, 2].mean()
    pl = posture_plane(kp)
    n_true = R @ np.array([0, 0, 1.0])
    # plane through 4 non-coplanar points: normal near the rotated z
    assert abs(pl.normal @ n_true) > 0.999
    assert pl.normal @ n_true > 0  # anterior side from (B-A)x(C-A)
    # projections lie on the plane through the centre
    np.testing.assert_allclose((pl.projections - pl.centre) @ pl.normal, 0, atol=1e-12)


def test_camera_target_pose_axes():
    T = camera_target_pose(KP, 0.67)
    pl = posture_plane(KP)
    np.testing.assert_allclose(T[:3, 2], -pl.normal, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], pl.centre + 0.67 * pl.normal, atol=1e-12)
    ab = pl.projections[1] - pl.projections[0]
    assert T[:3, 0] @ ab / np.linalg.norm(ab) == pytest.approx(1.0)
    np.testing.assert_allclose(np.cross(T[:3, 0], T[:3, 1]), T[:3, 2], atol=1e-12)
    # the keypoints seen from the adjusted camera lie symmetric about its optical axis
    kc = apply(invert(T), KP)
    assert kc[0, 0] == pytest.approx(-kc[1, 0], abs=1e-9)


def test_degenerate_keypoints():
    with pytest.raises(DegenerateInputError, match="collinear"):
        posture_plane(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0.0]]))
    with pytest.raises(ValueError, match="non-finite"):
        posture_plane(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0.0]]))


def test_deproject_keypoints_plane():
    fx = fy = 500.0
    cx, cy = 64.0, 48.0
    depth = np.full((96, 128), 0.7)
    pix = np.array([[10.0, 20.0], [100.0, 80.0]])
    pts = deproject_keypoints(pix, depth, fx, fy, cx, cy)
    np.testing.assert_allclose(pts[0], [(10 - 64) * 0.7 / 500, (20 - 48) * 0.7 / 500, 0.7])
    T = transform(t=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(deproject_keypoints(pix, depth, fx, fy, cx, cy, T), pts + np.array([1, 2, 3]))
    with pytest.raises(ValueError, match="outside"):
        deproject_keypoints([[200.0, 5.0]], depth, fx, fy, cx, cy)
    depth[:30, :30] = 0.0
    with pytest.raises(DegenerateInputError, match="no valid depth"):
        deproject_keypoints([[10.0, 10.0]], depth, fx, fy, cx, cy)


def _perspective_detector(T_ref_camera):
    """Keypoints biased by the viewing angle: a detector on a tilted view misplaces the joints along the
    image plane by 3 cm per radian of tilt; the bias vanishes when the camera looks along the normal."""
    pl = posture_plane(KP)
    tilt = np.arccos(np.clip(-T_ref_camera[:3, 2] @ pl.normal, -1, 1))
    return KP + 0.03 * tilt * np.array([1.0, 0.5, 0.0])


def test_adjust_camera_converges_from_tilted_start():
    T0 = transform(rotation_about([1, 0, 0], np.pi - 0.4), [0.2, -0.5, 0.8])
    res = adjust_camera(_perspective_detector, T0)
    assert res.converged and 2 <= res.iterations <= 5
    assert len(res.history) == res.iterations + 1
    final = camera_target_pose(KP)
    d, ang = pose_difference(res.T_ref_camera, final)
    assert d < 0.01 and ang < 0.02
    np.testing.assert_allclose(res.keypoints, KP, atol=1e-3)


def test_adjust_camera_stops_after_max_iterations():
    calls = []

    def drifting(T):
        calls.append(1)
        return KP + np.array([0.05 * len(calls), 0, 0])  # the body keeps moving: never converges

    res = adjust_camera(drifting, np.eye(4) @ transform(rotation_about([1, 0, 0], np.pi), [0, 0, 0.8]))
    assert not res.converged and res.iterations == 5


def test_adjust_camera_bad_args():
    with pytest.raises(ValueError, match="max_iterations"):
        adjust_camera(lambda T: KP, np.eye(4), max_iterations=0)
    with pytest.raises(ValueError, match="threshold"):
        adjust_camera(lambda T: KP, np.eye(4), threshold=-1.0)
