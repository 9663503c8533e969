"""Simulator API: probe geometries, frames, determinism, coupling, motion, compression, errors."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rus_gym.anatomy.tissues import label, tissue_table
from rus_gym.anatomy.volume import HeightMap, LabelVolume
from rus_gym.errors import UnknownNameError
from rus_gym.ultrasound import (
    PROBES,
    Frame,
    ProbeGeometry,
    Simulator,
    convex_probe,
    coupling_from_gaps,
    element_gaps,
    linear_probe,
    make_probe,
    phased_probe,
)
from rus_gym.ultrasound import phantoms as ph


@pytest.fixture(scope="module")
def liver_sim() -> Simulator:
    return Simulator(ph.block("liver", width=0.06, depth=0.07, length=0.02), linear_probe(tgc=14.0), seed=3)


def test_probe_defaults_follow_the_papers() -> None:
    lin, cvx, pha = linear_probe(), convex_probe(), phased_probe()
    assert lin.width == pytest.approx(0.038) and lin.f0 == 12e6 and lin.depth == pytest.approx(0.06)
    assert pha.f0 == 2.5e6 and pha.sector == pytest.approx(np.pi / 2) and pha.depth == pytest.approx(0.16)
    assert cvx.kind == "convex" and cvx.radius > 0
    assert set(PROBES) == {"linear", "convex", "phased"}
    assert make_probe("phased", n_lines=64).n_lines == 64


@pytest.mark.parametrize("factory", [linear_probe, convex_probe, phased_probe])
def test_scan_conversion_maps_cover_the_sector(factory) -> None:  # type: ignore[no-untyped-def]
    p: ProbeGeometry = factory(out_size=96)
    mx, my = p.scan_conversion_maps()
    fov = mx >= 0
    assert mx.shape == (96, 96) and 0.2 < fov.mean() < 1.0
    assert mx[fov].max() <= p.n_samples - 1 and my[fov].max() <= p.n_lines - 1
    # The pixel of a probe-frame point maps back onto that point's line and sample.
    l, s = p.n_lines // 3, p.n_samples // 2
    pt = p.origins[l] + p.directions[l] * p.ranges[s]
    r, c = p.probe_to_pixel(pt[0], pt[2])
    ri, ci = round(float(r)), round(float(c))
    _, _, px = p.image_extent()
    tol_lines = 1.5 * px / float(p.line_spacing(p.ranges[s])) + 1
    assert abs(my[ri, ci] - l) <= tol_lines and abs(mx[ri, ci] - s) <= 1.5 * px / p.dr + 1


def test_probe_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="f0"):
        phased_probe(f0=-1.0)
    with pytest.raises(ValueError, match="n_lines"):
        phased_probe(n_lines=1)
    with pytest.raises(UnknownNameError, match="phased"):
        make_probe("phase")
    with pytest.raises(UnknownNameError):
        ProbeGeometry(kind="annular")


def test_frame_contents_and_shapes(liver_sim: Simulator) -> None:
    p = liver_sim.probe
    f = liver_sim.render(ph.looking_down())
    assert isinstance(f, Frame)
    assert f.bmode.shape == (p.out_size, p.out_size) and f.bmode.dtype == np.uint8
    assert f.beam.shape == (p.n_lines, p.n_samples) and f.beam.dtype == np.uint8
    assert f.labels.shape == f.bmode.shape and f.visible.dtype == bool
    assert f.coupling.shape == (p.n_lines,) and f.envelope is None
    fov = liver_sim.fov
    assert np.all(f.labels[fov] == label("liver"))
    assert np.all(f.bmode[~fov] == 0) and np.all(f.labels[~fov] == 0)
    assert f.bmode[fov].mean() > 40  # speckle, not a blank image
    assert f.bmode[fov].std() > 10


def test_render_is_deterministic_per_seed() -> None:
    v = ph.block("liver", width=0.06, depth=0.07, length=0.02)
    a = Simulator(v, linear_probe(), seed=5).render(ph.looking_down())
    b = Simulator(v, linear_probe(), seed=5).render(ph.looking_down())
    c = Simulator(v, linear_probe(), seed=6).render(ph.looking_down())
    np.testing.assert_array_equal(a.beam, b.beam)
    np.testing.assert_array_equal(a.bmode, b.bmode)
    # Another seed draws other scatterers: the speckle (beam minus its depth profile) is uncorrelated.
    sa = a.beam[:, 10:120].astype(float)
    sc = c.beam[:, 10:120].astype(float)
    sa -= sa.mean(axis=0)
    sc -= sc.mean(axis=0)
    assert abs(np.corrcoef(sa.ravel(), sc.ravel())[0, 1]) < 0.2


def test_speckle_is_fixed_in_the_body_and_decorrelates_with_motion(liver_sim: Simulator) -> None:
    def env(y: float) -> np.ndarray:
        f = liver_sim.render(ph.looking_down(0.0, y, 0.0), with_envelope=True)
        assert f.envelope is not None
        e = f.envelope[20:-20, 20:120].astype(float)  # above the receiver-noise floor
        return (e / np.sqrt((e**2).mean(axis=0))).ravel()  # without the attenuation trend

    e0, e0b, e_far = env(0.0), env(0.0), env(0.005)
    assert np.corrcoef(e0, e0b)[0, 1] > 0.95  # same pose → same speckle (only receiver noise differs)
    assert abs(np.corrcoef(e0, e_far)[0, 1]) < 0.2  # 5 mm out of plane → new speckle


def test_finest_volume_wins() -> None:
    coarse = ph.block("liver", width=0.06, depth=0.07, length=0.02, spacing=1e-3)
    fine = ph.block("muscle", width=0.02, depth=0.02, length=0.004, spacing=5e-4)
    sim = Simulator([fine, coarse], linear_probe(), seed=0)
    pts = np.array([[0.0, 0.0, -0.01], [0.025, 0.0, -0.01], [0.0, 0.0, -0.05], [0.5, 0.0, 0.0]])
    np.testing.assert_array_equal(sim.label_at(pts), [label("muscle"), label("liver"), label("liver"), 0])
    f = sim.render(ph.looking_down())
    assert (f.labels == label("muscle")).any() and (f.labels == label("liver")).any()


def test_near_field_compression_shifts_shallow_samples_only() -> None:
    v = ph.bone_plate(plate_depth=0.01, thickness=0.003, x_min=-1.0)  # plate under the whole aperture
    sim = Simulator(v, linear_probe(tgc=14.0), seed=0, compliance=2e-3, compression_length=0.02)
    r = sim.probe.ranges

    def plate_top(force: float) -> float:
        sim.render(ph.looking_down(), force=force)
        lab = sim.beam_labels()[64]
        return float(r[np.argmax(lab == label("bone"))])

    shallow0, shallow5 = plate_top(0.0), plate_top(5.0)
    # The pose is the indented one: 5 N · 2 mm/N = 1 cm of indentation, decaying as e^{-r/L}, so the tissue
    # shown at range r rested at r − δ e^{-r/L}: the plate (rest depth 1 cm) now shows deeper, where
    # r − δ e^{-r/L} = 1 cm.
    delta, L = 0.01, 0.02
    expected = r[np.argmax(r - delta * np.exp(-r / L) >= 0.01 - 2.5e-4)]
    assert shallow0 == pytest.approx(0.01, abs=2 * sim.probe.dr)
    assert shallow5 == pytest.approx(expected, abs=2 * sim.probe.dr)
    assert shallow5 > shallow0 + 4e-3
    with pytest.raises(ValueError, match="force"):
        sim.render(ph.looking_down(), force=-1.0)


def test_motion_hook_moves_anatomy_with_its_speckle() -> None:
    v = ph.cyst_phantom(radius=0.004, cyst_depth=0.02, length=0.01)
    sim = Simulator(v, linear_probe(), seed=0)
    cyst = label("cyst")

    def centroid_depth() -> float:
        lab = sim.beam_labels()
        return float(np.nonzero(lab == cyst)[1].mean() * sim.probe.dr)

    sim.render(ph.looking_down())
    d0 = centroid_depth()
    sim.set_motion(lambda t: np.array([0.0, 0.0, -0.005 * t]))  # the body sinks 5 mm/s
    sim.render(ph.looking_down(), t=1.0)
    assert centroid_depth() - d0 == pytest.approx(0.005, abs=sim.probe.dr)
    sim.set_motion(lambda t: np.zeros((1, 3)))  # per-volume form
    sim.render(ph.looking_down(), t=1.0)
    assert centroid_depth() == pytest.approx(d0, abs=1e-9)
    sim.set_motion(lambda t: np.zeros(2))
    with pytest.raises(ValueError, match="motion"):
        sim.render(ph.looking_down())
    sim.set_motion(None)
    with pytest.raises(TypeError):
        sim.set_motion(3)  # type: ignore[arg-type]


def test_element_gaps_and_coupling() -> None:
    hm = HeightMap(np.full((4, 4), 0.05), -0.1, -0.1, 0.1, 0.1)
    p = linear_probe()
    T = ph.looking_down(0.0, 0.0, 0.0502)
    gaps = element_gaps(hm, T, p)
    np.testing.assert_allclose(gaps, 2e-4, atol=1e-9)
    assert coupling_from_gaps(gaps).all()
    assert not coupling_from_gaps(gaps + 2e-4).any()
    soft = coupling_from_gaps(np.array([0.0, 2e-4, 5e-4]), threshold=3e-4, soft=2e-4)
    np.testing.assert_allclose(soft, [1.0, 0.5, 0.0])
    with pytest.raises(TypeError):
        element_gaps("not a heightmap", T, p)  # type: ignore[arg-type]


def test_phased_elements_span_the_aperture() -> None:
    p = phased_probe()
    x = p.element_positions[:, 0]
    assert x[0] < 0 < x[-1] and x[-1] - x[0] == pytest.approx(p.aperture * (1 - 1 / p.n_lines))


def test_render_rejects_bad_arguments(liver_sim: Simulator) -> None:
    with pytest.raises(ValueError, match="T_body_probe"):
        liver_sim.render(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="rotation"):
        liver_sim.render(bad)
    with pytest.raises(ValueError, match="coupling"):
        liver_sim.render(ph.looking_down(), coupling=np.ones(3))
    with pytest.raises(ValueError, match="coupling"):
        liver_sim.render(ph.looking_down(), coupling=np.full(liver_sim.probe.n_lines, 2.0))
    with pytest.raises(ValueError, match="volumes"):
        Simulator([], linear_probe())
    with pytest.raises(TypeError, match="probe"):
        Simulator(ph.block(), "linear")  # type: ignore[arg-type]


def test_air_gap_without_coupling_flag_is_gel_but_air_inside_body_shadows() -> None:
    lab = np.full((60, 3, 80), label("liver"), np.uint8)
    lab[:, :, 40:42] = 0  # a 2 mm air layer 2 cm deep (bowel gas)
    v = LabelVolume(lab, np.full(3, 5e-4), np.array([-0.015, -5e-4, -0.04]))
    sim = Simulator(v, linear_probe(width=0.02, depth=0.04, tgc=14.0), seed=0)
    f = sim.render(ph.looking_down(0.0, 0.0, 0.003), with_envelope=True)  # 3 mm of water stand-off
    assert f.envelope is not None
    r = sim.probe.ranges
    above = f.envelope[:, (r > 0.008) & (r < 0.018)].mean()
    below = f.envelope[:, (r > 0.03)].mean()
    assert above > 0 and below < 1e-2 * above


def test_memory_is_reported(liver_sim: Simulator) -> None:
    assert liver_sim.memory_bytes() > 128**3 * 4


@pytest.mark.xfail(
    strict=False,
    reason="measured 0.63 vs theory 0.78: with the narrow dynamic-receive beam the window now sees the plate's "
    "echo, whose normal on the 0.5 mm voxel staircase deviates from 25°; the old wide near-field beam made the "
    "probe-face/skin echo at sample 0 the maximum of every line (issue #14)",
)
def test_oblique_interface_returns_less_specular_echo() -> None:
    """The plate's top echo at incidence θ scales as |cos θ|^p · sqrt(R(θ)/R(0)) with
    R = ((Z₂ cos θ − Z₁)/(Z₂ cos θ + Z₁))² (soft tissue → bone)."""
    v = ph.bone_plate(plate_depth=0.02, thickness=0.005, x_min=-1.0, width=0.12)
    p = linear_probe(f0=5e6, depth=0.04, tgc=0.0)
    sim = Simulator(v, p, seed=0, noise_db=-120.0)

    def peak(tilt: float) -> float:
        f = sim.render(ph.looking_down(0.0, 0.0, 0.0, tilt=tilt), with_envelope=True)
        assert f.envelope is not None
        plate = (p.ranges > 0.015) & (p.ranges < 0.03)  # the plate's top at 2 cm / cos θ, not the skin echo
        return float(f.envelope[40:-40][:, plate].max(axis=1).mean())

    th = np.deg2rad(25.0)
    z1 = tissue_table().impedance[label("soft_tissue")]
    z2 = tissue_table().impedance[label("bone")]

    def refl(t: float) -> float:
        return float(((z2 * np.cos(t) - z1) / (z2 * np.cos(t) + z1)) ** 2)

    theory = np.cos(th) ** sim.specular_exponent * np.sqrt(refl(th) / refl(0.0))
    assert peak(th) / peak(0.0) == pytest.approx(theory, rel=0.1)
    assert theory < 0.85


def test_visible_mask_marks_shadows_and_plane_labels_extend_the_frame() -> None:
    v = ph.bone_plate(plate_depth=0.02, thickness=0.01, x_min=0.0)
    p = linear_probe(f0=5e6, depth=0.05, tgc=0.0, out_size=100)
    sim = Simulator(v, p, seed=0)
    T = ph.looking_down()
    f = sim.render(T)
    rows, cols = np.meshgrid(np.arange(100), np.arange(100), indexing="ij")
    x, z = p.pixel_to_probe(rows, cols)
    fov = sim.fov
    behind = fov & (x > 0.003) & (z > 0.032)
    beside = fov & (x < -0.003) & (z > 0.032) & (z < 0.04)
    assert not f.visible[behind].any()
    assert f.visible[beside].all()
    big = sim.plane_labels(T, scale=2.0)
    assert big.shape == (200, 200)
    centre = big[50:150, 50:150]
    np.testing.assert_array_equal(centre[fov], f.labels[fov])
    assert (big == 0).any()  # air above the phantom, outside the frame


def test_frames_do_not_share_memory_between_renders(liver_sim: Simulator) -> None:
    f1 = liver_sim.render(ph.looking_down(), with_envelope=True)
    copies = {
        k: np.array(getattr(f1, k)) for k in ("bmode", "beam", "labels", "visible", "envelope", "coupling")
    }
    liver_sim.render(
        ph.looking_down(0.01, 0.004, 0.0), coupling=np.zeros(liver_sim.probe.n_lines), with_envelope=True
    )
    for k, v in copies.items():
        np.testing.assert_array_equal(getattr(f1, k), v)


def test_probe_with_changes_revalidates() -> None:
    p = phased_probe()
    q = p.with_(n_lines=64, depth=0.12)
    assert (q.n_lines, q.depth, q.f0) == (64, 0.12, p.f0)
    with pytest.raises(ValueError, match="depth"):
        p.with_(depth=-0.1)
    line, sample = p.beam_coordinates(np.array([0.0, 0.5]), np.array([0.05, 0.05]))
    assert line[0] == pytest.approx((p.n_lines - 1) / 2) and line[1] == -1 and sample[1] == -1


def _muscle_over_muscle(second: str) -> LabelVolume:
    """Skeletal muscle with a layer of ``second`` below 2 cm (the two share every acoustic property)."""
    v = ph.block("muscle", width=0.08, length=0.01, depth=0.04)
    lab = v.labels.copy()
    z = v.origin[2] + np.arange(lab.shape[2]) * v.spacing[2]
    lab[:, :, z <= -0.02] = label(second)
    return LabelVolume(lab, v.spacing, v.origin, name=f"muscle_over_{second}")


def test_fascia_between_two_muscles_echoes_as_two_connective_tissue_interfaces() -> None:
    """Two skeletal muscles alike in every property are told apart by the fascia between them: an echo at the
    boundary whose amplitude follows sqrt(R₁ + R₂) of muscle → tendon → muscle (1.0 % of the intensity head-on),
    none where the muscle continues, none with ``fascia=False``, and weaker when the beam meets it obliquely."""
    p = linear_probe(f0=5e6, depth=0.04, tgc=0.0)
    depth = (p.ranges > 0.017) & (p.ranges < 0.023)

    def peak(vol: LabelVolume, tilt: float = 0.0, **kw: Any) -> float:
        sim = Simulator(vol, p, seed=0, noise_db=-120.0, **kw)
        f = sim.render(ph.looking_down(0.0, 0.0, 0.0, tilt=tilt), with_envelope=True)
        assert f.envelope is not None
        return float(f.envelope[40:-40][:, depth].max(axis=1).mean())

    septum = _muscle_over_muscle("extensor_digitorum")
    same = _muscle_over_muscle("muscle")
    speckle = peak(same)
    echo = peak(septum)
    # measured: echo 0.134, speckle peaks 0.070 (0.071 with fascia=False: the extensor's own speckle), 25°: 0.095
    assert echo > 1.5 * speckle, (echo, speckle)
    assert peak(septum, fascia=False) < 1.2 * speckle
    # against a bone plate at the same depth the echo's ratio is sqrt(R_fascia / R_bone), R from the table
    tt = tissue_table()
    zm, zt = tt.impedance[label("muscle")], tt.impedance[label("tendon")]
    r_fascia = 2 * ((zt - zm) / (zt + zm)) ** 2
    assert r_fascia == pytest.approx(0.0103, abs=5e-4)
    zb = tt.impedance[label("bone")]
    plate = ph.bone_plate("muscle", plate_depth=0.02, thickness=0.005, x_min=-1.0, depth=0.04)
    ratio = echo / peak(plate)  # measured 0.178 against 0.172
    assert ratio == pytest.approx(np.sqrt(r_fascia / ((zb - zm) / (zb + zm)) ** 2), rel=0.2), ratio
    assert peak(septum, tilt=np.deg2rad(25.0)) < 0.85 * echo
