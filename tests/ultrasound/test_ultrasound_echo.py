"""Echocardiographic fidelity of the simulator (issue #14): grey ordering of cardiac tissues, depth-dependent
lateral resolution and anti-aliasing (speckle grain at depth), pleural A-lines, and sonographer's visibility."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.tissues import label
from rus_gym.anatomy.volume import LabelVolume
from rus_gym.ultrasound import Frame, ProbeGeometry, Simulator, linear_probe, phased_probe
from rus_gym.ultrasound import phantoms as ph


def _columns(names: list[str], width: float = 0.012, depth: float = 0.1, sp: float = 5e-4) -> LabelVolume:
    """Vertical slabs of ``names`` side by side (along x) under 1 cm of soft tissue, soft tissue around."""
    n = len(names)
    w = width * n + 0.02
    nx, ny, nz = int(w / sp) + 1, 21, int(depth / sp) + 1
    lab = np.full((nx, ny, nz), label("soft_tissue"), np.uint8)
    org = np.array([-w / 2, -ny * sp / 2, -depth])
    x = org[0] + np.arange(nx) * sp
    z = org[2] + np.arange(nz) * sp
    for i, nm in enumerate(names):
        x0 = -width * n / 2 + i * width
        m = (x >= x0) & (x < x0 + width)
        lab[np.ix_(m, np.ones(ny, bool), z < -0.01)] = label(nm)
    return LabelVolume(lab, np.full(3, sp), org)


def _layers(
    layers: list[tuple[str, float]], width: float = 0.4, depth: float = 0.2, sp: float = 5e-4
) -> LabelVolume:
    """Horizontal layers ``(tissue, top depth)`` from the surface down (each to the next one's top)."""
    nx, ny, nz = int(width / sp) + 1, 5, int(depth / sp) + 1
    lab = np.zeros((nx, ny, nz), np.uint8)
    org = np.array([-width / 2, -ny * sp / 2, -depth])
    z = org[2] + np.arange(nz) * sp
    for name, top in layers:
        lab[:, :, z <= -top] = label(name)
    return LabelVolume(lab, np.full(3, sp), org)


GREY_TISSUES = ["blood", "cartilage", "myocardium", "pericardium"]


def _grey_means() -> list[float]:
    """Mean grey of :data:`GREY_TISSUES` side by side on a 2.5 MHz phantom."""
    p = linear_probe(f0=2.5e6, depth=0.06, width=0.08, tgc=3.0, focus=0.03, aperture=0.02)
    sim = Simulator(_columns(GREY_TISSUES), p, seed=0)
    f = sim.render(ph.looking_down())
    return [float(f.bmode[(f.labels == label(nm)) & sim.fov].mean()) for nm in GREY_TISSUES]


def test_grey_ordering_blood_cartilage_myocardium_pericardium() -> None:
    names = GREY_TISSUES
    grey = _grey_means()
    assert grey[0] < grey[1] < grey[2] < grey[3], dict(zip(names, grey))
    assert grey[3] - grey[2] > 30 and grey[2] - grey[0] > 60  # distinct greys, not one


def _acov_fwhm(img: NDArray[np.uint8], mask: NDArray[np.bool_], axis: int) -> float:
    """Speckle size: FWHM (pixels) of the normalised autocovariance along ``axis`` (Wagner et al. 1983)."""
    x = img.astype(float)
    vals = []
    for lag in range(8):
        if axis == 1:
            a, b, m = x[:, : x.shape[1] - lag], x[:, lag:], mask[:, : x.shape[1] - lag] & mask[:, lag:]
        else:
            a, b, m = x[: x.shape[0] - lag], x[lag:], mask[: x.shape[0] - lag] & mask[lag:]
        a, b = a[m], b[m]
        vals.append(np.mean((a - a.mean()) * (b - b.mean())) / (a.std() * b.std()))
    v = np.array(vals)
    k = int(np.argmax(v < 0.5))
    return float(2 * (k - 1 + (v[k - 1] - 0.5) / (v[k - 1] - v[k])))


def _deep_speckle_ratio(p: ProbeGeometry) -> tuple[float, float]:
    """Lateral and axial speckle size (pixels) at 12–16 cm on soft tissue, over 6 elevation offsets."""
    sim = Simulator(ph.block("soft_tissue", width=0.4, depth=0.2, spacing=1e-3), p, seed=0)
    rows, cols = np.meshgrid(np.arange(p.out_size), np.arange(p.out_size), indexing="ij")
    x, z = p.pixel_to_probe(rows, cols)
    r = np.hypot(x, z)
    mask = sim.fov & (r > 0.12) & (r < 0.16)
    imgs = [sim.render(ph.looking_down(0.0, 1e-3 * k, 0.0)).bmode for k in range(6)]
    lat = float(np.mean([_acov_fwhm(i, mask, 1) for i in imgs]))
    ax = float(np.mean([_acov_fwhm(i, mask, 0) for i in imgs]))
    return lat, ax


def test_deep_speckle_is_not_striped_along_range_arcs() -> None:
    """The cardiac probe images in tissue harmonic mode: the harmonic's transmit beam (the fundamental's
    squared) times the dynamic receive beam at 2 f0 gives 2.1 mm at 14 cm (9–18 mm with one fixed focus), and
    the range anti-aliasing gives the 0.6 mm pulse a pixel's grain. At 12–16 cm the lateral speckle size
    measures ≈ 0.93 times the axial one (issue #14: ≤ 1.5). The fundamental's receive-only beam, λ·r/D =
    4.3 mm at 14 cm, measures 1.55 — the mode is what meets the bar."""
    p = phased_probe()
    assert p.harmonic and p.lateral_fwhm(0.14) < 2.5e-3
    lat, ax = _deep_speckle_ratio(p)
    assert lat / ax <= 1.5, (lat, ax)
    lat_f, ax_f = _deep_speckle_ratio(phased_probe(harmonic=False))
    assert 1.3 < lat_f / ax_f <= 1.6, (lat_f, ax_f)  # fundamental: no longer striped, but coarser laterally
    assert lat < lat_f


def _pleura_profile(d: float = 0.02) -> tuple[ProbeGeometry, Frame, NDArray[np.float64], int, list[int]]:
    """Cardiac probe over soft tissue on lung at ``d``: probe, frame, mean envelope by range, the brightest
    sample (the pleural line) and the local maxima near twice and three times its range (A-lines)."""
    p = phased_probe()
    sim = Simulator(_layers([("soft_tissue", 0.0), ("lung", d)]), p, seed=0, noise_db=-120.0)
    f = sim.render(ph.looking_down(), with_envelope=True)
    assert f.envelope is not None
    prof = f.envelope[40:-40].astype(float).mean(axis=0)
    s_p = int(np.argmax(prof))
    peaks = []
    for k in (2, 3):
        lo, hi = int(k * s_p - 4), int(k * s_p + 5)
        peaks.append(lo + int(np.argmax(prof[lo:hi])))
    return p, f, prof, s_p, peaks


def test_pleura_is_bright_with_a_lines_at_multiples_of_its_depth() -> None:
    d = 0.02
    p, f, prof, s_p, peaks = _pleura_profile(d)
    assert abs(p.ranges[s_p] - d) <= 2 * p.dr  # the pleural line is the brightest echo
    # A-lines: local maxima inside the lung at integer multiples of the pleura's depth, decaying.
    spacing = np.diff([s_p, *peaks])
    assert np.all(np.abs(spacing - (s_p + 0.5)) <= 2), (s_p, peaks)
    amp = [prof[s_p], *(prof[q] for q in peaks)]
    assert amp[0] > amp[1] > amp[2] > 0
    # Between the A-lines the lung returns nothing (below the speckle of the chest wall by far).
    wall = prof[int(0.3 * s_p) : int(0.8 * s_p)].mean()
    gap = prof[int(1.3 * s_p) : int(1.7 * s_p)].mean()
    assert gap < 1e-2 * wall
    # and the B-mode shows the pleural line brighter than anything in the chest wall
    b = f.beam[40:-40].astype(float).mean(axis=0)
    assert b[s_p - 1 : s_p + 2].max() > b[int(0.3 * s_p) : int(0.8 * s_p)].max() + 20


def test_visible_means_echo_above_noise_after_tgc_not_shadowed() -> None:
    p = phased_probe()
    # Heart-like tissue at 12 cm behind 12 cm of soft tissue: −68 dB of two-way loss in harmonic mode (down at
    # 2.5 MHz, back at 5), which TGC restores. Past 15 cm at the sector's edges its echo nears the receiver
    # noise (harmonic imaging penetrates less than the fundamental), so the test stops at 14.5 cm.
    sim = Simulator(_layers([("soft_tissue", 0.0), ("myocardium", 0.12)]), p, seed=0)
    f = sim.render(ph.looking_down())
    rows, cols = np.meshgrid(np.arange(p.out_size), np.arange(p.out_size), indexing="ij")
    x, z = p.pixel_to_probe(rows, cols)
    r = np.hypot(x, z)
    heart = sim.fov & (f.labels == label("myocardium")) & (r < 0.145)
    assert heart.sum() > 100 and f.visible[heart].all()
    assert f.bmode[heart].mean() > 60  # and it does show
    # The old criterion (two-way intensity ≥ −40 dB) called it shadowed.
    old = Simulator(_layers([("soft_tissue", 0.0), ("myocardium", 0.12)]), p, seed=0, visibility_db=-40.0)
    assert not old.render(ph.looking_down()).visible[heart].any()
    # Behind a 1 cm bone plate at 3 cm, or under the lung surface at 3 cm: not visible.
    for shadow in ("bone", "lung"):
        layers = [("soft_tissue", 0.0), (shadow, 0.03), ("soft_tissue", 0.04)]
        if shadow == "lung":
            layers = layers[:2]
        g = Simulator(_layers(layers), p, seed=0).render(ph.looking_down())
        behind = sim.fov & (r > 0.05) & (r < 0.15)
        above = sim.fov & (r > 0.01) & (r < 0.025)
        assert not g.visible[behind].any(), shadow
        assert g.visible[above].all(), shadow
    # An uncoupled probe sees nothing.
    u = sim.render(ph.looking_down(), coupling=np.zeros(p.n_lines))
    assert not u.visible.any()


if __name__ == "__main__":  # the figures the README quotes: python tests/ultrasound/test_ultrasound_echo.py
    print("grey", dict(zip(GREY_TISSUES, (round(g) for g in _grey_means()))))
    pp, _, _, sp_, pk = _pleura_profile()
    print(f"pleura at sample {sp_} ({pp.ranges[sp_] * 100:.2f} cm), A-lines at {pk}: spacing "
          f"{np.diff([sp_, *pk]).tolist()} samples for {sp_ + 0.5}")
    for harm in (True, False):
        q = phased_probe(harmonic=harm)
        fw = ", ".join(f"{q.lateral_fwhm(r) * 1e3:.1f}" for r in (0.08, 0.12, 0.14, 0.16))
        la, ax_ = _deep_speckle_ratio(q)
        print(f"{'harmonic' if harm else 'fundamental'}: lateral FWHM at 8/12/14/16 cm {fw} mm; speckle at "
              f"12-16 cm lateral {la:.2f} px, axial {ax_:.2f} px, ratio {la / ax_:.2f}")
