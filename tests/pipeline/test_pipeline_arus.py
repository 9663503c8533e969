"""ARUS calibration and planning (003_5c615332ef8e7054.txt II-B to II-D): hand-eye AX = XB, the sphere-phantom
ultrasound calibration (Eq. 2-4), the RANSAC table plane, the ROI and the N × 7 trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.errors import DegenerateInputError, UnknownNameError
from rus_gym.geometry import rotx, roty, transform
from rus_gym.pipeline.arus import (
    HAND_EYE_METHODS,
    arus_roi,
    arus_trajectory,
    calibrate_hand_eye,
    calibrate_us,
    compare_hand_eye_methods,
    fit_table_plane,
    plan_from_scene,
    rotation_error_deg,
    simulate_handeye_views,
    simulate_sphere_frames,
    sphere_centres,
    trajectory_transforms,
    trilaterate,
)

# --- hand-eye (II-B) -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def views_low_noise():
    return simulate_handeye_views(20, pixel_noise=0.1, seed=3)


@pytest.mark.parametrize("method", sorted(HAND_EYE_METHODS))
def test_hand_eye_recovers_the_mount(views_low_noise, method):
    v = views_low_noise
    X = calibrate_hand_eye(v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam, method=method)
    # at 0.1 px corner noise every OpenCV method is within 0.1° and 1 mm of the true EE T_C
    assert rotation_error_deg(X[:3, :3], v.T_flange_camera[:3, :3]) < 0.1
    assert np.linalg.norm(X[:3, 3] - v.T_flange_camera[:3, 3]) < 1e-3


def test_hand_eye_exact_without_noise():
    v = simulate_handeye_views(8, pixel_noise=0.0, seed=1)
    rows = compare_hand_eye_methods(v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam,
                                    v.T_flange_camera)
    assert [r.method for r in rows] == list(HAND_EYE_METHODS)
    for r in rows:
        assert r.rotation_error_deg < 1e-3 and r.translation_error_mm < 1e-3 and r.board_spread_mm < 1e-3


def test_hand_eye_comparison_at_1px_names_the_weak_method():
    """At 1 px noise Park, Horaud, Tsai and Daniilidis stay within 5 mm; Andreff's linear translation
    estimate is the one that degrades (measured: 12 mm) — and the board spread, which needs no truth, shows
    it."""
    v = simulate_handeye_views(20, pixel_noise=1.0, seed=1)
    rows = {r.method: r for r in compare_hand_eye_methods(v.R_gripper2base, v.t_gripper2base, v.R_target2cam,
                                                           v.t_target2cam, v.T_flange_camera)}
    for m in ("tsai", "park", "horaud", "daniilidis"):
        assert rows[m].translation_error_mm < 5.0 and rows[m].rotation_error_deg < 1.0
    assert rows["andreff"].translation_error_mm > 2 * rows["park"].translation_error_mm
    assert rows["andreff"].board_spread_mm > 2 * rows["park"].board_spread_mm
    assert abs(v.reprojection_px - np.sqrt(2.0)) < 0.2  # 2-D RMS of 1 px per axis


def test_hand_eye_degenerate_and_bad_inputs(views_low_noise):
    v = views_low_noise
    n = len(v.R_gripper2base)
    one_axis = np.stack([rotx(0.1 * k) for k in range(n)])
    with pytest.raises(DegenerateInputError, match="R_gripper2base"):
        calibrate_hand_eye(one_axis, v.t_gripper2base, v.R_target2cam, v.t_target2cam)
    with pytest.raises(UnknownNameError, match=r"method='parc'.*'park'"):
        calibrate_hand_eye(v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam, method="parc")
    with pytest.raises(ValueError, match="t_target2cam"):
        calibrate_hand_eye(v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam[:-1])
    bad = v.R_gripper2base.copy()
    bad[2] *= 1.1
    with pytest.raises(ValueError, match=r"R_gripper2base\[2\]"):
        calibrate_hand_eye(bad, v.t_gripper2base, v.R_target2cam, v.t_target2cam)
    with pytest.raises(DegenerateInputError, match="at least 3"):
        calibrate_hand_eye(v.R_gripper2base[:2], v.t_gripper2base[:2], v.R_target2cam[:2], v.t_target2cam[:2])


# --- ultrasound calibration (II-C) ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def sphere_frames():
    return simulate_sphere_frames(40, seed=2)


def test_sphere_centres_found_in_simulated_frames(sphere_frames):
    sf = sphere_frames
    c, r = sphere_centres(sf.frames)
    assert np.isfinite(c).all()
    err = np.linalg.norm(c - sf.centres_px, axis=1)
    assert err.max() < 1.5  # px (0.23 mm pixels)
    # radius: the sphere's cross-section sqrt(R² − e²) ≈ R, widened by the point-spread function
    assert np.all(np.abs(r * sf.pixel_mm - sf.sphere_radius * 1e3) < 0.6)
    ch, _ = sphere_centres(sf.frames, method="hough")
    assert np.nanmedian(np.linalg.norm(ch - sf.centres_px, axis=1)) < 3.0
    blank = np.zeros((2, 64, 64), np.uint8)
    assert np.isnan(sphere_centres(blank)[0]).all()


def test_us_calibration_on_simulated_frames(sphere_frames):
    sf = sphere_frames
    c, _ = sphere_centres(sf.frames)
    cal = calibrate_us(sf.T_base_flange, c, sf.pixel_mm)
    X = sf.T_flange_image
    assert rotation_error_deg(cal.T_ee_image[:3, :3], X[:3, :3]) < 1.0
    assert np.linalg.norm(cal.T_ee_image[:3, 3] - X[:3, 3]) < 1e-3
    assert np.linalg.norm(cal.sphere_position - sf.sphere_position) < 5e-4
    # the residual is at the level of the plane's 0.3 mm elevation scatter and the 0.15 mm centre error
    assert 0.1 < cal.rmse_mm < 0.6
    # Eq. 3 maps the detected centres onto the sphere
    p = np.array([cal.pixels_to_base(T, uv)[0] for T, uv in zip(sf.T_base_flange, c)])
    np.testing.assert_allclose(np.sqrt(np.mean(np.sum((p - cal.sphere_position) ** 2, 1))) * 1e3, cal.rmse_mm)


def _analytic_centres(rng, X, p, s, n, noise_px):
    """Flange poses and the exact image positions of the sphere centre (in the image plane) plus noise."""
    T = np.empty((n, 4, 4))
    uv = np.empty((n, 2))
    for i in range(n):
        R = rotx(np.pi) @ rotx(rng.uniform(-0.4, 0.4)) @ roty(rng.uniform(-0.4, 0.4))
        R = transform(np.array([[np.cos(a := rng.uniform(-3, 3)), -np.sin(a), 0], [np.sin(a), np.cos(a), 0],
                                [0, 0, 1]]))[:3, :3] @ R
        uv[i] = rng.uniform([40, 40], [220, 220])
        q_img = np.array([uv[i, 0] * s, uv[i, 1] * s, 0.0, 1.0])
        q_flange = X @ q_img
        T[i] = transform(R, p - R @ q_flange[:3])
    return T, uv + rng.normal(0.0, noise_px, uv.shape)


def test_us_calibration_recovers_a_known_transform():
    rng = np.random.default_rng(5)
    X = transform(rotx(1.4) @ roty(0.2), [0.01, -0.02, 0.16])
    p = np.array([0.5, 0.1, 0.05])
    s = 0.0002
    T, uv = _analytic_centres(rng, X, p, s, 80, 0.5)
    cal = calibrate_us(T, uv, s * 1e3)
    assert rotation_error_deg(cal.T_ee_image[:3, :3], X[:3, :3]) < 0.2
    assert np.linalg.norm(cal.T_ee_image[:3, 3] - X[:3, 3]) < 3e-4
    assert cal.rmse_mm < 0.5 * 0.2 * np.sqrt(2)  # below the 0.14 mm the noise alone puts in the images
    assert cal.rmse_mm > 0.03
    known = calibrate_us(T, uv, s * 1e3, sphere_position=p)
    np.testing.assert_array_equal(known.sphere_position, p)
    free = calibrate_us(T, uv, None, estimate_scale=True)
    np.testing.assert_allclose(free.pixel_mm, (0.2, 0.2), rtol=0.01)
    # the frames that failed detection (NaN) are skipped
    uv2 = uv.copy()
    uv2[:5] = np.nan
    assert calibrate_us(T, uv2, s * 1e3).n_frames == 75


def test_us_calibration_degenerate_inputs():
    rng = np.random.default_rng(1)
    X = transform(rotx(1.4), [0.0, 0.0, 0.16])
    T, uv = _analytic_centres(rng, X, np.array([0.5, 0.0, 0.05]), 2e-4, 20, 0.0)
    same = np.repeat(T[:1], 20, axis=0)
    same[:, :3, 3] += rng.normal(0, 0.01, (20, 3))
    with pytest.raises(DegenerateInputError, match="poses"):
        calibrate_us(same, uv, 0.2)
    with pytest.raises(DegenerateInputError, match="centres_px"):
        calibrate_us(T[:4], uv[:4], 0.2)
    with pytest.raises(ValueError, match="centres_px"):
        calibrate_us(T, uv[:-1], 0.2)
    with pytest.raises(ValueError, match="pixel_mm"):
        calibrate_us(T, uv, -0.2)
    with pytest.raises(UnknownNameError, match="loss"):
        calibrate_us(T, uv, 0.2, loss="l1")


def test_trilateration_of_the_sphere():
    rng = np.random.default_rng(7)
    p = np.array([0.45, 0.02, 0.1])
    refs = p + np.array([[0.04, 0.03, 0.0], [-0.04, 0.03, 0.0], [-0.04, -0.03, 0.0], [0.04, -0.03, 0.02]])
    d = np.linalg.norm(refs - p, axis=1)
    np.testing.assert_allclose(trilaterate(refs, d), p, atol=1e-9)
    noisy = trilaterate(refs + rng.normal(0, 2e-4, refs.shape), d)  # 0.2 mm pointer error
    assert np.linalg.norm(noisy - p) < 2e-3
    with pytest.raises(DegenerateInputError, match="coplanar"):
        trilaterate(refs[:, :2] @ np.eye(2, 3), d)
    with pytest.raises(ValueError, match="distances"):
        trilaterate(refs, d[:3])


# --- ROI and trajectory (II-D) -------------------------------------------------------------------------


def _table_cloud(rng, n_table=20000, n_outliers=0):
    """A table tilted by 10° about x (camera-like frame), outliers scattered over a box."""
    R = rotx(np.radians(10.0))
    xy = rng.uniform(-0.3, 0.3, (n_table, 2))
    pts = np.column_stack([xy, np.zeros(n_table)]) @ R.T + [0.0, 0.0, -0.5]
    pts += rng.normal(0.0, 0.001, pts.shape) * R[:, 2]
    out = rng.uniform([-0.3, -0.3, -0.6], [0.3, 0.3, -0.2], (n_outliers, 3))
    return np.concatenate([pts, out]), R


def test_ransac_table_plane_with_outliers():
    rng = np.random.default_rng(0)
    pts, R = _table_cloud(rng, 14000, 6000)  # 30 % outliers
    plane = fit_table_plane(pts, viewpoint=(0.0, 0.0, 0.5))
    assert np.degrees(np.arccos(min(1.0, plane.normal @ R[:, 2]))) < 0.3  # oriented up, to the viewpoint
    assert abs(plane.height(np.array([0.0, 0.0, -0.5]))) < 5e-4
    assert plane.inliers[:14000].mean() > 0.99 and plane.inliers[14000:].mean() < 0.05
    assert plane.rmse < 0.0015
    with pytest.raises(DegenerateInputError, match="points"):
        fit_table_plane(np.tile([[0.0, 0.0, 1.0]], (10, 1)))
    with pytest.raises(ValueError, match="points"):
        fit_table_plane(np.array([[0.0, 0.0, np.nan]] * 5))


def test_table_plane_up_hint_rejects_a_larger_slanted_plane():
    rng = np.random.default_rng(3)
    table = np.column_stack([rng.uniform(-0.3, 0.3, (5000, 2)), np.zeros(5000)])
    R = roty(np.radians(40.0))
    slope = np.column_stack([rng.uniform(-0.2, 0.2, (8000, 2)), np.zeros(8000)]) @ R.T + [0.0, 0.0, 0.1]
    pts = np.concatenate([table, slope])
    assert fit_table_plane(pts, viewpoint=(0, 0, 1)).normal @ [0, 0, 1] < 0.9  # the bigger plane wins
    plane = fit_table_plane(pts, viewpoint=(0, 0, 1), up=(0.0, 0.1, 1.0))
    assert plane.normal @ [0, 0, 1] > 0.9999 and plane.inliers[:5000].all()
    with pytest.raises(DegenerateInputError, match="max_tilt_deg"):
        fit_table_plane(slope, up=(1.0, 0.0, 0.0), max_tilt_deg=10.0)
    with pytest.raises(ValueError, match="up="):
        fit_table_plane(pts, up=(0.0, 0.0, 0.0))


def _forearm_cloud(rng, clutter=True):
    """A table (z = 0) with a half-cylinder 'forearm' of radius 3 cm along y (length 24 cm), clutter boxes
    outside the fiducials, 1 mm depth noise; fiducials around the forearm."""
    tab = np.column_stack([rng.uniform(-0.25, 0.25, 40000), rng.uniform(-0.25, 0.25, 40000), np.zeros(40000)])
    th = rng.uniform(-np.pi / 2, np.pi / 2, 30000)
    y = rng.uniform(-0.12, 0.12, 30000)
    arm = np.column_stack([0.03 * np.sin(th), y, 0.03 * np.cos(th)])
    parts = [tab, arm]
    if clutter:
        parts.append(rng.uniform([0.10, -0.2, 0.0], [0.2, 0.2, 0.15], (5000, 3)))  # a box beside it (a torso)
    pts = np.concatenate(parts)
    pts[:, 2] += rng.normal(0.0, 0.001, len(pts))
    fid = np.array([[-0.06, -0.14, 0.0], [0.06, -0.14, 0.0], [0.06, 0.14, 0.0], [-0.06, 0.14, 0.0]])
    return pts, fid


@pytest.fixture(scope="module")
def forearm_roi():
    rng = np.random.default_rng(1)
    pts, fid = _forearm_cloud(rng)
    T = transform(rotx(np.pi), [0.4, 0.0, 0.5])  # cloud frame → base: a camera looking down from 0.5 m
    Ti = np.linalg.inv(T)
    pc = pts @ Ti[:3, :3].T + Ti[:3, 3]
    fc = fid @ Ti[:3, :3].T + Ti[:3, 3]
    return arus_roi(pc, fc, T_base_cloud=T), T  # base = the table frame of _forearm_cloud


def test_roi_is_the_object_within_the_fiducials(forearm_roi):
    roi, T = forearm_roi
    rel = roi.points  # the base frame is the table's (z up, origin on the table)
    assert np.all(roi.plane_normal @ [0, 0, 1] > 0.999)
    assert np.all(rel[:, 2] >= 0.008)  # ≥ 1 cm above the table (voxel centroids of noisy points)
    assert np.all(np.abs(rel[:, 0]) <= 0.035) and np.all(np.abs(rel[:, 1]) <= 0.125)  # no clutter, no table
    assert abs(roi.long_axis @ [0.0, 1.0, 0.0]) > 0.999
    # 8 mm voxels: a 6 cm × 24 cm half-cylinder holds a few hundred of them
    assert 150 < len(roi.points) < 700
    assert len(roi.mesh.triangles) > len(roi.points)
    assert np.all(np.asarray(roi.mesh.vertex_normals) @ roi.plane_normal > 0)


def test_trajectory_spacing_quaternions_and_normals(forearm_roi):
    roi, T = forearm_roi
    traj = arus_trajectory(roi)
    assert traj.shape[1] == 7 and len(traj) > 400
    step = np.linalg.norm(np.diff(traj[:, :3], axis=0), axis=1)
    np.testing.assert_allclose(step, 0.0005, atol=2e-6)
    np.testing.assert_allclose(np.linalg.norm(traj[:, 3:], axis=1), 1.0, atol=1e-12)
    assert traj[0, 6] >= 0 and np.all(np.einsum("ij,ij->i", traj[1:, 3:], traj[:-1, 3:]) > 0)  # one hemisphere
    Tp = trajectory_transforms(traj)
    rel = Tp[:, :3, 3]
    # on the half-cylinder's crest (x ≈ 0, z ≈ 3 cm): the probe's z along −normal = straight down
    assert np.all(np.abs(rel[:, 0]) < 0.004) and np.all(np.abs(rel[:, 2] - 0.03) < 0.004)
    normal = np.column_stack([rel[:, 0], np.zeros(len(rel)), rel[:, 2]])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", Tp[:, :3, 2], -normal), -1, 1)))
    assert ang.max() < 6.0
    # the array (x) stays across the object: one direction throughout
    assert np.all(np.abs(Tp[:, :3, 0] @ roi.cross_axis) > 0.99)
    assert np.ptp(rel[:, 1]) > 0.2  # from end to end less 1 cm margins (24 cm object, 8 mm voxels)
    # reversed direction and a finer spacing
    back = arus_trajectory(roi, 0.001, direction=-roi.long_axis)
    assert (back[-1, :3] - back[0, :3]) @ roi.long_axis < 0
    np.testing.assert_allclose(np.linalg.norm(np.diff(back[:, :3], axis=0), axis=1), 0.001, atol=4e-6)


def test_trajectory_through_waypoints(forearm_roi):
    roi, T = forearm_roi
    w = np.array([[0.01, -0.05, 0.0], [-0.01, 0.05, 0.0]])  # the paper's markers picked on the mesh
    traj = arus_trajectory(roi, waypoints=w)
    assert np.linalg.norm(traj[0, :2] - w[0, :2]) < 0.002 and np.linalg.norm(traj[-1, :2] - w[1, :2]) < 0.002
    with pytest.raises(DegenerateInputError, match="waypoints"):
        arus_trajectory(roi, waypoints=[w[0], w[0]])


def test_roi_degenerate_inputs():
    rng = np.random.default_rng(2)
    pts, fid = _forearm_cloud(rng, clutter=False)
    with pytest.raises(DegenerateInputError, match="fiducials"):
        arus_roi(pts, fid[[0, 0, 0]], viewpoint=(0, 0, 1))
    with pytest.raises(DegenerateInputError, match="points"):
        arus_roi(pts[:40000], viewpoint=(0, 0, 1))  # only the table: nothing 1 cm above it
    with pytest.raises(ValueError, match="points"):
        arus_roi(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="voxel"):
        arus_roi(pts, voxel=0.0)
    roi = arus_roi(pts, fid, viewpoint=(0, 0, 1))
    with pytest.raises(ValueError, match="spacing"):
        arus_trajectory(roi, spacing=-0.0005)
    with pytest.raises(TypeError, match="roi"):
        arus_trajectory(pts)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="trajectory"):
        trajectory_transforms(np.zeros((3, 6)))


@pytest.mark.parametrize("target", ["arus_forearm_simple", "arus_forearm_realistic", 0])
def test_plan_from_scene(target):
    from rus_gym.anatomy import make_subject
    from rus_gym.anatomy.phantoms import phantom
    from rus_gym.world import build_scene

    s = phantom(target) if isinstance(target, str) else make_subject(target)
    sc = build_scene(s.heightmap, robot="panda", probe="linear", camera="eye_in_hand", keypoints=s.keypoints)
    traj, roi = plan_from_scene(sc, rng=np.random.default_rng(0), return_roi=True)
    np.testing.assert_allclose(np.linalg.norm(np.diff(traj[:, :3], axis=0), axis=1), 0.0005, atol=2e-6)
    pb = traj[:, :3] @ sc.T_body_world[:3, :3].T + sc.T_body_world[:3, 3]
    # on the skin to within the 8 mm mesh's chords, along the whole target
    assert np.abs(pb[:, 2] - sc.skin_height(pb[:, 0], pb[:, 1])).max() < 0.003
    assert np.linalg.norm(pb[-1] - pb[0]) > 0.18
    Tp = trajectory_transforms(traj)
    # the probe's z along the skin's inward normal (the true one, from the height map): the median within 2°;
    # single 2 mm cells of the height map crease by up to 45°, which an 8 mm cloud cannot follow
    _, normal = sc.skin_surface(pb[:, 0], pb[:, 1])
    z_body = Tp[:, :3, 2] @ sc.T_world_body[:3, :3]
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", z_body, -normal), -1.0, 1.0)))
    assert np.median(ang) < 2.0 and np.percentile(ang, 95) < 8.0
    assert np.all(z_body[:, 2] < -np.cos(np.radians(25.01)))  # cut where the surface tilts beyond 25°
    if isinstance(target, int):  # the left forearm, from the elbow to the wrist
        kp = s.keypoints
        # starting ELBOW_CLEARANCE (3 cm) distal of the elbow, ending near the wrist
        assert np.linalg.norm(pb[0, :2] - kp[7, :2]) < 0.045 and np.linalg.norm(pb[-1, :2] - kp[9, :2]) < 0.02
        assert np.linalg.norm(pb[0, :2] - kp[9, :2]) > np.linalg.norm(pb[-1, :2] - kp[9, :2]) + 0.15
        # along the forearm only, not drawn to the torso beside it: within 2 cm of the elbow–wrist line
        a = (kp[9, :2] - kp[7, :2]) / np.linalg.norm(kp[9, :2] - kp[7, :2])
        off = pb[:, :2] - kp[7, :2]
        assert np.abs(off[:, 0] * a[1] - off[:, 1] * a[0]).max() < 0.02
        assert np.all(s.label_at(pb - [0.0, 0.0, 0.004]) != 0)  # skin under every pose
    assert np.allclose(sc.q, sc.q_home)  # left at home


# --- CLI -----------------------------------------------------------------------------------------------


def test_cli_handeye_us_calib_and_plan(tmp_path, forearm_roi, capsys):
    import json

    from rus_gym.pipeline.cli import main

    v = simulate_handeye_views(10, pixel_noise=0.1, seed=4)
    T_mm = v.T_flange_camera.copy()
    T_mm[:3, 3] *= 1e3  # every translation of the file in --units
    np.savez(tmp_path / "views.npz", R_gripper2base=v.R_gripper2base, t_gripper2base=v.t_gripper2base * 1e3,
             R_target2cam=v.R_target2cam, t_target2cam=v.t_target2cam * 1e3, T_true=T_mm)
    assert main(["handeye", "--poses", str(tmp_path / "views.npz"), "--units", "mm",
                 "--out", str(tmp_path / "he.json")]) == 0
    doc = json.loads((tmp_path / "he.json").read_text())
    assert [r["method"] for r in doc["rows"]] == list(HAND_EYE_METHODS)
    assert all(r["translation_error_mm"] < 2.0 for r in doc["rows"])
    sf = simulate_sphere_frames(12, seed=1)
    np.savez(tmp_path / "frames.npz", frames=sf.frames, T_base_flange=sf.T_base_flange, pixel_mm=sf.pixel_mm)
    assert main(["us-calib", str(tmp_path / "frames.npz"), "--out", str(tmp_path / "us.json")]) == 0
    us = json.loads((tmp_path / "us.json").read_text())
    assert us["n_frames"] == 12 and us["rmse_mm"] < 1.0
    np.testing.assert_allclose(np.array(us["T_ee_image"])[:3, 3], sf.T_flange_image[:3, 3], atol=2e-3)
    rng = np.random.default_rng(1)
    pts, fid = _forearm_cloud(rng)
    np.save(tmp_path / "cloud.npy", pts)
    np.savetxt(tmp_path / "fid.csv", fid, delimiter=",")
    assert main(["arus-plan", "--cloud", str(tmp_path / "cloud.npy"), "--fiducials", str(tmp_path / "fid.csv"),
                 "--viewpoint", "0", "0", "1", "--out", str(tmp_path / "traj.npy")]) == 0
    traj = np.load(tmp_path / "traj.npy")
    assert traj.shape[1] == 7 and len(traj) > 400
    assert main(["arus-plan", "--cloud", str(tmp_path / "cloud.npy"), "--out", str(tmp_path / "traj.csv"),
                 "--viewpoint", "0", "0", "1", "--fiducials", str(tmp_path / "missing.csv")]) == 2
    assert "fiducials file" in capsys.readouterr().err


@pytest.mark.slow
def test_hand_eye_on_rendered_views():
    """The whole II-B chain on images of the scene's own camera (≈ 15 s): a chessboard on the simple phantom's
    top, corners found by OpenCV, the arm's forward kinematics. Measured at 12 views: Tsai, Park, Horaud and
    Daniilidis within 1° and 5 mm of the mount; Andreff's translation fails (≈ 175 mm)."""
    from rus_gym.anatomy.phantoms import phantom
    from rus_gym.pipeline.arus import render_handeye_views
    from rus_gym.world import build_scene

    s = phantom("arus_forearm_simple")
    sc = build_scene(s.heightmap, robot="panda", probe="linear", camera="eye_in_hand", respiration_amplitude=0.0)
    v = render_handeye_views(sc, 12, seed=0)
    assert v.reprojection_px < 1.5
    rows = {r.method: r for r in compare_hand_eye_methods(v.R_gripper2base, v.t_gripper2base, v.R_target2cam,
                                                           v.t_target2cam, v.T_flange_camera)}
    for m in ("tsai", "park", "horaud", "daniilidis"):
        assert rows[m].rotation_error_deg < 1.5 and rows[m].translation_error_mm < 8.0
    assert np.allclose(sc.q, sc.q_home)
