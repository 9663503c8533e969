"""Image metrics: Tang's observation region (Eq. 14/15), SNR/CNR, visibility, centring, confidence."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.errors import DegenerateInputError
from rus_gym.ultrasound import phased_probe
from rus_gym.ultrasound.metrics import (
    ObservationRegion,
    cnr,
    confidence_map,
    invalid_sides,
    quality_score,
    snr_db,
    target_centring_angle,
    target_visibility,
)


def _polar_image(n: int = 128) -> tuple[np.ndarray, tuple[float, float]]:
    """Grey value = angle-dependent ramp around the apex at the top centre."""
    center = (0.0, n / 2 - 0.5)
    rr, cc = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    th = np.arctan2(cc - center[1], rr - center[0])
    return np.clip((th + np.pi / 2) / np.pi, 0, 1), center


def test_subregion_means_follow_eq14() -> None:
    img, center = _polar_image()
    om = ObservationRegion((128, 128), center, 20, 100, -np.pi / 4, np.pi / 4, m=24)
    mu, mu0 = om.means(img)
    assert mu.shape == (24,)
    # On an image that is a linear function of θ, μ_j equals the value at the sub-region's central angle.
    np.testing.assert_allclose(mu, (om.centres + np.pi / 2) / np.pi, atol=0.01)
    assert mu0 == pytest.approx(0.5, abs=0.01)
    assert om.alpha == pytest.approx(np.pi / 2 / 24)
    masks = om.masks()
    assert masks.shape == (24, 128, 128) and not np.any(masks.sum(axis=0) > 1)
    # uint8 images are normalised to [0, 1]
    mu8, _ = om.means((img * 255).astype(np.uint8))
    np.testing.assert_allclose(mu8, mu, atol=0.01)


def test_subregion_means_brute_force_check() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (64, 80)).astype(np.uint8)
    om = ObservationRegion((64, 80), (2.0, 40.0), 10, 50, -0.7, 0.9, m=8)
    mu, mu0 = om.means(img)
    rr, cc = np.meshgrid(np.arange(64), np.arange(80), indexing="ij")
    r = np.hypot(rr - 2.0, cc - 40.0)
    th = np.arctan2(cc - 40.0, rr - 2.0)
    for j in range(8):
        lo, hi = -0.7 + j * 0.2, -0.7 + (j + 1) * 0.2
        sel = (r >= 10) & (r <= 50) & (th >= lo) & (th < hi)
        assert mu[j] == pytest.approx(img[sel].mean() / 255, rel=1e-9)
    assert mu0 == pytest.approx(img[om.index.reshape(64, 80) >= 0].mean() / 255)


def test_observation_region_for_probe_and_errors() -> None:
    p = phased_probe()
    om = ObservationRegion.for_probe(p, 0.03, 0.12, m=24)
    assert om.theta_max == pytest.approx(np.pi / 4) and om.center == p.apex_px
    with pytest.raises(ValueError, match="r_min"):
        ObservationRegion((64, 64), (0, 32), 30, 10, -0.5, 0.5)
    with pytest.raises(DegenerateInputError):
        ObservationRegion((64, 64), (0, 32), 10, 11, -0.5, 0.5, m=200)
    with pytest.raises(ValueError, match="shape"):
        om.means(np.zeros((10, 10)))


def test_invalid_sides_counts_each_half() -> None:
    mu = np.array([0.1, 0.1, 0.5, 0.5, 0.5, 0.5, 0.5, 0.1])
    assert invalid_sides(mu, 0.3) == (2, 1)
    assert invalid_sides(np.array([0.1, 0.5, 0.1]), 0.3) == (1, 1)  # the middle one is on neither side
    with pytest.raises(ValueError, match="mu"):
        invalid_sides(np.array([0.1]), 0.3)


def test_snr_and_cnr_on_known_regions() -> None:
    rng = np.random.default_rng(1)
    img = np.zeros((100, 100))
    img[:, :50] = rng.normal(0.8, 0.1, (100, 50))
    img[:, 50:] = rng.normal(0.2, 0.1, (100, 50))
    t = np.zeros((100, 100), bool)
    t[:, :50] = True
    assert snr_db(img, t) == pytest.approx(20 * np.log10(8.0), abs=0.3)
    assert cnr(img, t, ~t) == pytest.approx(0.6 / np.hypot(0.1, 0.1), rel=0.05)
    with pytest.raises(DegenerateInputError):
        cnr(img, np.zeros_like(t), t)
    with pytest.raises(ValueError, match="target_mask"):
        snr_db(img, t[:10])


def test_target_visibility_and_centring() -> None:
    labels = np.zeros((50, 50), np.uint8)
    labels[20:30, 30:40] = 7
    vis = np.ones((50, 50), bool)
    vis[:, 35:] = False  # right half of the target shadowed
    assert target_visibility(labels, vis, 7) == pytest.approx(0.5)
    section = np.zeros((100, 100), np.uint8)
    section[10:30, 10:30] = 7  # the whole cross-section: 400 px, of which 50 visible
    assert target_visibility(labels, vis, 7, section_labels=section) == pytest.approx(50 / 400)
    assert target_visibility(labels, vis, 9) == 0.0
    ang = target_centring_angle(labels, 7, (0.0, 24.5))
    assert ang == pytest.approx(np.arctan2(34.5 - 24.5, 24.5), abs=1e-9)
    assert np.isnan(target_centring_angle(labels, 9, (0.0, 24.5)))


def test_confidence_and_quality_react_to_coupling_and_shadows() -> None:
    rng = np.random.default_rng(2)
    beam = rng.integers(80, 160, (64, 128)).astype(np.uint8)
    q_full = quality_score(beam)
    half = beam.copy()
    half[32:] = 0  # lifted half
    q_half = quality_score(half)
    assert q_half == pytest.approx(q_full / 2, rel=0.1)
    shadow = beam.copy()
    shadow[:, 20] = 255  # a bright reflector, then nothing
    shadow[:, 21:] = 0
    c = confidence_map(shadow)
    assert c[:, 10].mean() > c[:, 60].mean()
    assert quality_score(shadow) < 0.3 * q_full
    c2 = confidence_map(beam, coupling=np.r_[np.ones(32), np.zeros(32)])
    assert np.all(c2[32:] == 0) and np.all(c2[:32] > 0)
    assert np.all((c >= 0) & (c <= 1))


def test_observation_region_for_linear_and_convex_probes() -> None:
    from rus_gym.ultrasound import convex_probe, linear_probe

    lin = linear_probe(out_size=96)
    om = ObservationRegion.for_probe(lin, 0.01, 0.05, m=8)
    assert om.theta_max == pytest.approx(np.arctan2(lin.width / 2, 0.05))
    cvx = convex_probe(out_size=96)
    om2 = ObservationRegion.for_probe(cvx, 0.02, 0.12, m=12, margin=np.deg2rad(1.0))
    assert om2.theta_max == pytest.approx(cvx.sector / 2 - np.deg2rad(1.0))
    # Ω lies inside the imaged field of view.
    assert np.all(cvx.fov_mask().ravel()[om2.index >= 0])
    with pytest.raises(ValueError, match="margin"):
        ObservationRegion.for_probe(cvx, 0.02, 0.12, margin=1.0)
