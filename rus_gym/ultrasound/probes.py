"""Probe geometries: linear, convex (curvilinear) and phased-array sector transducers.

Probe frame (``shared/DESIGN.md``): origin at the centre of the probe face, ``z`` along the beam (into the
body), ``x`` along the array, ``y`` the elevation direction (normal to the image plane). Each scanline ``l``
starts at ``origin[l]`` on the face and runs along the unit vector ``direction[l]`` in the x–z plane; sample
``s`` lies at range ``r_s = (s + 0.5) * dr`` from the line origin, ``dr = depth / n_samples``.

The three factory defaults follow the papers:

* :func:`linear_probe` — a 38 mm array as the L9-4/38 of Huang et al. (001_42faa4cbf2bf5233.txt), operated at
  12 MHz with 6 cm depth as in ARUS (003_5c615332ef8e7054.txt).
* :func:`convex_probe` — MORUSS's curved probe (002_0b90136ebd219552.txt, Cephasonics CPC12835R5P: read as
  128 elements, 3.5 MHz, 50 mm radius of curvature); 60° field of view, 15 cm depth.
* :func:`phased_probe` — the cardiac sector window of Tang et al. (000_53a12383734bd41e.txt): 2.5 MHz,
  90° sector, 16 cm depth, 20 mm aperture (64 elements × 0.3 mm).

Resolution model used by the simulator (and its tests): the transmitted pulse is a Gaussian-modulated cosine
whose envelope has a full width at half maximum of ``pulse_cycles / f0`` seconds, so the pulse-echo axial FWHM
is ``pulse_cycles * λ / 2``; the lateral pulse-echo FWHM is ``λ · F#(r)``. Scanners focus the receive beam
dynamically (the delays follow the echo's range) and grow the receive aperture with range so that the receive
F-number ``F#_rx = r / D(r)`` stays constant until the full aperture ``D`` is open (Szabo, *Diagnostic
Ultrasound Imaging*, 2nd ed. 2014, §7.4 "dynamic focusing and aperture growth"); beyond that depth
``F#(r) = r / D``. So the lateral FWHM is ``λ · max(F#_rx, r / D)``: constant in the near field, growing
linearly with range once the aperture is full (see :meth:`lateral_fwhm`). ``dynamic_receive=False`` keeps the
single fixed focus (a Gaussian beam of waist ``λ · focus / aperture``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import UnknownNameError, check_bool, check_choice, check_range

__all__ = ["PROBES", "ProbeGeometry", "convex_probe", "linear_probe", "make_probe", "phased_probe"]

FloatArray = NDArray[np.float64]

KINDS: Final = ("linear", "convex", "phased")
SPEED_OF_SOUND: Final = 1540.0
"""Beamforming speed of sound of the scanner (m/s); ranges are converted to time with it, as scanners do."""


@dataclass(frozen=True)
class ProbeGeometry:
    """A transducer and its imaging settings. All lengths in metres, frequencies in Hz, gains in dB.

    Attributes:
        kind: ``"linear"``, ``"convex"`` or ``"phased"``.
        n_lines: scanlines per frame.
        n_samples: range samples per scanline.
        f0: centre frequency (Hz).
        depth: imaging depth along each scanline, from the face (m).
        width: array length along x (m). For ``linear`` the scanlines span it; for ``phased`` it is the
            aperture; for ``convex`` it is the chord of the curved face.
        sector: full angular field of view (rad) of ``convex`` and ``phased`` probes (unused for ``linear``).
        radius: radius of curvature of a ``convex`` face (m).
        aperture: active (sub-)aperture used to focus one scanline (m); ``F# = focus / aperture``.
        focus: transmit/receive focal range (m).
        pulse_cycles: number of carrier cycles inside the FWHM of the Gaussian pulse envelope.
        gain: overall receive gain (dB).
        tgc: time-gain compensation slope (dB per cm of range, applied to the envelope); 0 switches TGC off.
        dynamic_range_db: displayed dynamic range of the log compression (dB).
        out_size: side of the square scan-converted image (pixels).
        element_pitch: element spacing (m), used for the per-element coupling of :func:`element_gaps`.
        specular_gain: amplitude ratio of a coherent specular echo to one diffuse scatterer (see simulator).
        dynamic_receive: dynamic receive focusing with aperture growth (default) instead of one fixed focus.
        rx_f_number: receive F-number held constant with range until the full ``aperture`` is open; ``None``
            uses ``focus / aperture`` (the full aperture is then reached at the focus).
        harmonic: tissue harmonic imaging — transmit at ``f0``, receive the second harmonic ``2 f0`` that the
            tissue's nonlinearity generates along the beam (see :meth:`lateral_fwhm` and the simulator's
            attenuation); the fundamental (``False``) receives at ``f0``.
    """

    kind: str
    n_lines: int = 128
    n_samples: int = 256
    f0: float = 2.5e6
    depth: float = 0.16
    width: float = 0.02
    sector: float = np.pi / 2
    radius: float = 0.0
    aperture: float = 0.02
    focus: float = 0.08
    pulse_cycles: float = 2.0
    gain: float = 0.0
    tgc: float = 0.0
    dynamic_range_db: float = 50.0
    out_size: int = 128
    element_pitch: float = 3e-4
    specular_gain: float = 12.0
    dynamic_receive: bool = True
    rx_f_number: float | None = None
    harmonic: bool = False
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        check_choice("kind", self.kind, KINDS)
        for arg, lo, hi in (("n_lines", 2, 4096), ("n_samples", 8, 16384), ("out_size", 8, 4096)):
            v = getattr(self, arg)
            if int(v) != v:
                raise ValueError(f"{arg}={v!r} must be an integer in [{lo}, {hi}]")
            check_range(arg, v, lo, hi)
        check_range("f0", self.f0, 1e5, 1e8, "Hz")
        check_range("depth", self.depth, 1e-3, 1.0, "m")
        check_range("width", self.width, 1e-4, 0.5, "m")
        check_range("aperture", self.aperture, 1e-4, 0.5, "m")
        check_range("focus", self.focus, 1e-4, 1.0, "m")
        check_range("pulse_cycles", self.pulse_cycles, 0.5, 50.0, "cycles")
        check_range("gain", self.gain, -120.0, 120.0, "dB")
        check_range("tgc", self.tgc, -20.0, 50.0, "dB/cm")
        check_range("dynamic_range_db", self.dynamic_range_db, 1.0, 200.0, "dB")
        check_range("element_pitch", self.element_pitch, 1e-6, 0.05, "m")
        check_range("specular_gain", self.specular_gain, 0.0, 1e4)
        check_bool("harmonic", self.harmonic)
        if self.harmonic and not self.dynamic_receive:
            raise ValueError("harmonic=True needs dynamic_receive=True (the harmonic beam is modelled with "
                             "dynamic receive focusing only)")
        if self.rx_f_number is not None:
            check_range("rx_f_number", self.rx_f_number, 0.1, 100.0)
        if self.kind != "linear":
            check_range("sector", self.sector, 1e-3, np.pi * 0.999, "rad")
        if self.kind == "convex":
            check_range("radius", self.radius, 1e-3, 1.0, "m")

    # --- derived quantities ------------------------------------------------------------------------

    @property
    def wavelength(self) -> float:
        """λ = c / f0 at the beamforming speed of sound (m)."""
        return SPEED_OF_SOUND / self.f0

    @property
    def receive_f0(self) -> float:
        """Centre frequency of the received echo (Hz): ``2 f0`` in harmonic imaging, else ``f0``."""
        return 2.0 * self.f0 if self.harmonic else self.f0

    @property
    def receive_wavelength(self) -> float:
        """λ of the received echo, ``c / receive_f0`` (m)."""
        return SPEED_OF_SOUND / self.receive_f0

    @property
    def dr(self) -> float:
        """Range step between samples (m)."""
        return self.depth / self.n_samples

    @property
    def ranges(self) -> FloatArray:
        """Range of each sample from its line origin (m), ``(n_samples,)``."""
        return np.asarray((np.arange(self.n_samples) + 0.5) * self.dr, dtype=np.float64)

    @property
    def angles(self) -> FloatArray:
        """Steering angle of each scanline from the probe z axis (rad), positive towards +x."""
        if self.kind == "linear":
            return np.zeros(self.n_lines)
        half = self.sector / 2
        return np.linspace(-half, half, self.n_lines)

    @property
    def line_positions(self) -> FloatArray:
        """x of each scanline's origin on the face (m)."""
        return self.origins[:, 0]

    @property
    def origins(self) -> FloatArray:
        """Scanline origins on the probe face in the probe frame, ``(n_lines, 3)``."""
        o = np.zeros((self.n_lines, 3))
        if self.kind == "linear":
            half = self.width / 2 * (1 - 1 / self.n_lines)
            o[:, 0] = np.linspace(-half, half, self.n_lines)
        elif self.kind == "convex":
            a = self.angles
            o[:, 0] = self.radius * np.sin(a)
            o[:, 2] = self.radius * (np.cos(a) - 1.0)
        return o

    @property
    def directions(self) -> FloatArray:
        """Unit beam direction of each scanline in the probe frame, ``(n_lines, 3)``."""
        a = self.angles
        return np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], axis=1)

    @property
    def element_positions(self) -> FloatArray:
        """Probe-frame face point that couples each scanline to the skin, ``(n_lines, 3)``.

        Linear and convex: the line origin. Phased: every line uses the whole aperture; we assign line ``l``
        the face point at the same fractional position across the aperture, so that lifting one edge of the
        probe darkens that side of the sector — the artefact Tang et al.'s image servo control steers away
        from (000_53a12383734bd41e.txt, Fig. 8A).
        """
        if self.kind != "phased":
            return self.origins
        half = self.aperture / 2 * (1 - 1 / self.n_lines)
        o = np.zeros((self.n_lines, 3))
        o[:, 0] = np.linspace(-half, half, self.n_lines)
        return o

    @property
    def f_number(self) -> float:
        """F# = focus / aperture."""
        return self.focus / self.aperture

    @property
    def axial_fwhm(self) -> float:
        """Theoretical pulse-echo axial FWHM of the envelope: ``pulse_cycles · λ / 2`` (m)."""
        return self.pulse_cycles * self.wavelength / 2

    @property
    def receive_f_number(self) -> float:
        """The receive F-number held constant with range by aperture growth (``rx_f_number`` or F#)."""
        return self.f_number if self.rx_f_number is None else float(self.rx_f_number)

    def lateral_fwhm(self, r: FloatArray | float) -> FloatArray:
        """Pulse-echo lateral FWHM of the beam at range ``r`` (m).

        Dynamic receive (default): ``w(r) = λ · max(F#_rx, r / aperture)`` — the receive aperture grows as
        ``r / F#_rx`` until it spans the full ``aperture``, then the F-number grows with range (Szabo 2014,
        §7.4). At the focus with ``rx_f_number=None`` this is ``λ · F#``, the same as the fixed focus.

        Fixed focus (``dynamic_receive=False``): ``w(r) = w0 · sqrt(1 + ((r − focus) / z_R)²)`` with
        ``w0 = λ · F#`` at the focus (the issue's theory) and the Rayleigh range of a Gaussian beam of that
        waist, ``z_R = π w0² / (λ · 4 ln 2)``
        (FWHM ↔ 1/e² radius conversion); far from the focus this tends to the geometric cone
        ``≈ D |r − f| / f``.

        Harmonic imaging (``harmonic=True``, dynamic receive): the second harmonic is generated in
        proportion to the square of the transmitted pressure, so its transmit beam is the fundamental's
        Gaussian beam squared — ``√2`` narrower, ``w_tx(r) / √2`` with ``w_tx`` the fixed-focus width above —
        and it is received at ``2 f0``, ``w_rx(r) = (λ/2) · max(F#_rx, r / aperture)``. The pulse-echo
        amplitude PSF is their product, a Gaussian of FWHM ``(1/w_rx² + 2/w_tx²)^(−1/2)`` (Szabo, *Diagnostic
        Ultrasound Imaging*, 2nd ed. 2014, the chapter on nonlinear acoustics and imaging: the narrower
        harmonic beam and its lower side lobes are why adult echocardiography images in harmonic mode by
        default). The fundamental's dynamic-receive width keeps
        the receive term alone, as the three linear and convex envs were built and trained on; the transmit
        term would narrow it by ≤ 5 % at 12–16 cm on the cardiac probe.
        """
        ra = np.asarray(r, dtype=np.float64)
        if self.dynamic_receive:
            w_rx = self.receive_wavelength * np.maximum(self.receive_f_number, ra / self.aperture)
            if not self.harmonic:
                return np.asarray(w_rx)
            w_tx = self._fixed_focus_fwhm(ra)
            return np.asarray(1.0 / np.sqrt(1.0 / w_rx**2 + 2.0 / w_tx**2))
        return self._fixed_focus_fwhm(ra)

    def _fixed_focus_fwhm(self, ra: FloatArray) -> FloatArray:
        """FWHM of the fixed-focus Gaussian beam at ``f0`` (m); see :meth:`lateral_fwhm`."""
        w0 = self.wavelength * self.f_number
        z_r = np.pi * w0**2 / (self.wavelength * 4 * np.log(2))
        return np.asarray(w0 * np.sqrt(1.0 + ((ra - self.focus) / z_r) ** 2))

    def line_spacing(self, r: FloatArray | float) -> FloatArray:
        """Distance between neighbouring scanlines at range ``r`` (m)."""
        ra = np.asarray(r, dtype=np.float64)
        if self.kind == "linear":
            return np.full_like(ra, self.width / self.n_lines)
        dth = self.sector / (self.n_lines - 1)
        if self.kind == "phased":
            return np.asarray(np.maximum(ra, 1e-6) * dth)
        return np.asarray((self.radius + ra) * dth)

    # --- scan conversion ---------------------------------------------------------------------------

    def image_extent(self) -> tuple[float, float, float]:
        """``(x_left, z_top, pixel)``: x of the left edge, z of the top edge and pixel size (m, probe frame).

        The square image covers the field of view with square pixels, centred on the probe axis.
        """
        o, d = self.origins, self.directions
        ends = o + d * self.depth
        pts = np.concatenate([o, ends])
        if self.kind != "linear":
            # The deepest point of a sector is on the axis, not at its corners.
            c = np.array([0.0, 0.0, -self.radius]) if self.kind == "convex" else np.zeros(3)
            pts = np.concatenate([pts, [c + np.array([0.0, 0.0, self.radius + self.depth])]])
        x_half = float(np.max(np.abs(pts[:, 0])))
        z_top = float(min(0.0, pts[:, 2].min()))
        height = float(pts[:, 2].max()) - z_top
        pixel = max(2 * x_half, height) / self.out_size
        return -pixel * self.out_size / 2, z_top, pixel

    def pixel_to_probe(self, rows: FloatArray, cols: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Probe-frame ``(x, z)`` (m) of pixel centres ``(row, col)`` of the scan-converted image."""
        x0, z0, px = self.image_extent()
        return x0 + (np.asarray(cols) + 0.5) * px, z0 + (np.asarray(rows) + 0.5) * px

    def probe_to_pixel(self, x: FloatArray | float, z: FloatArray | float) -> tuple[FloatArray, FloatArray]:
        """Fractional ``(row, col)`` of probe-frame points ``(x, z)`` (m)."""
        x0, z0, px = self.image_extent()
        return (np.asarray(z) - z0) / px - 0.5, (np.asarray(x) - x0) / px - 0.5

    @property
    def apex_px(self) -> tuple[float, float]:
        """``(row, col)`` of the polar centre of the image (virtual apex; for ``linear`` the face centre)."""
        zc = -self.radius if self.kind == "convex" else 0.0
        r, c = self.probe_to_pixel(0.0, zc)
        return float(r), float(c)

    def beam_coordinates(self, x: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Fractional ``(line, sample)`` indices of probe-frame points; outside the field of view → −1."""
        xa, za = np.asarray(x, dtype=np.float64), np.asarray(z, dtype=np.float64)
        if self.kind == "linear":
            pos = self.line_positions
            line = (xa - pos[0]) / (pos[1] - pos[0])
            r = za
        else:
            zc = -self.radius if self.kind == "convex" else 0.0
            rr = np.hypot(xa, za - zc)
            th = np.arctan2(xa, za - zc)
            a = self.angles
            line = (th - a[0]) / (a[1] - a[0])
            r = rr - (self.radius if self.kind == "convex" else 0.0)
        sample = r / self.dr - 0.5
        inside = (line >= -0.5) & (line <= self.n_lines - 0.5) & (r >= 0) & (r <= self.depth)
        line = np.where(inside, np.clip(line, 0, self.n_lines - 1), -1.0)
        sample = np.where(inside, np.clip(sample, 0, self.n_samples - 1), -1.0)
        return line, sample

    def scan_conversion_maps(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """``cv2.remap`` maps ``(map_x = sample, map_y = line)`` for a beam image of shape
        ``(n_lines, n_samples)``; pixels outside the field of view map to −1 (border value)."""
        n = self.out_size
        rows, cols = np.meshgrid(
            np.arange(n, dtype=np.float64), np.arange(n, dtype=np.float64), indexing="ij"
        )
        x, z = self.pixel_to_probe(rows, cols)
        line, sample = self.beam_coordinates(x, z)
        return sample.astype(np.float32), line.astype(np.float32)

    def fov_mask(self) -> NDArray[np.bool_]:
        """``(out_size, out_size)`` bool: pixels inside the imaged field of view."""
        mx, _ = self.scan_conversion_maps()
        return np.asarray(mx >= 0)

    def with_(self, **changes: Any) -> ProbeGeometry:
        """A copy with some settings changed (validated again)."""
        return replace(self, **changes)


def linear_probe(**overrides: Any) -> ProbeGeometry:
    """38 mm linear array (Huang et al.'s L9-4/38), 12 MHz, 6 cm depth (ARUS); 128 lines × 256 samples.

    Default TGC 10 dB/cm offsets much of soft tissue's two-way loss at 12 MHz (2 · 0.5–0.75 dB/cm/MHz · 12).

    Focus 2 cm with a 12.8 mm active sub-aperture (64 elements of 0.2 mm) gives F# ≈ 1.6, λ·F# ≈ 0.2 mm.
    """
    kw: dict[str, Any] = dict(
        kind="linear",
        n_lines=128,
        n_samples=256,
        f0=12e6,
        depth=0.06,
        width=0.038,
        aperture=0.0128,
        focus=0.02,
        element_pitch=0.038 / 128,
        tgc=10.0,
        gain=-6.0,
        name="linear",
    )
    kw.update(overrides)
    return ProbeGeometry(**kw)


def convex_probe(**overrides: Any) -> ProbeGeometry:
    """Curvilinear abdominal probe of MORUSS: R = 50 mm, 60° field of view, 3.5 MHz, 15 cm depth."""
    r = float(overrides["radius"]) if "radius" in overrides else 0.05
    sector = float(overrides["sector"]) if "sector" in overrides else float(np.deg2rad(60.0))
    kw: dict[str, Any] = dict(
        kind="convex",
        n_lines=128,
        n_samples=256,
        f0=3.5e6,
        depth=0.15,
        width=2 * r * np.sin(sector / 2),
        sector=sector,
        radius=r,
        aperture=0.02,
        focus=0.07,
        element_pitch=r * sector / 128,
        tgc=4.0,
        gain=-6.0,
        name="convex",
    )
    kw.update(overrides)
    return ProbeGeometry(**kw)


def phased_probe(**overrides: Any) -> ProbeGeometry:
    """Cardiac phased array (Tang et al.'s sector window): 2.5 MHz, 90°, 16 cm, 20 mm aperture, focus 8 cm.

    Tissue harmonic imaging by default (``harmonic=True``: transmit 2.5 MHz, receive 5 MHz), the default mode of
    adult transthoracic echocardiography; ``harmonic=False`` is the fundamental. Dynamic receive at F#_rx = 2
    (a typical receive F-number of cardiac scanners, Szabo 2014 §7.4): the full 20 mm aperture is open from
    4 cm. Lateral FWHM (:meth:`ProbeGeometry.lateral_fwhm`): harmonic 1.0 mm at 8 cm, 1.8 / 2.1 / 2.4 mm at
    12 / 14 / 16 cm; fundamental 1.2 mm to 4 cm and λ·r/D beyond (3.7 mm at 12 cm, 4.9 mm at 16 cm).
    TGC ``0.6 dB/cm/MHz · (f_tx + f_rx)``: 4.5 dB/cm harmonic, 3 dB/cm fundamental (unless ``tgc`` is given).
    """
    kw: dict[str, Any] = dict(
        kind="phased",
        n_lines=128,
        n_samples=256,
        f0=2.5e6,
        depth=0.16,
        width=0.02,
        sector=np.pi / 2,
        aperture=0.02,
        focus=0.08,
        element_pitch=0.02 / 64,
        gain=-6.0,
        rx_f_number=2.0,
        harmonic=True,
        name="phased",
    )
    kw.update(overrides)
    if "tgc" not in overrides:
        # Soft tissue's 0.6 dB/cm/MHz, down at f0 and back at f_rx: 4.5 dB/cm harmonic, 3 dB/cm fundamental.
        kw["tgc"] = 0.6 * (3.0 if kw["harmonic"] else 2.0) * kw["f0"] / 1e6
    return ProbeGeometry(**kw)


PROBES: Final = {"linear": linear_probe, "convex": convex_probe, "phased": phased_probe}
"""Probe factories by name (``PROBES["phased"]()``)."""


def make_probe(name: str, **overrides: Any) -> ProbeGeometry:
    """The probe factory called ``name`` (one of :data:`PROBES`) with ``overrides`` applied."""
    if name not in PROBES:
        raise UnknownNameError("probe", name, PROBES)
    return PROBES[name](**overrides)
