import numpy as np
import pytest
from geomdl import operations  # noqa: F401  (geomdl is the paper's library; imported to check it is present)

from rus_gym.errors import DegenerateInputError
from rus_gym.pipeline import (
    equal_arc_points,
    fit_errors,
    fit_nurbs_path,
    path_slices,
    roi_corners,
    roi_mask,
)

KP_CAM = np.array([[0.18, 0.25, 0.6], [-0.18, 0.25, 0.6], [0.13, -0.3, 0.6], [-0.13, -0.3, 0.6]])
# In this camera frame the head is +y and A (left shoulder) is +x


def test_roi_ratios_theta_zero():
    g = roi_corners(KP_CAM, 0.0)
    l = 0.36
    e = np.array([0.0, 0.25])
    assert np.linalg.norm(g[0] - e) == pytest.approx(0.4 * l)
    assert np.linalg.norm(g[2] - g[0]) == pytest.approx(0.25 * l)
    assert np.linalg.norm(g[1] - g[0]) == pytest.approx(0.3 * l)
    assert g[0][0] == pytest.approx(0.0)  # G1 on the midline
    assert g[2][1] < g[0][1]  # G3 towards the hips
    assert g[1][0] > 0  # towards the left shoulder A
    np.testing.assert_allclose(g[3], g[1] + g[2] - g[0])


def test_roi_theta_keeps_width():
    th = np.deg2rad(20)
    g = roi_corners(KP_CAM, th)
    u = np.array([1.0, 0.0])
    d = g[1] - g[0]
    assert np.arccos(d @ u / np.linalg.norm(d)) == pytest.approx(th)
    assert (g[1] - g[0])[0] == pytest.approx(0.3 * 0.36)  # distance between G1G3 and G2G4
    assert (g[1] - g[0])[1] < 0  # positive theta turns towards the hips
    with pytest.raises(ValueError, match="theta"):
        roi_corners(KP_CAM, 2.0)


def test_roi_mask():
    g = roi_corners(KP_CAM, 0.0)
    centre = g.mean(axis=0)
    pts = np.array([[*centre, 0.6], [*(g[0] - [0.01, 0.0]), 0.6], [*(g[3] + [0.0, -0.01]), 0.6]])
    np.testing.assert_array_equal(roi_mask(pts, g), [True, False, False])


def _arc_points(rng, n=400, noise=0.0):
    x = np.sort(rng.uniform(0.0, 0.12, n))
    y = rng.uniform(-0.0004, 0.0004, n)
    z = 0.6 - 0.05 * np.sin(x / 0.12 * np.pi) + rng.normal(0, noise, n)
    return np.column_stack([x, y, z])


def test_nurbs_fit_matches_smooth_curve_and_geomdl():
    rng = np.random.default_rng(0)
    p = _arc_points(rng)
    curve = fit_nurbs_path(p, direction=[1.0, 0.0])
    assert curve.control_points.shape == (20, 3) and np.all(curve.weights == 1)
    err = fit_errors(p, curve)
    assert err.max < 0.0006 and err.rmse < 0.0003  # only the ±0.4 mm slice width remains
    gd = curve.to_geomdl()
    ts = np.linspace(0, 1, 7)
    ours = curve.evaluate(ts)
    theirs = np.array([gd.evaluate_single(float(t)) for t in ts])
    np.testing.assert_allclose(ours, theirs, atol=1e-12)
    # the fitted curve approaches the true profile
    z_true = 0.6 - 0.05 * np.sin(ours[:, 0] / 0.12 * np.pi)
    np.testing.assert_allclose(ours[:, 2], z_true, atol=2e-4)


def test_fit_errors_noise_level():
    rng = np.random.default_rng(1)
    p = _arc_points(rng, n=2000, noise=0.001)
    e = fit_errors(p, fit_nurbs_path(p))
    assert 0.0008 < e.rmse < 0.0013  # ~ the noise σ
    assert e.mse == pytest.approx(e.rmse**2)


def test_nurbs_needs_points():
    with pytest.raises(DegenerateInputError, match="n_control_points"):
        fit_nurbs_path(np.random.default_rng(0).random((10, 3)))


def test_slices_spacing_and_boustrophedon():
    g = roi_corners(KP_CAM, 0.0)  # 108 mm (lateral) × 90 mm
    rng = np.random.default_rng(2)
    xy = rng.uniform(g.min(0) - 0.01, g.max(0) + 0.01, (200_000, 2))
    pts = np.column_stack([xy, np.full(len(xy), 0.6)])
    s = path_slices(pts, g, probe_width=0.02, overlap=0.0008)
    n = int(np.ceil(0.09 / 0.0192)) + 1
    assert len(s) == n
    offs = [sl.points[:, 1].mean() for sl in s]
    gaps = -np.diff(offs)
    assert np.all(gaps <= 0.0192 + 1e-3) and np.allclose(gaps, gaps[0], atol=1e-3)
    for k, sl in enumerate(s):
        assert np.ptp(sl.points[:, 1]) <= 0.0008 + 1e-12
        along = sl.points[:, 0]
        assert np.all(np.diff(along) >= 0) if k % 2 == 0 else np.all(np.diff(along) <= 0)
        assert along.min() >= g[0, 0] - 1e-9 and along.max() <= g[1, 0] + 1e-9
    assert len(path_slices(pts, g, n_paths=8)) == 8
    with pytest.raises(ValueError, match="overlap"):
        path_slices(pts, g, probe_width=0.01, overlap=0.02)


def test_equal_arc_points():
    rng = np.random.default_rng(0)
    curve = fit_nurbs_path(_arc_points(rng), direction=[1.0, 0.0])
    pts, tan = equal_arc_points(curve, 0.005)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    np.testing.assert_allclose(seg[:-1], 0.005, rtol=0.01)  # chords of 5 mm arcs on a gentle curve
    assert seg[-1] <= 0.005 + 1e-6
    np.testing.assert_allclose(np.linalg.norm(tan, axis=1), 1.0)
    rev = curve.reversed()
    np.testing.assert_allclose(rev.evaluate([0.0, 0.3]), curve.evaluate([1.0, 0.7]), atol=1e-12)


def test_slices_widen_on_grid_aligned_cloud():
    g = roi_corners(KP_CAM, 0.0)
    # a pixel-grid cloud with 1.5 mm rows: a 0.8 mm slice can fall between two rows
    xs = np.arange(g[0, 0] - 0.01, g[1, 0] + 0.01, 0.0015)
    ys = np.arange(g[2, 1] - 0.01, g[0, 1] + 0.01, 0.0015) + 0.0007
    xx, yy = np.meshgrid(xs, ys)
    pts = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, 0.6)])
    plain = path_slices(pts, g, n_paths=8)
    widened = path_slices(pts, g, n_paths=8, min_points=40)
    assert min(len(s.points) for s in plain) < 40
    assert all(len(s.points) >= 40 for s in widened)
    assert all(s.half_width == pytest.approx(0.0004) for s, p in zip(widened, plain) if len(p.points) >= 40)
    assert max(s.half_width for s in widened) <= (0.25 * 0.36 / 7) / 2 + 1e-12
