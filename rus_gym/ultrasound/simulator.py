"""Ray-based B-mode simulator after Bürger et al. 2013 (the model behind NVIDIA's raysim).

Model (per scanline of the :class:`~rus_gym.ultrasound.probes.ProbeGeometry`, marched through the subject's
label volumes in the body frame; see ``shared/DESIGN.md``, "Ultrasound simulator"):

1. **Attenuation.** The two-way intensity decays as ``10^(−2 α f0 d / 10)`` (α in dB/cm/MHz of the tissue at
   each sample, f0 in MHz, d in cm), i.e. by ``exp(−2 α f0 ln10/10 · dr)`` per step. In tissue harmonic
   imaging (``probe.harmonic``) the pulse goes down at f0 and its second harmonic comes back at 2 f0:
   ``10^(−3 α f0 d / 10)``. The harmonic's build-up over the first centimetres (the source of its lower
   near-field clutter) is not modelled; the simulator makes no clutter for it to remove.
2. **Specular reflection and transmission** at each label change, with the incidence angle θ between the beam
   and the label-volume gradient: ``R = ((Z₂ cos θ − Z₁)/(Z₂ cos θ + Z₁))²`` (DESIGN.md); the returned
   specular amplitude is ``G_s · sqrt(I R) · |cos θ|^p`` (``G_s`` = ``probe.specular_gain``, ``p`` =
   ``specular_exponent``: a smooth interface sends little back unless hit head-on) and the two-way
   intensity continues with ``(1 − R)²``. Between two skeletal muscles the fascia that separates them is two
   such interfaces, muscle → fascia → muscle (:data:`FASCIA_TISSUES`, ``fascia=True``), whose R add. Bone
   (``Z ≈ 6.7 MRayl``) and air/lung reflect most and attenuate the rest, so they cast shadows.
3. **Diffuse scattering** from per-tissue scatterer textures fixed in the body frame (Bürger's model: a
   scatterer exists where a uniform texel value exceeds μ0, with amplitude N(μ1, σ)); each texel carries a
   unit complex Gaussian phasor, standing for the many sub-resolution scatterers inside it, so speckle is
   fully developed (Rayleigh) and moves with the anatomy. Every tissue reads the shared texture at its own
   offset, so neighbouring tissues are uncorrelated.
4. **PSF, envelope, log.** The echo line is convolved with the pulse-echo PSF in the analytic (IQ) domain —
   the complex envelope of a Gaussian-modulated cosine is its Gaussian envelope, FWHM ``pulse_cycles·λ/2``
   in range — and laterally with a Gaussian of FWHM ``λ · F#(r)`` (dynamic receive focusing: constant
   ``λ · F#_rx`` while the receive aperture grows, ``λ r / D`` once it is full;
   :meth:`ProbeGeometry.lateral_fwhm`). Receiver noise is added, the echo power is low-passed in range with a
   tent of half-width one output pixel (anti-aliasing: a 1.77 mm pixel of the cardiac frame spans ~2.8
   samples of a 0.6 mm pulse, so point sampling would alias the speckle into constant-range stripes), and
   log-compressed:
   ``grey = 255 · (10 log10 P̄ + gain + tgc · r_cm + DR) / DR`` clipped to [0, 255]; an envelope of RMS 1
   (unit-echogenicity speckle at the face) sits at 0 dB before gain.
5. **Scan conversion** with ``cv2.remap`` on maps precomputed from the probe geometry (bilinear for the
   B-mode, nearest for labels; a compiled gather that reproduces ``cv2.remap`` bit for bit).
6. **Coupling.** ``coupling[l] ∈ [0, 1]`` scales the intensity of scanline ``l``: 0 for an element that does
   not touch the skin (its gap, :func:`element_gaps`, is above ~0.3 mm; the air gap reflects everything).
   Air between the face and the skin of a coupled line is taken to be couplant gel.
7. **Near-field compression.** A contact force ``F`` indents the tissue by ``δ = F · compliance``; the tissue
   shown at range ``r`` rested at ``r − δ e^{−r/L}`` (``L`` = ``compression_length``), so the near field is
   compressed and deeper anatomy is unchanged. The caller's pose is the indented one.
8. **A-lines.** Where a ray enters gas-filled lung from tissue, the pleural echo reverberates between the
   pleura and the probe face: copies at 2, 3, … times the pleura's range, each weaker by the face's amplitude
   reflection, the pleura's and the chest wall's two-way transmission (Lichtenstein, *Lung Ultrasound in the
   Critically Ill*, 2014: "A-lines, horizontal repetitions of the pleural line at equal intervals"); nothing
   else returns from inside the lung (its 40 dB/cm/MHz attenuation).
9. **Visibility** (``Frame.visible``), judged as a sonographer would: a pixel is visible where the expected
   echo of its tissue after gain and TGC stands ``visibility_margin_db`` above the floor — the receiver noise
   (which gets the same gain) or the bottom of the displayed dynamic range, whichever is higher — and it is
   not behind bone or gas: the intensity let through by the interfaces and the shadowing tissues
   (attenuation ≥ ``SHADOWING_ATTENUATION``) on the way is above ``shadow_db``. Normal soft-tissue
   attenuation, which TGC compensates, does not make a pixel invisible. Anechoic tissue (blood, cysts, gel)
   is judged by the echo soft tissue would give there: a cavity is seen as dark when its walls are seen.
10. **Motion.** :meth:`Simulator.set_motion` takes ``f(t)`` returning either one body-frame displacement
   ``(3,)`` for all volumes (respiration of the whole trunk) or one displacement per volume ``(n_vol, 3)``
   (e.g. the fine heart volume beating and the trunk breathing). Anatomy and its speckle move together.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.tissues import SKELETAL_MUSCLES, TissueTable, tissue_table
from rus_gym.anatomy.volume import HeightMap, LabelVolume
from rus_gym.errors import check_bool, check_range
from rus_gym.geometry import apply, as_transform
from rus_gym.ultrasound import _kernels
from rus_gym.ultrasound.probes import ProbeGeometry

__all__ = ["COUPLING_GAP", "Frame", "MotionFn", "Simulator", "coupling_from_gaps", "element_gaps"]

MotionFn = Callable[[float], ArrayLike]
COUPLING_GAP = 3e-4
"""Gap (m) between an element's face point and the skin above which it is acoustically decoupled."""

_TEX_BITS = 7  # texture period 128 texels per axis
SHADOWING_ATTENUATION = 3.0
"""dB/cm/MHz at and above which a tissue shadows (bone 5, lung 40, PLA 8; soft tissues are 0.5–1.2,
Duck 1990): its attenuation counts towards ``Frame.visible``'s shadow test."""
REVERB_IMPEDANCE = 1.0e6
"""Rayl below which a (non-air) tissue is gas-filled and its surface reverberates (lung: 0.37 MRayl)."""
FASCIA_TISSUES = SKELETAL_MUSCLES
"""Skeletal muscles, each wrapped in its epimysium: where a ray passes from one into another, the fascia between
them echoes (module docstring, item 2). In a musculoskeletal scan neighbouring muscles, alike in echo texture,
are told apart by the hyperechoic epimysium and intermuscular septa around them (normal muscle as described in
J. A. Jacobson, *Fundamentals of Musculoskeletal Ultrasound*, 3rd ed., 2018). Myocardium is not skeletal
muscle and is not among them."""
FASCIA_LAYER = "tendon"
"""The tissue whose impedance stands for the fascia's dense connective tissue (IT'IS v4.1: tendon 1750 m/s,
1142 kg/m³, 2.0 MRayl against muscle's 1.73): two such interfaces reflect 1.0 % of the intensity head-on, half a
muscle–fat interface."""
REVERB_FACE = 0.5
"""Amplitude reflection of the probe face for the A-line reverberation. An unmatched PZT face (Z ≈ 34
MRayl) against tissue (1.6 MRayl) would reflect 0.91; quarter-wave matching layers bring it down (Szabo
2014, §5.6), and A-lines on clinical scanners fade within 3–5 repetitions, which 0.5 reproduces."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One simulated B-mode frame.

    Attributes:
        bmode: ``(out_size, out_size)`` uint8 scan-converted B-mode image (0 outside the field of view).
        beam: ``(n_lines, n_samples)`` uint8 B-mode in beam space (row = scanline, column = range sample).
        labels: ``(out_size, out_size)`` uint8 ground-truth tissue labels of the imaged plane (0 outside the
            field of view).
        coupling: ``(n_lines,)`` float coupling of each scanline in [0, 1].
        visible: ``(out_size, out_size)`` bool, pixels in the field of view where the echo of the tissue would
            stand above the noise floor after gain and TGC and that are not behind bone or gas (coupled lines
            only); see the module docstring, item 9.
        envelope: ``(n_lines, n_samples)`` float32 envelope before log compression, or ``None``.
        T_body_probe: the pose that was rendered.
        t: the time that was rendered (s).
    """

    bmode: NDArray[np.uint8]
    beam: NDArray[np.uint8]
    labels: NDArray[np.uint8]
    coupling: NDArray[np.float64]
    visible: NDArray[np.bool_]
    envelope: NDArray[np.float32] | None
    T_body_probe: NDArray[np.float64]
    t: float


class Simulator:
    """Fast ray-based B-mode simulator of one probe over a subject's label volumes.

    Args:
        volumes: label volumes in the body frame, finest first; a sample takes the label of the first volume
            containing it and is air (label 0) outside all of them. A single :class:`LabelVolume` is accepted.
        probe: the probe geometry and imaging settings.
        tissues: tissue table (default: the shared :func:`~rus_gym.anatomy.tissues.tissue_table`).
        seed: seed of the generator of the scatterer textures and receiver noise (or a
            ``np.random.Generator``).
        texel: scatterer texel size (m); default the range step ``probe.dr`` (clipped to [λ/4, 1 mm]).
        specular_exponent: ``p`` of the returned specular amplitude ``|cos θ|^p``.
        noise_db: receiver noise RMS relative to unit-echogenicity speckle at the face (dB).
        compliance: near-field indentation per newton of contact force (m/N).
        compression_length: decay length ``L`` of the compression with range (m).
        visibility_margin_db: how far (dB) the expected echo after gain and TGC must stand above the floor
            (receiver noise or the bottom of the dynamic range) for ``Frame.visible``.
        shadow_db: two-way intensity (dB) let through by interfaces and shadowing tissues below which a
            pixel is behind a shadow in ``Frame.visible``.
        visibility_db: legacy criterion: if given, ``Frame.visible`` is ``two-way intensity ≥ visibility_db``
            (attenuation included, before TGC) as before, instead of the two tests above.
        fascia: the echo of the fascia between two skeletal muscles (:data:`FASCIA_TISSUES`); False renders
            adjoining muscles as one.

    Everything that does not depend on the pose (textures, PSF kernels, TGC curve, scan-conversion maps)
    is precomputed here; :meth:`render` runs two compiled kernels and two ``cv2.remap``. The label volumes
    are read in place, not copied: the simulator keeps references to their arrays, which must not be
    modified while it is in use.
    """

    def __init__(
        self,
        volumes: LabelVolume | Sequence[LabelVolume],
        probe: ProbeGeometry,
        tissues: TissueTable | None = None,
        seed: int | np.random.Generator = 0,
        *,
        texel: float | None = None,
        specular_exponent: float = 2.0,
        noise_db: float = -100.0,
        compliance: float = 1e-3,
        compression_length: float = 0.02,
        visibility_margin_db: float = 3.0,
        shadow_db: float = -20.0,
        visibility_db: float | None = None,
        fascia: bool = True,
    ) -> None:
        vols = [volumes] if isinstance(volumes, LabelVolume) else list(volumes)
        if not vols:
            raise ValueError("volumes must contain at least one LabelVolume, got an empty sequence")
        for i, v in enumerate(vols):
            if not isinstance(v, LabelVolume):
                raise TypeError(f"volumes[{i}] must be a LabelVolume, got {type(v).__name__}")
        if not isinstance(probe, ProbeGeometry):
            raise TypeError(f"probe must be a ProbeGeometry, got {type(probe).__name__}")
        self.probe = probe
        self.volumes = vols
        self.tissues = tissues if tissues is not None else tissue_table()
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.specular_exponent = check_range("specular_exponent", specular_exponent, 0.0, 20.0)
        self.noise_db = check_range("noise_db", noise_db, -200.0, 0.0, "dB")
        self.compliance = check_range("compliance", compliance, 0.0, 0.1, "m/N")
        self.compression_length = check_range("compression_length", compression_length, 1e-4, 1.0, "m")
        self.visibility_margin_db = check_range("visibility_margin_db", visibility_margin_db, -100.0, 100.0, "dB")
        self.shadow_db = check_range("shadow_db", shadow_db, -200.0, 0.0, "dB")
        self.visibility_db = (
            None if visibility_db is None else check_range("visibility_db", visibility_db, -200.0, 0.0, "dB")
        )
        self.fascia = check_bool("fascia", fascia)
        lam = probe.wavelength
        tex = (
            float(np.clip(probe.dr, lam / 4, 1e-3))
            if texel is None
            else check_range("texel", texel, 1e-6, 0.01, "m")
        )
        self.texel = tex
        self._motion: MotionFn | None = None
        self._build_volumes()
        self._build_tissue_arrays()
        self._build_textures()
        self._build_psf()
        self._map_x, self._map_y = probe.scan_conversion_maps()
        # Fixed-point maps: cv2.remap runs about twice as fast with them (same result to 1/32 pixel).
        self._map1, self._map2 = cv2.convertMaps(self._map_x, self._map_y, cv2.CV_16SC2)
        self._sc_tables = _checked_scan_conversion_tables(self._map1, self._map2, (probe.n_lines, probe.n_samples))
        self.fov = np.asarray(self._map_x >= 0)
        L, S = probe.n_lines, probe.n_samples
        f32 = np.float32
        self._re = np.zeros((L, S), f32)
        self._im = np.zeros((L, S), f32)
        self._tre = np.zeros((L, S), f32)
        self._tim = np.zeros((L, S), f32)
        # Labels and visibility share one 2-channel image so that one nearest-neighbour remap converts both.
        self._labvis = np.zeros((L, S, 2), np.uint8)
        self._lab = self._labvis[:, :, 0]
        self._vis = self._labvis[:, :, 1]
        self._env = np.zeros((L, S), f32)
        self._acc_re = np.zeros(S, f32)
        self._acc_im = np.zeros(S, f32)
        self._ones = np.ones(L)
        self._origins = np.ascontiguousarray(probe.origins)
        self._dirs = np.ascontiguousarray(probe.directions)
        self._ranges = probe.ranges
        self._comp_profile = np.exp(-self._ranges / self.compression_length)

    # --- pickling ----------------------------------------------------------------------------------
    # ``_lab`` and ``_vis`` are views into ``_labvis`` (one remap converts both); pickle would turn them into
    # independent copies that the kernel writes while the remap reads the stale original.
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["_lab"], state["_vis"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lab = self._labvis[:, :, 0]
        self._vis = self._labvis[:, :, 1]

    # --- precomputation ----------------------------------------------------------------------------

    def _build_volumes(self) -> None:
        # The kernel reads the volumes' own arrays in place (no copy of the subject's labels): it gets the
        # lowest data address, the span to the end of the highest array and each volume's offset from it.
        self._vol_arrays = [np.ascontiguousarray(v.labels) for v in self.volumes]
        addr = np.array([a.ctypes.data for a in self._vol_arrays], dtype=np.int64)
        ends = addr + np.array([a.nbytes for a in self._vol_arrays], dtype=np.int64)
        self._vol_base = int(addr.min())
        self._vol_span = int(ends.max() - self._vol_base)
        self._vol_off = (addr - self._vol_base).astype(np.int64)
        self._vol_shape = np.array([v.shape for v in self.volumes], dtype=np.int64)
        self._vol_inv_sp = np.array([1.0 / v.spacing for v in self.volumes])
        self._vol_org0 = np.array([v.origin for v in self.volumes])
        self._vol_org = self._vol_org0.copy()

    def _build_tissue_arrays(self) -> None:
        tt = self.tissues
        # Two-way intensity attenuation per metre: α[dB/cm/MHz] · (f_tx + f_rx)[MHz] · 100 cm/m · ln10/10 —
        # 2 α f0 for the fundamental; harmonic imaging goes down at f0 and comes back at 2 f0.
        f_sum = (self.probe.f0 + self.probe.receive_f0) / 1e6
        self._att_np = tt.attenuation_db_cm_mhz * f_sum * 100.0 * np.log(10.0) / 10.0
        self._amp_step = np.exp(-self._att_np * self.probe.dr / 2.0)
        self._imped = np.ascontiguousarray(tt.impedance, dtype=np.float64)
        # A texel scatters where its uniform value u ∈ {0..255} exceeds 255 μ0 (μ0 = 0: every texel).
        self._mu0_u8 = np.where(tt.scatter_mu0 <= 0, -1.0, tt.scatter_mu0 * 255.0) - 128.0  # u stored − 128
        self._mu1 = np.ascontiguousarray(tt.scatter_mu1, dtype=np.float64)
        self._sigma = np.ascontiguousarray(tt.scatter_sigma, dtype=np.float64)
        self._z_couplant = float(tt.impedance[tt.label("water")]) if "water" in tt else 1.48e6
        # Mean scattered power of a texel: P(u > μ0) · E[max(μ1 + σ n, 0)²] ≈ (1 − μ0) (μ1² + σ²).
        e2 = (1.0 - np.clip(tt.scatter_mu0, 0.0, 1.0)) * (tt.scatter_mu1**2 + tt.scatter_sigma**2)
        ref = float(e2[tt.label("soft_tissue")]) if "soft_tissue" in tt else float(np.max(e2))
        self._echo_power = np.asarray(e2, dtype=np.float64)
        # Anechoic tissue is judged by the echo soft tissue would give at that place (its walls).
        self._vis_e2 = np.where(e2 > 1e-3 * ref, e2, ref).astype(np.float64)
        shadowing = tt.attenuation_db_cm_mhz >= SHADOWING_ATTENUATION
        self._shadow_step = np.where(shadowing, self._amp_step, 1.0).astype(np.float64)
        rev = (tt.impedance < REVERB_IMPEDANCE) & (np.arange(len(tt.impedance)) > 0)
        self._reverb = np.ascontiguousarray(rev, dtype=np.bool_)
        fascia = np.zeros(len(tt.impedance), np.bool_)
        if self.fascia and FASCIA_LAYER in tt:
            for name in FASCIA_TISSUES:
                if name in tt:
                    fascia[tt.label(name)] = True
        self._fascia = fascia
        self._z_fascia = float(tt.impedance[tt.label(FASCIA_LAYER)]) if FASCIA_LAYER in tt else 0.0

    def _build_textures(self) -> None:
        n = 1 << _TEX_BITS
        g = self.rng
        # One 4-byte record per texel (re, im, n, u) in int8: the unit complex phasor and the N(0, 1)
        # amplitude deviate in units of 1/32 (clipped at ±127/32; ≈1 % quantisation noise of the phasor), the
        # uniform presence value u ∈ {0…255} stored as u − 128. Small records keep the texture cache-resident.
        tex = np.empty((n, n, n, 4), np.int8)
        q = 1.0 / _kernels.TEX_SCALE
        scale = np.float32(np.sqrt(0.5))
        for c, sd in ((0, scale), (1, scale), (2, 1.0)):
            tex[..., c] = np.clip(np.rint(g.standard_normal((n, n, n), dtype=np.float32) * sd * q), -127, 127)
        tex[..., 3] = (g.integers(0, 256, size=(n, n, n)) - 128).astype(np.int8)
        nb = n // 8
        # Bricks of 8³ texels keep oblique rays within few memory pages; flat for cheap index arithmetic.
        self._tex = np.ascontiguousarray(
            tex.reshape(nb, 8, nb, 8, nb, 8, 4).transpose(0, 2, 4, 1, 3, 5, 6)
        ).ravel()
        self._tex_off = g.integers(0, n, size=(256, 3)).astype(np.int64)
        # Receiver noise: a ring buffer of unit complex Gaussian samples, read at a random offset per frame.
        m = 4 * self.probe.n_lines * self.probe.n_samples
        self._noise_re = g.standard_normal(m, dtype=np.float32) * scale
        self._noise_im = g.standard_normal(m, dtype=np.float32) * scale
        self._noise_level = 10.0 ** (self.noise_db / 20.0)
        biggest = max(self.probe.specular_gain, float(np.max(self._mu1 + 4 * self._sigma)), 1.0)
        self._amp_floor = 0.1 * self._noise_level / biggest

    def _build_psf(self) -> None:
        p = self.probe
        sig_ax = p.axial_fwhm / (2 * np.sqrt(2 * np.log(2))) / p.dr  # in samples
        ka = int(np.ceil(3 * sig_ax))
        q = np.arange(-ka, ka + 1)
        h = np.exp(-0.5 * (q / max(sig_ax, 1e-9)) ** 2) if sig_ax > 1e-3 else (q == 0).astype(float)
        keep = int(np.sum(h[ka:] >= 1e-3)) - 1  # drop taps below −60 dB (a sub-sample pulse needs ±1 only)
        h = h[ka - keep : ka + keep + 1]
        self._h_ax = h / np.sqrt(np.sum(h**2))
        r = p.ranges
        sig_lat = p.lateral_fwhm(r) / (2 * np.sqrt(2 * np.log(2))) / p.line_spacing(r)  # in lines
        # The near field of a sector is narrower in lines than the beam; ±6 lines (a simplification)
        # keep the kernel cheap there while the focal region is exact.
        kl = int(np.clip(np.ceil(3 * sig_lat.max()), 0, 6))
        q = np.arange(-kl, kl + 1)
        hl = np.exp(-0.5 * (q[None, :] / np.maximum(sig_lat[:, None], 1e-3)) ** 2)
        self._h_lat = np.ascontiguousarray(hl / np.sqrt(np.sum(hl**2, axis=1, keepdims=True)))
        ht = self._h_lat.T.copy()
        ht[ht < 1e-3 * ht.max(axis=0, keepdims=True)] = 0.0  # taps below −60 dB of the line's peak
        big = ht > 0
        self._tap_lo = np.where(big.any(axis=1), big.argmax(axis=1), 0).astype(np.int64)
        self._tap_hi = np.where(big.any(axis=1), ht.shape[1] - big[:, ::-1].argmax(axis=1), 0).astype(
            np.int64
        )
        self._h_lat_t = np.ascontiguousarray(ht, dtype=np.float32)

        self._gain_db = (p.gain + p.tgc * r * 100.0).astype(np.float32)
        # Anti-aliasing in range, on the echo power (incoherent, as a display pixel integrates it).
        px = p.image_extent()[2]
        n_px = max(px / p.dr, 1.0)
        # Tent (Bartlett) taps of half-width one pixel: the pixel's area average combined with the footprint
        # of the linear interpolation that follows; zero response at the pixel frequency and, unlike a plain
        # box, no sidelobe that folds range speckle back into stripes.
        ka = max(int(np.ceil(n_px - 1e-9)) - 1, 0)
        q = np.arange(-ka, ka + 1)
        haa = np.clip(1.0 - np.abs(q) / n_px, 0.0, 1.0)
        haa /= haa.sum()
        self._h_aa = haa.astype(np.float32)
        cover = np.array([haa[max(0, ka - s) : ka + (p.n_samples - s)].sum() for s in range(p.n_samples)])
        self._gain_disp_db = (self._gain_db - 10.0 * np.log10(cover)).astype(np.float32)
        # Visibility floor (before gain): receiver noise or the display's black level, plus the margin.
        noise_floor = np.full(p.n_samples, self.noise_db)
        black = -p.dynamic_range_db - self._gain_db.astype(np.float64)
        thr_db = np.maximum(noise_floor, black) + self.visibility_margin_db
        if self.visibility_db is None:
            self._vis_thr = 10.0 ** (thr_db / 10.0)
            self._shadow_thr = 10.0 ** (self.shadow_db / 20.0)
            self._vis_e2_used = self._vis_e2
        else:  # legacy: two-way intensity of the transmit-coupled amplitude ≥ visibility_db
            self._vis_thr = np.full(p.n_samples, 10.0 ** (self.visibility_db / 10.0))
            self._shadow_thr = 0.0
            self._vis_e2_used = np.ones_like(self._vis_e2)

    # --- motion ------------------------------------------------------------------------------------

    def set_motion(self, motion: MotionFn | None) -> None:
        """Install the respiration/heartbeat hook ``f(t)`` (or ``None`` to stop motion).

        ``f(t)`` returns a body-frame displacement (m): shape ``(3,)`` moves every volume, shape
        ``(n_volumes, 3)`` moves each volume by its own row. Anatomy, labels and speckle move together; the
        probe pose is not moved.
        """
        if motion is not None and not callable(motion):
            raise TypeError(f"motion must be callable f(t) or None, got {type(motion).__name__}")
        self._motion = motion

    def _apply_motion(self, t: float) -> None:
        if self._motion is None:
            self._vol_org[:] = self._vol_org0
            return
        d = np.asarray(self._motion(t), dtype=np.float64)
        nv = len(self.volumes)
        if d.shape not in ((3,), (nv, 3)) or not np.all(np.isfinite(d)):
            raise ValueError(f"motion(t) must return finite shape (3,) or ({nv}, 3) metres, got {d.shape}")
        self._vol_org[:] = self._vol_org0 + d

    # --- rendering ---------------------------------------------------------------------------------

    def render(
        self,
        T_body_probe: ArrayLike,
        coupling: ArrayLike | None = None,
        force: float = 0.0,
        t: float = 0.0,
        *,
        with_envelope: bool = False,
    ) -> Frame:
        """Simulate the frame seen by the probe at pose ``T_body_probe`` (4×4, probe frame in the body frame).

        Args:
            T_body_probe: probe pose; probe z along the beam, x along the array, origin at the face centre.
            coupling: per-scanline coupling (bool or float in [0, 1], shape ``(n_lines,)``); ``None`` = all
                coupled (as in a water bath). Use :func:`coupling_from_gaps` on :func:`element_gaps`.
            force: contact force along the probe axis (N, ≥ 0) for the near-field compression.
            t: time (s) passed to the motion hook.
            with_envelope: also return the float envelope (for measurements).
        """
        T = _fast_transform(T_body_probe)
        p = self.probe
        if coupling is None:
            c = self._ones
        else:
            c = np.asarray(coupling, dtype=np.float64)
            if c.shape != (p.n_lines,):
                raise ValueError(f"coupling must have shape ({p.n_lines},), got {c.shape}")
            if not np.all((c >= 0) & (c <= 1)):
                raise ValueError(f"coupling values must lie in [0, 1], got min {c.min()}, max {c.max()}")
        f = float(force)
        if not (np.isfinite(f) and f >= 0):
            raise ValueError(f"force={force!r} must be a finite non-negative number of newtons")
        self._apply_motion(float(t))
        R = np.ascontiguousarray(T[:3, :3])
        tr = np.ascontiguousarray(T[:3, 3])
        delta = f * self.compliance
        lookup_r = self._ranges - delta * self._comp_profile if delta > 0 else self._ranges
        _kernels.march(
            R,
            tr,
            self._origins,
            self._dirs,
            lookup_r,
            c,
            self._vol_base,
            self._vol_span,
            self._vol_off,
            self._vol_shape,
            self._vol_inv_sp,
            self._vol_org,
            len(self.volumes),
            self._amp_step,
            self._imped,
            self._mu0_u8,
            self._mu1,
            self._sigma,
            self._tex_off,
            self._tex,
            1.0 / self.texel,
            (1 << _TEX_BITS) - 1,
            _TEX_BITS - 3,
            self._z_couplant,
            p.specular_gain,
            self.specular_exponent,
            self._vis_e2_used,
            self._vis_thr,
            self._ones if (self.visibility_db is not None or coupling is None) else np.sqrt(c),
            self._shadow_step,
            self._shadow_thr,
            self._reverb,
            REVERB_FACE,
            self._fascia,
            self._z_fascia,
            self._amp_floor,
            self._re,
            self._im,
            self._lab,
            self._vis,
        )
        beam = np.empty((p.n_lines, p.n_samples), np.uint8)
        noise_off = int(self.rng.integers(0, self._noise_re.shape[0] - p.n_lines * p.n_samples + 1))
        _kernels.psf_log(
            self._re,
            self._im,
            self._h_ax,
            self._h_lat_t,
            self._tap_lo,
            self._tap_hi,
            c,
            self._noise_re,
            self._noise_im,
            noise_off,
            self._noise_level,
            self._gain_disp_db,
            p.dynamic_range_db,
            self._h_aa,
            self._tre,
            self._tim,
            self._acc_re,
            self._acc_im,
            beam,
            self._env,
            with_envelope,
        )
        bmode, lv = self._scan_convert(beam)
        return Frame(
            bmode=np.asarray(bmode, dtype=np.uint8),
            beam=beam,
            labels=np.asarray(lv[:, :, 0], dtype=np.uint8),
            coupling=np.array(c, dtype=np.float64),
            visible=lv[:, :, 1].view(bool),
            envelope=self._env.copy() if with_envelope else None,
            T_body_probe=T,
            t=float(t),
        )

    def _scan_convert(self, beam: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """``beam`` (bilinear) and ``_labvis`` (nearest) scan-converted to new ``(H, W)`` and ``(H, W, 2)``
        arrays: one compiled pass when the tables passed their check against OpenCV, else ``cv2.remap``."""
        tab = getattr(self, "_sc_tables", None)
        if tab is None:
            bmode = cv2.remap(
                beam, self._map1, self._map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
            )
            lv = cv2.remap(
                self._labvis, self._map1, self._map2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                borderValue=0,
            )
            return np.asarray(bmode, np.uint8), np.asarray(lv, np.uint8)
        h, w = self._map1.shape[:2]
        out = np.empty((h, w), np.uint8)
        out_lv = np.empty((h, w, 2), np.uint8)
        lin_idx, lin_w, nn_idx, nn_keep = tab
        _kernels.scan_convert(beam.reshape(-1), self._labvis.reshape(-1).view(np.uint16), lin_idx, lin_w, nn_idx,
                              nn_keep, out.reshape(-1), out_lv.reshape(-1).view(np.uint16))
        return out, out_lv

    def beam_labels(self) -> NDArray[np.uint8]:
        """Beam-space labels ``(n_lines, n_samples)`` of the last :meth:`render` (a copy)."""
        return self._lab.copy()

    def plane_labels(self, T_body_probe: ArrayLike, scale: float = 2.0, t: float = 0.0) -> NDArray[np.uint8]:
        """Ground-truth labels on the image plane over a square ``scale`` times the image extent (numpy).

        Centred on the image centre, ``out_size · scale`` pixels of the B-mode's pixel size; used for
        privileged metrics such as the target's whole cross-section
        (:func:`rus_gym.ultrasound.metrics.target_visibility`).
        """
        T = as_transform(T_body_probe, "T_body_probe")
        check_range("scale", scale, 1.0, 10.0)
        self._apply_motion(float(t))
        p = self.probe
        x0, z0, px = p.image_extent()
        n = round(p.out_size * scale)
        cx, cz = x0 + px * p.out_size / 2, z0 + px * p.out_size / 2
        u = (np.arange(n) + 0.5 - n / 2) * px
        zz, xx = np.meshgrid(cz + u, cx + u, indexing="ij")
        pts = apply(T, np.stack([xx, np.zeros_like(xx), zz], axis=-1).reshape(-1, 3))
        return self.label_at(pts).reshape(n, n)

    def label_at(self, points: ArrayLike) -> NDArray[np.uint8]:
        """Labels at body-frame points (N×3), finest volume first as in the simulator (motion included)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(pts), np.uint8)
        todo = np.ones(len(pts), bool)
        for v, org in zip(self.volumes, self._vol_org):
            f = (pts - org) / v.spacing
            inside = todo & np.all((f >= -0.5) & (f <= np.array(v.shape) - 0.5), axis=1)
            idx = np.clip(np.rint(f[inside]).astype(np.int64), 0, np.array(v.shape) - 1)
            out[inside] = v.labels[idx[:, 0], idx[:, 1], idx[:, 2]]
            todo &= ~inside
        return out

    def memory_bytes(self) -> int:
        """Bytes held by the precomputed textures, buffers and the (shared) label volumes."""
        arrs: list[Any] = [
            *self._vol_arrays,
            self._tex,
            self._noise_re,
            self._noise_im,
            self._map_x,
            self._map_y,
            self._re,
            self._im,
            self._tre,
            self._tim,
            self._env,
            self._labvis,
            self._h_lat,
            *(getattr(self, "_sc_tables", None) or ()),
        ]
        return int(sum(a.nbytes for a in arrs))


def scan_conversion_tables(
    map1: NDArray[Any], map2: NDArray[Any], src_shape: tuple[int, int]
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int32], NDArray[np.uint16]]:
    """Flat gather tables of ``cv2.remap`` with fixed-point maps (``cv2.convertMaps(…, cv2.CV_16SC2)``) and
    ``BORDER_CONSTANT`` 0 over a ``src_shape`` image, for :func:`_kernels.scan_convert`.

    ``map1`` holds the integer source pixel ``(x, y)``, ``map2 = 32 fy + fx`` the fraction in 1/32 pixel.
    Bilinear (``INTER_LINEAR``, uint8): OpenCV's integer weights ``32 (32 − fx)(32 − fy)``, ``32 fx (32 − fy)``,
    ``32 (32 − fx) fy``, ``32 fx fy`` of the four neighbours (exact products, summing to 2¹⁵), zeroed where a
    neighbour lies outside. Nearest (``INTER_NEAREST``): the pixel rounded by the fraction (``+1`` from ½ on).
    Returns ``(lin_idx (P, 4), lin_w (P, 4), nn_idx (P,), nn_keep (P,))``, ``P`` the output pixels.
    """
    h, w = src_shape
    x = map1[..., 0].reshape(-1).astype(np.int64)
    y = map1[..., 1].reshape(-1).astype(np.int64)
    fx = (map2.reshape(-1) & 31).astype(np.int64)
    fy = (map2.reshape(-1) >> 5).astype(np.int64)
    idx, wts = [], []
    for dy, wy in ((0, 32 - fy), (1, fy)):
        for dx, wx in ((0, 32 - fx), (1, fx)):
            xi, yi = x + dx, y + dy
            inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
            idx.append(np.where(inside, yi * w + xi, 0))
            wts.append(np.where(inside, 32 * wx * wy, 0))
    xn, yn = x + (fx >= 16), y + (fy >= 16)
    keep = (xn >= 0) & (xn < w) & (yn >= 0) & (yn < h)
    return (
        np.ascontiguousarray(np.stack(idx, axis=1), dtype=np.int32),
        np.ascontiguousarray(np.stack(wts, axis=1), dtype=np.int32),
        np.where(keep, yn * w + xn, 0).astype(np.int32),
        keep.astype(np.uint16),
    )


def _checked_scan_conversion_tables(
    map1: NDArray[Any], map2: NDArray[Any], src_shape: tuple[int, int]
) -> tuple[NDArray[np.int32], NDArray[np.int32], NDArray[np.int32], NDArray[np.uint16]] | None:
    """:func:`scan_conversion_tables`, or ``None`` (use ``cv2.remap``) if they do not reproduce this OpenCV's
    remap exactly on random images (a guard against a different OpenCV rounding; checked once per simulator)."""
    tab = scan_conversion_tables(map1, map2, src_shape)
    g = np.random.default_rng(12345)
    h, w = map1.shape[:2]
    for _ in range(2):
        beam = g.integers(0, 256, src_shape, dtype=np.uint8)
        lv = g.integers(0, 256, (*src_shape, 2), dtype=np.uint8)
        ref = cv2.remap(beam, map1, map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        ref_lv = cv2.remap(lv, map1, map2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        out, out_lv = np.empty((h, w), np.uint8), np.empty((h, w, 2), np.uint8)
        _kernels.scan_convert(beam.reshape(-1), lv.reshape(-1).view(np.uint16), tab[0], tab[1], tab[2], tab[3],
                              out.reshape(-1), out_lv.reshape(-1).view(np.uint16))
        if not (np.array_equal(out, ref) and np.array_equal(out_lv, ref_lv)):
            return None
    return tab


def _fast_transform(T_body_probe: ArrayLike) -> NDArray[np.float64]:
    """A cheaper :func:`as_transform` for the render loop (same checks, fewer temporaries)."""
    T = np.asarray(T_body_probe, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_body_probe must have shape (4, 4), got {T.shape}")
    R = T[:3, :3]
    err = np.abs(R @ R.T - _EYE3).max()
    if not (err < 1e-6) or T[3, 3] != 1.0 or T[3, :3].any() or not np.isfinite(T[:3, 3]).all():
        return as_transform(T, "T_body_probe")  # raises with the precise reason, or accepts |det| edge cases
    return T


_EYE3 = np.eye(3)


def element_gaps(heightmap: HeightMap, T_body_probe: ArrayLike, probe: ProbeGeometry) -> NDArray[np.float64]:
    """Gap (m) between each scanline's face point and the skin, measured vertically; negative = indented.

    Face points are :attr:`ProbeGeometry.element_positions` mapped to the body frame; the skin height comes
    from the bilinear height map. Where no body lies under an element (height 0) the gap is its height above
    the couch. Use :func:`coupling_from_gaps` to turn gaps into ``Simulator.render``'s coupling.
    """
    if not isinstance(heightmap, HeightMap):
        raise TypeError(f"heightmap must be a HeightMap, got {type(heightmap).__name__}")
    T = as_transform(T_body_probe, "T_body_probe")
    pts = apply(T, probe.element_positions)
    skin = heightmap.height_at(pts[:, 0], pts[:, 1])
    return np.asarray(pts[:, 2] - skin, dtype=np.float64)


def coupling_from_gaps(
    gaps: ArrayLike, threshold: float = COUPLING_GAP, soft: float = 0.0
) -> NDArray[np.float64]:
    """Per-scanline coupling from gaps: 1 where ``gap < threshold``; with ``soft > 0`` a linear ramp from 1 at
    ``threshold − soft`` to 0 at ``threshold`` (a thin gel film that thins out)."""
    g = np.asarray(gaps, dtype=np.float64)
    check_range("threshold", threshold, 0.0, 0.1, "m")
    check_range("soft", soft, 0.0, 0.1, "m")
    if soft == 0.0:
        return (g < threshold).astype(np.float64)
    return np.asarray(np.clip((threshold - g) / soft, 0.0, 1.0))
