"""Huang II-A to II-D: Kinect deprojection, the calibration chain, the R > G > B range, the single-sweep rule
on both branches, the drawn line, triangle normals and sweep poses."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import matrix_from_uvw, rotation_about
from rus_gym.pipeline.huang import (
    KINECT_F,
    TABLE_I,
    drawn_line,
    kinect_deproject,
    kinect_to_robot,
    skin_mask,
    sweep_line,
    sweep_poses,
    tip_in_robot,
    triangle_normal,
)


def test_kinect_deprojection_is_equation_1():
    depth = np.zeros((480, 640))
    depth[240, 320] = 0.8
    depth[100, 500] = 1.2
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[100, 500] = (200, 120, 60)
    pts, col, px = kinect_deproject(depth, rgb)
    assert px.tolist() == [[500, 100], [320, 240]]
    np.testing.assert_allclose(pts[1], [0.0, 0.0, 0.8])
    np.testing.assert_allclose(pts[0], [(500 - 320) * 1.2 / KINECT_F, (100 - 240) * 1.2 / KINECT_F, 1.2])
    assert col[0].tolist() == [200, 120, 60]
    with pytest.raises(DegenerateInputError, match="no valid pixel"):
        kinect_deproject(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="rgb must have shape"):
        kinect_deproject(depth, rgb[:10])


def test_calibration_chain_equations_5_and_6():
    p = np.array([[0.1, -0.2, 0.9]])
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    np.testing.assert_allclose(kinect_to_robot(p, T, (2.0, 1.0, -1.0)), [[1.2, 1.8, 2.1]])
    # Table I's chain maps a point 0.9 m in front of the Kinect to about 0.9 m below it in the robot frame
    # (r_z < 0 flips the depth axis), near the robot's origin in x-y
    q = kinect_to_robot(np.array([[0.0, 0.0, 0.9]]))[0]
    assert q[2] == pytest.approx(-0.90194 - 0.9 * 0.9929 * np.cos(0.0113), abs=2e-3)
    R = matrix_from_uvw(0.3, -0.2, 0.1)
    np.testing.assert_allclose(tip_in_robot([1, 2, 3], R, [0, 0, 0.1]), np.array([1, 2, 3]) + R[:, 2] * 0.1)
    R_K = TABLE_I.T_R_K()[:3, :3]
    assert TABLE_I.T_G_B().shape == (4, 4) and np.allclose(R_K @ R_K.T, np.eye(3))


def test_skin_mask_red_green_blue_rule():
    rgb = np.array([[[200, 150, 100], [100, 150, 200]], [[200, 100, 150], [150, 150, 100]]], np.uint8)
    assert skin_mask(rgb).tolist() == [[True, False], [False, False]]
    depth = np.array([[0.0, 1.0], [1.0, 1.0]])
    assert not skin_mask(rgb, depth).any()


def _range(h, w, y0, y1, x0, x1):
    m = np.zeros((h, w), bool)
    m[y0:y1, x0:x1] = True
    return m


def test_sweep_rule_midline_branch():
    """L (y extent) below 2w: the path runs along x on the range's midline, shortened at both ends."""
    m = _range(100, 200, 20, 60, 30, 170)  # L = 40 px, w = 25 px -> L < 2w
    line = sweep_line(m, probe_width_px=25)
    assert line.rule == "midline" and line.row == 40 and line.length_px == 40
    assert line.pixels[0, 0] == 30 + 13 and line.pixels[-1, 0] == 169 - 13  # 12.5 px cut, whole pixels kept
    assert (line.pixels[:, 1] == 40).all() and (np.diff(line.pixels[:, 0]) == 1).all()


def test_sweep_rule_alpha_branch_and_its_bounds():
    m = _range(200, 200, 20, 120, 30, 170)  # L = 100 px, w = 20 px -> L >= 2w
    line = sweep_line(m, probe_width_px=20, alpha=0.3, shorten_px=0)
    assert line.rule == "alpha" and line.row == 50  # the row holding 20 + 0.3 * 100
    assert line.pixels[0, 0] == 30 and line.pixels[-1, 0] == 169
    for bad in (0.2, 0.8, 0.1):  # alpha must lie in (w/L, (L-w)/L) = (0.2, 0.8)
        with pytest.raises(ValueError, match=r"alpha=.* is out of range"):
            sweep_line(m, probe_width_px=20, alpha=bad)
    with pytest.raises(DegenerateInputError, match="empty"):
        sweep_line(np.zeros((10, 10), bool), 3)
    with pytest.raises(DegenerateInputError, match="nothing is left"):
        sweep_line(_range(50, 50, 10, 20, 10, 14), probe_width_px=10)


def test_drawn_line_pixels():
    line = drawn_line((2, 3), (12, 8))
    assert line.rule == "drawn" and line.pixels[0].tolist() == [2, 3] and line.pixels[-1].tolist() == [12, 8]
    assert len(line.pixels) == 11 and (np.diff(line.pixels[:, 0]) == 1).all()
    with pytest.raises(DegenerateInputError, match="no length"):
        drawn_line((1, 1), (1, 1))


def _tilted_plane(normal, n=4000, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.05, 0.05, (n, 2))
    nx, ny, nz = normal
    z = -(nx * xy[:, 0] + ny * xy[:, 1]) / nz
    return np.c_[xy, z]


def test_triangle_normal_on_a_tilted_plane():
    n_true = np.array([0.2, -0.3, 1.0])
    n_true /= np.linalg.norm(n_true)
    cloud = _tilted_plane(n_true)
    n = triangle_normal(cloud, [0.0, 0.0, 0.0], radius=0.008)
    np.testing.assert_allclose(n, n_true, atol=1e-9)
    with pytest.raises(DegenerateInputError, match="only 0 cloud points"):
        triangle_normal(cloud, [1.0, 1.0, 1.0], radius=0.001)


def test_sweep_poses_put_the_beam_into_the_skin_and_the_array_across_the_sweep():
    n_true = rotation_about([1.0, 0.0, 0.0], 0.3) @ np.array([0.0, 0.0, 1.0])
    cloud = _tilted_plane(n_true, n=8000)
    xs = np.linspace(-0.03, 0.03, 7)
    path = np.c_[xs, np.zeros(7), np.zeros(7)]  # along robot x, on the plane (it contains the x axis)
    poses = sweep_poses(path, cloud, radius=0.008)
    for T, n in zip(poses.T_ref_probe, poses.normals):
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(R[:, 2], -n_true, atol=1e-9)  # V_p: the beam into the tissue
        np.testing.assert_allclose(n, n_true, atol=1e-9)
        assert abs(R[:, 0] @ np.array([1.0, 0.0, 0.0])) < 1e-9  # V_e across the sweep direction
        np.testing.assert_allclose(matrix_from_uvw(*poses.uvw[0]), poses.T_ref_probe[0][:3, :3], atol=1e-9)
    with pytest.raises(DegenerateInputError, match="coincide"):
        sweep_poses(np.zeros((3, 3)), cloud)


def test_sonix_frame_resampling_keeps_a_linear_image_and_marks_no_data():
    from rus_gym.pipeline.huang import SONIX_FRAME, SONIX_SPACING, sonix_resample

    # a source image linear in probe x and z: grey = 1000·x + 2000·z (x, z in m), 0.25 mm pixels
    px, x0, z0 = 0.00025, -0.02, 0.0
    rows, cols = np.mgrid[0:170, 0:160]
    x, z = x0 + (cols + 0.5) * px, z0 + (rows + 0.5) * px
    src = (1000 * x + 2000 * z)[None].astype(np.float32)
    valid = np.ones(src.shape[1:], bool)
    valid[:, :4] = False  # the first columns without data
    out = sonix_resample(src, x0, z0, px, valid)
    assert out.shape == (1, SONIX_FRAME[1], SONIX_FRAME[0])
    v, u = np.mgrid[0:SONIX_FRAME[1], 0:SONIX_FRAME[0]]
    xs, zs = (u - 0.5 * (SONIX_FRAME[0] - 1)) * SONIX_SPACING[0], (v + 0.5) * SONIX_SPACING[1]
    ok = ~np.isnan(out[0])
    np.testing.assert_allclose(out[0][ok], (1000 * xs + 2000 * zs)[ok], atol=1e-3)
    # no data outside the source (the Sonix field is 59 mm wide, the source 40 mm) and next to invalid pixels
    assert np.isnan(out[0][np.abs(xs) > 0.0201]).all()
    assert np.isnan(out[0][(xs < x0 + 4 * px) & (zs < 0.04)]).all()
    assert ok[(np.abs(xs) < 0.015) & (zs > 0.001) & (zs < 0.04)].all()
    with pytest.raises(ValueError, match="pixel"):
        sonix_resample(src, x0, z0, 0.0)
