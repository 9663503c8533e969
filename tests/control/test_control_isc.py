import numpy as np
import pytest

from rus_gym.control import (
    MU0_GATE,
    ImageSteeringController,
    ObservationRegion,
    default_region,
    invalid_edge_counts,
    steered_pose6,
    steered_transform,
    steering_angle,
)
from rus_gym.errors import UnknownNameError
from rus_gym.geometry import transform_from_pose6


def _sector_frame(w: ObservationRegion, bright_from: float, bright_to: float, level=0.6):
    rows, cols = w.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    th = np.arctan2(cc - w.center[1], rr - w.center[0])
    return np.where((th >= bright_from) & (th <= bright_to), level, 0.02)


def test_region_means_equal_pixel_means():
    w = default_region((128, 128), m=24)
    rng = np.random.default_rng(1)
    img = rng.random((128, 128))
    mu, mu0 = w.means(img)
    rr, cc = np.mgrid[0:128, 0:128]
    r = np.hypot(cc - w.center[1], rr - w.center[0])
    th = np.arctan2(cc - w.center[1], rr - w.center[0])
    j = 5
    lo = w.theta_min + j * w.alpha
    sel = (r >= w.r_min) & (r <= w.r_max) & (th >= lo) & (th < lo + w.alpha)
    assert mu[j] == pytest.approx(img[sel].mean())
    _, mu08 = w.means((img * 255).astype(np.uint8))
    assert mu08 == pytest.approx(mu0, abs=3e-3)


def test_edge_counts():
    mu = np.array([0.0, 0.0, 0.5, 0.0, 0.6, 0.7, 0.0])
    assert invalid_edge_counts(mu, 0.3) == (2, 1)  # the dark interior region is not counted
    assert invalid_edge_counts(np.zeros(4), 0.1) == (4, 4)


def test_phi_is_offset_of_bright_region():
    w = default_region((128, 128), m=24, half_angle=np.deg2rad(36))
    isc = ImageSteeringController(w)
    # bright region from -12° to +36°: centre at +12°
    res = isc(_sector_frame(w, np.deg2rad(-12), np.deg2rad(36.1)))
    assert res.active
    assert res.a == 8 and res.b == 0
    assert np.rad2deg(res.phi) == pytest.approx(12.0)
    assert res.phi == pytest.approx(steering_angle(8, 0, w.alpha))
    res2 = isc(_sector_frame(w, np.deg2rad(-36.1), np.deg2rad(12)))
    assert res2.phi == pytest.approx(-res.phi)
    res3 = isc(_sector_frame(w, np.deg2rad(-24), np.deg2rad(24)))
    assert res3.phi == pytest.approx(0.0)


def test_side_rules_differ_on_dark_interior():
    w = default_region((128, 128), m=24, half_angle=np.deg2rad(36))
    img = _sector_frame(w, np.deg2rad(-12), np.deg2rad(36.1))
    rows, cols = w.shape
    rr, cc = np.mgrid[0:rows, 0:cols]
    th = np.arctan2(cc - w.center[1], rr - w.center[0])
    img[(th > np.deg2rad(18)) & (th < np.deg2rad(27))] = 0.02  # a dark chamber on the right
    edge = ImageSteeringController(w)(img)
    half = ImageSteeringController(w, side_rule="half_counts")(img)
    assert edge.b == 0 and half.b == 3
    assert edge.phi > half.phi
    with pytest.raises(UnknownNameError):
        ImageSteeringController(w, side_rule="centre")


def test_gain_scales_phi():
    w = default_region((96, 96), m=12)
    img = _sector_frame(w, 0.0, 1.0)
    p1 = ImageSteeringController(w, gain=1.0)(img).phi
    p2 = ImageSteeringController(w, gain=0.5)(img).phi
    assert p1 != 0 and p2 == pytest.approx(0.5 * p1)


def test_mu0_gate():
    w = default_region((128, 128))
    img = _sector_frame(w, np.deg2rad(-10), np.deg2rad(40), level=0.2)
    res = ImageSteeringController(w)(img)
    assert res.mu0 <= MU0_GATE and not res.active and res.phi == 0.0
    res = ImageSteeringController(w)(img * 4)
    assert res.active and res.phi > 0


def test_bad_arguments():
    with pytest.raises(ValueError, match="half_angle"):
        default_region((64, 64), half_angle=-1.0)
    with pytest.raises(ValueError, match="gain"):
        ImageSteeringController(default_region((64, 64)), gain=float("nan"))
    with pytest.raises(TypeError, match="region"):
        ImageSteeringController("omega")  # type: ignore[arg-type]


def test_steering_rotates_about_image_normal():
    T = transform_from_pose6([0.1, 0.2, 0.3, 0.4, -0.3, 1.0])
    Ts = steered_transform(T, 0.2)
    np.testing.assert_allclose(Ts[:3, 1], T[:3, 1], atol=1e-12)  # y (image-plane normal) unchanged
    np.testing.assert_allclose(Ts[:3, 3], T[:3, 3])
    assert Ts[:3, 2] @ T[:3, 0] == pytest.approx(np.sin(0.2))  # beam turns towards +x for positive phi
    p = np.array([0.1, 0.2, 0.3, 0.4, -0.3, 1.0])
    Tp = transform_from_pose6(steered_pose6(p, 0.2))
    np.testing.assert_allclose(Tp[:3, 0], T[:3, 0], atol=1e-12)  # Eq. 16: about the own X axis
