import numpy as np
import pytest

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import apply, invert, rotation_about, transform
from rus_gym.pipeline import (
    KeypointsNotSeenError,
    adjust_camera,
    camera_target_pose,
    complete_keypoints,
    deproject_keypoints,
    find_keypoint_view,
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


# ------------------------------------------------------------------ finding the body (keypoints not seen)

FOV_HALF = np.tan(np.deg2rad(30.0))  # a pinhole camera with ±30° of view in both image axes


def _frustum_detector(visible_extra=None):
    """Sees a keypoint when it lies in front of the camera within the ±30° frustum; NaN rows otherwise."""
    calls = []

    def detect(T):
        calls.append(np.asarray(T).copy())
        pc = apply(invert(T), KP)
        seen = (pc[:, 2] > 0) & (np.abs(pc[:, 0]) <= FOV_HALF * pc[:, 2]) & (np.abs(pc[:, 1]) <= FOV_HALF * pc[:, 2])
        if visible_extra is not None:
            seen &= visible_extra(T)
        out = KP.copy()
        out[~seen] = np.nan
        return out

    return detect, calls


def _looking_down(x, y, z=0.82):
    return transform(rotation_about([1, 0, 0], np.pi), [x, y, z])


def test_complete_keypoints_parallelogram():
    for m in range(4):
        kp = KP.copy()
        kp[m] = np.nan
        est = complete_keypoints(kp)
        np.testing.assert_allclose(np.delete(est, m, axis=0), np.delete(KP, m, axis=0))
        # the torso is a trapezoid (shoulders wider than hips): the estimate is within a few cm
        assert np.linalg.norm(est[m] - KP[m]) < 0.1
    with pytest.raises(DegenerateInputError, match="exactly one missing"):
        complete_keypoints(np.full((4, 3), np.nan))


def test_adjust_camera_recovers_a_shoulder_out_of_view():
    """The start pose is shifted towards the subject's right so that shoulder A is out of view: the completed
    parallelogram centres the camera, and the adjustment ends at the paper's pose with all four seen."""
    detect, calls = _frustum_detector()
    T0 = _looking_down(-0.24, -0.275)
    assert np.isnan(detect(T0)).any(axis=1).tolist() == [True, False, False, False]
    calls.clear()
    res = adjust_camera(detect, T0)
    assert res.converged and np.isfinite(res.keypoints).all()
    assert len(res.search_poses) >= 1
    d, ang = pose_difference(res.T_ref_camera, camera_target_pose(KP))
    assert d < 1e-9 and ang < 1e-9


def test_adjust_camera_searches_when_two_keypoints_are_missing():
    """Both hips out of view: no completion is possible, the ring search finds a view and Tang's iteration
    takes over from there."""
    detect, _ = _frustum_detector()
    T0 = _looking_down(0.0, 0.0, z=0.75)
    missing = np.isnan(detect(T0)).any(axis=1)
    assert missing.tolist() == [False, False, True, True]
    res = adjust_camera(detect, T0)
    assert res.converged and np.isfinite(res.keypoints).all()
    # search poses keep the start's orientation and height (the working distance)
    for T in res.search_poses:
        np.testing.assert_allclose(T[:3, :3], T0[:3, :3])
        assert T[2, 3] == pytest.approx(T0[2, 3])


def test_adjust_camera_with_every_keypoint_seen_makes_the_papers_calls_only():
    detect, calls = _frustum_detector()
    res = adjust_camera(detect, camera_target_pose(KP) @ transform(t=[0.02, 0.01, 0.0]))
    assert res.search_poses == [] and len(calls) == res.iterations + 1


def test_no_view_sees_the_body_raises_naming_keypoints_and_poses():
    detect, calls = _frustum_detector(visible_extra=lambda T: np.array([False, True, True, True]))
    with pytest.raises(KeypointsNotSeenError, match=r"A \(left shoulder\)") as info:
        adjust_camera(detect, _looking_down(0.0, -0.3))
    err = info.value
    assert err.missing == [0] and len(err.poses_tried) == len(calls)
    # the start pose, the completed-parallelogram view and 5 rings of 8
    assert len(err.poses_tried) == 1 + 1 + 5 * 8
    assert "42 camera poses tried" in str(err)
    assert "subject 1176" in str(err.with_subject(1176))


def test_unreachable_search_poses_are_skipped_and_counted():
    detect, calls = _frustum_detector()
    T0 = _looking_down(0.0, 0.0, z=0.75)  # hips out of view
    with pytest.raises(KeypointsNotSeenError, match="40 more out of the robot's reach") as info:
        adjust_camera(detect, T0, is_reachable=lambda T: False)
    assert len(calls) == 1 and info.value.missing == [2, 3]
    with pytest.raises(ValueError, match="search_step"):
        find_keypoint_view(detect, T0, search_step=0.0)
