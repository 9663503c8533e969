"""Fidelity tests of the B-mode simulator against theory (issue 4)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rus_gym.anatomy.tissues import TissueTable, label, tissue_table
from rus_gym.anatomy.volume import HeightMap, LabelVolume
from rus_gym.geometry import roty, transform
from rus_gym.ultrasound import (
    Simulator,
    coupling_from_gaps,
    element_gaps,
    linear_probe,
    phased_probe,
)
from rus_gym.ultrasound import phantoms as ph
from rus_gym.ultrasound.metrics import ObservationRegion, invalid_sides


def _fully_developed_table() -> TissueTable:
    """The shared table with liver's scatterers made dense and of constant amplitude (μ0 = 0, σ = 0):
    every texel scatters, the condition of fully developed speckle."""
    tt = tissue_table()
    rows = [
        dataclasses.replace(t, scatter_mu0=0.0, scatter_sigma=0.0) if t.name == "liver" else t
        for t in tt.tissues.values()
    ]
    return TissueTable(rows)


def test_fully_developed_speckle_is_rayleigh() -> None:
    v = ph.block("liver", width=0.06, depth=0.05, length=0.02)
    p = linear_probe(f0=5e6, depth=0.04, tgc=0.0)
    sim = Simulator(v, p, tissues=_fully_developed_table(), seed=1, noise_db=-120.0)
    env = []
    for k in range(4):
        f = sim.render(ph.looking_down(0.0, -0.006 + 0.003 * k, 0.0), with_envelope=True)
        assert f.envelope is not None
        env.append(f.envelope[20:-20, 60:200].astype(float))
    e = np.concatenate(env)
    e = e / np.sqrt((e**2).mean(axis=0))  # remove the attenuation trend, range by range
    # Rayleigh: mean/std = sqrt(π/2) / sqrt(2 − π/2) = 1.913.
    assert abs(e.mean() / e.std() - 1.91) <= 0.15


@pytest.mark.parametrize("harmonic", [False, True])
def test_mean_intensity_follows_two_way_attenuation(harmonic: bool) -> None:
    """Fundamental: ``10^(−2 α f0 d / 10)``; harmonic imaging, down at f0 and back at 2 f0:
    ``10^(−3 α f0 d / 10)``."""
    v = ph.block("liver", width=0.06, depth=0.08, length=0.04)
    p = linear_probe(f0=3e6, depth=0.06, tgc=0.0, focus=0.03, harmonic=harmonic)
    sim = Simulator(v, p, seed=2, noise_db=-120.0)
    inten = np.zeros(p.n_samples)
    for k in range(24):
        f = sim.render(ph.looking_down(0.0, -0.012 + 0.001 * k, 0.0), with_envelope=True)
        assert f.envelope is not None
        inten += (f.envelope[10:-10].astype(float) ** 2).mean(axis=0)
    alpha = tissue_table().by_name["liver"].attenuation_db_cm_mhz
    theory = 10.0 ** (-(3 if harmonic else 2) * alpha * 3.0 * p.ranges * 100 / 10)  # 10^(−(f_tx + f_rx) α d / 10)
    bins = np.arange(8, 248, 30)
    ratio = np.array([inten[b : b + 30].mean() / theory[b : b + 30].mean() for b in bins])
    ratio /= ratio.mean()
    # The intensity falls by 2·0.7·3·5.8 ≈ 24 dB (harmonic 37 dB) over these bins; each within 5% of theory.
    assert np.all(np.abs(ratio - 1.0) <= 0.05), ratio


def test_harmonic_beam_is_the_product_of_the_squared_transmit_beam_and_the_2f0_receive_beam() -> None:
    h, f = phased_probe(), phased_probe(harmonic=False)
    assert h.harmonic and h.receive_f0 == 2 * h.f0 and h.tgc == pytest.approx(4.5) and f.tgc == pytest.approx(3.0)
    r = np.array([0.02, 0.06, 0.08, 0.12, 0.16])
    w0 = h.wavelength * h.f_number
    z_r = np.pi * w0**2 / (h.wavelength * 4 * np.log(2))
    w_tx = w0 * np.sqrt(1 + ((r - h.focus) / z_r) ** 2)
    w_rx = h.wavelength / 2 * np.maximum(2.0, r / h.aperture)
    np.testing.assert_allclose(h.lateral_fwhm(r), (w_rx**-2 + 2 * w_tx**-2) ** -0.5, rtol=1e-12)
    assert np.all(h.lateral_fwhm(r) < 0.6 * f.lateral_fwhm(r))
    assert h.lateral_fwhm(0.08) == pytest.approx((2 / w0**2 + 1 / (h.wavelength * 2.0) ** 2) ** -0.5)
    with pytest.raises(ValueError, match="dynamic_receive"):
        phased_probe(dynamic_receive=False)
    with pytest.raises(TypeError, match="harmonic"):
        phased_probe(harmonic="yes")


def test_bone_plate_casts_shadow() -> None:
    v = ph.bone_plate(plate_depth=0.02, thickness=0.01, x_min=0.0)
    p = linear_probe(f0=5e6, depth=0.05, tgc=0.0)
    sim = Simulator(v, p, seed=0, noise_db=-120.0)
    f = sim.render(ph.looking_down(), with_envelope=True)
    assert f.envelope is not None
    e = f.envelope.astype(float)
    x, r = p.line_positions, p.ranges
    deep = (r > 0.034) & (r < 0.048)
    under = e[x > 0.004][:, deep].mean()
    free = e[x < -0.004][:, deep].mean()
    assert under <= 0.05 * free
    # The plate's top is a bright specular interface.
    top = (r > 0.019) & (r < 0.021)
    assert e[x > 0.004][:, top].mean() > 3 * e[x < -0.004][:, top].mean()


def test_lifted_half_aperture_is_dark() -> None:
    """Tilt a linear probe in its plane on a flat skin: elements lifted > 0.3 mm lose coupling."""
    hm = HeightMap(np.zeros((5, 5)), -0.1, -0.1, 0.05, 0.05)
    p = linear_probe(tgc=14.0)
    tilt = np.deg2rad(4.0)  # the +x half of a 38 mm face rises up to 1.3 mm
    T = ph.looking_down(0.0, 0.0, 0.0) @ transform(roty(-tilt))
    gaps = element_gaps(hm, T, p)
    c = coupling_from_gaps(gaps)
    assert gaps.max() > 1e-3 and gaps.min() < 0
    lifted = c == 0
    expected = int(np.sum(np.abs(p.line_positions) * np.sin(tilt) > 3e-4) / 2)  # the rising half only
    assert abs(int(lifted.sum()) - expected) <= 1
    assert lifted[0] != lifted[-1]  # one end of the array, not scattered lines
    v = ph.block("liver", width=0.06, depth=0.07)
    sim = Simulator(v, p, seed=0, noise_db=-120.0)
    f = sim.render(T, coupling=c, with_envelope=True)
    assert f.envelope is not None
    e = f.envelope.astype(float)
    assert e[lifted].mean() <= 0.05 * e[~lifted].mean()
    assert f.beam[lifted].mean() <= 0.05 * f.beam[~lifted].mean()
    np.testing.assert_array_equal(f.coupling, c)


def _point_target_frame() -> tuple[np.ndarray, object, float]:
    """A one-sample, one-line reflector at 2 cm in water, imaged by a 5 MHz linear probe focused on it."""
    p = linear_probe(f0=5e6, depth=0.03, n_samples=1024, n_lines=256, focus=0.02, aperture=0.01, tgc=0.0)
    pos = p.line_positions
    sp = np.array([pos[1] - pos[0], 1e-3, p.dr])
    nz = int(0.03 / p.dr) + 2
    lab = np.full((64, 3, nz), label("water"), np.uint8)
    org = np.array([pos[128] - 32 * sp[0], -sp[1], -(nz - 1) * p.dr])
    kz = round((-p.ranges[680] - org[2]) / p.dr)
    lab[32, 1, kz] = label("bone")
    sim = Simulator(LabelVolume(lab, sp, org), p, seed=0, noise_db=-120.0)
    f = sim.render(ph.looking_down(), with_envelope=True)
    assert f.envelope is not None
    return f.envelope.astype(float), p, float(sp[0])


def _fwhm(prof: np.ndarray, i: int) -> float:
    h = prof[i] / 2
    a, b = i, i
    while prof[a] > h:
        a -= 1
    while prof[b] > h:
        b += 1
    left = a + (h - prof[a]) / (prof[a + 1] - prof[a])
    right = b - 1 + (prof[b - 1] - h) / (prof[b - 1] - prof[b])
    return right - left


def test_point_target_fwhm_matches_theory() -> None:
    e, p, pitch = _point_target_frame()
    line, samp = np.unravel_index(np.argmax(e), e.shape)
    assert abs(line - 128) <= 1 and abs(samp - 680) <= 2
    axial = _fwhm(e[line], samp) * p.dr  # type: ignore[attr-defined]
    lateral = _fwhm(e[:, samp], line) * pitch
    axial_theory = p.pulse_cycles * p.wavelength / 2  # type: ignore[attr-defined]
    lateral_theory = p.wavelength * p.f_number  # type: ignore[attr-defined]
    assert abs(axial / axial_theory - 1) <= 0.25
    assert abs(lateral / lateral_theory - 1) <= 0.25


def test_lateral_resolution_degrades_away_from_focus() -> None:
    p = linear_probe(f0=5e6, focus=0.01, aperture=0.01)
    assert p.lateral_fwhm(0.03) > 2 * p.lateral_fwhm(0.01)
    assert p.lateral_fwhm(0.01) == pytest.approx(p.wavelength * p.f_number)


def test_rib_entering_sector_darkens_that_side() -> None:
    """Tang's ISC premise: tilting the phased probe so a rib enters the sector darkens the sub-regions on
    the rib's side of Ω (000_53a12383734bd41e.txt, Fig. 8)."""
    v = ph.rib_phantom(rib_x=0.03, rib_depth=0.015)
    p = phased_probe(tgc=3.0)
    sim = Simulator(v, p, seed=0)
    omega = ObservationRegion.for_probe(p, r_min=0.03, r_max=0.12, m=24, margin=np.deg2rad(2))

    def dark_sides(tilt_deg: float) -> tuple[int, int]:
        f = sim.render(ph.looking_down(0.0, 0.0, 0.0, tilt=np.deg2rad(tilt_deg)))
        mu, mu0 = omega.means(f.bmode)
        return invalid_sides(mu, 0.6 * mu0)

    assert dark_sides(0.0) == (0, 0)  # rib outside the sector
    a, b = dark_sides(25.0)  # beam turned towards +x: the rib enters on the +x (right, high-θ) side
    assert a == 0 and b >= 3
    assert dark_sides(-25.0) == (0, 0)  # turned the other way: the rib stays out
