"""Image metrics: pure functions on B-mode and label images (no simulator state).

* :class:`ObservationRegion` — Tang et al.'s annular observation region Ω = [r_min, r_max] × [θ_min, θ_max]
  split into m sub-regions of central angle α (000_53a12383734bd41e.txt, Eq. 14, Fig. 8B, Table 1), with the
  sub-region means μ_j and the overall mean μ0 of grey values normalised to [0, 1]. Index maps are
  precomputed so one evaluation on a 128×128 image is a single ``np.bincount``.
* :func:`snr_db`, :func:`cnr` — the image-quality figures of MORUSS Table 4 (002_0b90136ebd219552.txt). The
  paper does not print its formulas; we use the usual ultrasound definitions: ``SNR = 20 log10(μ_t / σ_t)``
  of a target region (dB) and ``CNR = |μ_t − μ_b| / sqrt(σ_t² + σ_b²)`` between target and background.
* :func:`target_visibility`, :func:`target_centring_angle` — privileged metrics from ground-truth labels.
* :func:`confidence_map`, :func:`quality_score` — a confidence-map style score: a simplified,
  scanline-wise version of the random-walk confidence of Karamalis et al. 2012 (confidence decays along
  each scanline with depth and with the echo energy already passed, and is zero on uncoupled lines).

Angles: θ is measured at the polar centre from the image's downward axis (the probe axis), positive towards
increasing column (the probe's +x). Pixels are ``(row, col)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import DegenerateInputError, check_range

__all__ = [
    "ObservationRegion",
    "cnr",
    "confidence_map",
    "invalid_sides",
    "quality_score",
    "snr_db",
    "target_centring_angle",
    "target_lut",
    "target_view",
    "target_visibility",
]

FloatArray = NDArray[np.float64]


def _image(img: ArrayLike, name: str = "image") -> NDArray[np.float64]:
    a = np.asarray(img)
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"{name} must be a non-empty 2-D array, got shape {a.shape}")
    return a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)


@dataclass(frozen=True, eq=False)
class ObservationRegion:
    """Tang's annular observation region Ω split into ``m`` sub-regions (Eq. 14).

    Args:
        shape: image shape ``(rows, cols)``.
        center: polar centre ``p`` as ``(row, col)`` pixels (the sector apex).
        r_min, r_max: inner and outer radius (pixels).
        theta_min, theta_max: angular extent (rad, from the downward axis, positive towards +col).
        m: number of sub-regions (24 in Tang's Fig. 8B); sub-region ``j`` spans
            ``[θ_min + j α, θ_min + (j + 1) α]`` with ``α = (θ_max − θ_min) / m``.

    ``index`` holds, per pixel, the sub-region (0…m−1) or −1 outside Ω; a pixel belongs to the sub-region
    whose angular interval contains its centre. μ_j is the plain mean over the pixels of sub-region j: on the
    Cartesian pixel grid the ``r dr dθ`` of Eq. 14 is already the pixel's area, and N its pixel count.
    """

    shape: tuple[int, int]
    center: tuple[float, float]
    r_min: float
    r_max: float
    theta_min: float
    theta_max: float
    m: int = 24
    index: NDArray[np.int64] = field(init=False, repr=False)
    counts: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rows, cols = (int(self.shape[0]), int(self.shape[1]))
        if rows < 1 or cols < 1:
            raise ValueError(f"shape must be two positive ints, got {self.shape}")
        if int(self.m) != self.m or self.m < 1:
            raise ValueError(f"m={self.m!r} must be a positive integer")
        if not (0 <= self.r_min < self.r_max):
            raise ValueError(f"need 0 <= r_min < r_max, got r_min={self.r_min}, r_max={self.r_max}")
        if not (-np.pi <= self.theta_min < self.theta_max <= np.pi):
            raise ValueError(
                f"need -π <= theta_min < theta_max <= π, got theta_min={self.theta_min}, "
                f"theta_max={self.theta_max}"
            )
        rr, cc = np.meshgrid(np.arange(rows) + 0.0, np.arange(cols) + 0.0, indexing="ij")
        dy, dx = rr - self.center[0], cc - self.center[1]
        r = np.hypot(dx, dy)
        th = np.arctan2(dx, dy)
        alpha = (self.theta_max - self.theta_min) / self.m
        j = np.floor((th - self.theta_min) / alpha).astype(np.int64)
        inside = (r >= self.r_min) & (r <= self.r_max) & (j >= 0) & (j < self.m)
        idx = np.where(inside, j, -1).ravel()
        counts = np.bincount(idx[idx >= 0], minlength=self.m).astype(np.float64)
        if np.any(counts == 0):
            raise DegenerateInputError(
                f"observation region has empty sub-regions ({int(np.sum(counts == 0))} of {self.m}); "
                "enlarge r_max − r_min or reduce m"
            )
        object.__setattr__(self, "shape", (rows, cols))
        object.__setattr__(self, "index", idx)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "_sel", np.flatnonzero(idx >= 0))
        object.__setattr__(self, "_sel_idx", idx[idx >= 0])

    @property
    def alpha(self) -> float:
        """Central angle α of each sub-region (rad)."""
        return (self.theta_max - self.theta_min) / self.m

    @property
    def centres(self) -> FloatArray:
        """Central angle of each sub-region (rad)."""
        return np.asarray(self.theta_min + (np.arange(self.m) + 0.5) * self.alpha, dtype=np.float64)

    @classmethod
    def for_probe(
        cls, probe: object, r_min: float, r_max: float, m: int = 24, margin: float = 0.0
    ) -> ObservationRegion:
        """Ω on a probe's scan-converted image: radii in metres from the polar centre, the angular range the
        probe's sector minus ``margin`` (rad) on each side; for a linear probe ±atan(width/2 / r_max)."""
        from rus_gym.ultrasound.probes import ProbeGeometry

        if not isinstance(probe, ProbeGeometry):
            raise TypeError(f"probe must be a ProbeGeometry, got {type(probe).__name__}")
        _, _, px = probe.image_extent()
        rc = probe.radius if probe.kind == "convex" else 0.0
        half = probe.sector / 2 if probe.kind != "linear" else float(np.arctan2(probe.width / 2, r_max))
        half -= margin
        if half <= 0:
            raise ValueError(
                f"margin={margin!r} leaves no angular range (half-sector {probe.sector / 2} rad)"
            )
        return cls(
            (probe.out_size, probe.out_size),
            probe.apex_px,
            (r_min + rc) / px,
            (r_max + rc) / px,
            -half,
            half,
            m,
        )

    def means(self, image: ArrayLike) -> tuple[FloatArray, float]:
        """``(μ_j for j = 1…m, μ0)`` of grey values normalised to [0, 1] (uint8 images are divided by 255).

        μ0 is the mean over the whole of Ω (pixel-weighted), the quantity Tang compares with 0.16 and uses for
        the validity threshold σ.
        """
        a = np.asarray(image)
        if a.shape != self.shape:
            raise ValueError(f"image must have shape {self.shape}, got {a.shape}")
        vals = a.ravel()[self._sel]  # type: ignore[attr-defined]
        sums = np.bincount(self._sel_idx, weights=vals, minlength=self.m)  # type: ignore[attr-defined]
        scale = 1.0 / 255.0 if a.dtype == np.uint8 else 1.0
        mu = sums / self.counts * scale
        mu0 = float(sums.sum() / self.counts.sum() * scale)
        return mu, mu0

    def masks(self) -> NDArray[np.bool_]:
        """``(m, rows, cols)`` boolean masks of the sub-regions (Table 1, step 1)."""
        idx = self.index.reshape(self.shape)
        return np.stack([idx == j for j in range(self.m)])


def invalid_sides(mu: ArrayLike, sigma: float) -> tuple[int, int]:
    """``(a, b)`` of Tang Eq. 15: the number of invalid sub-regions (μ_j < σ) on the low-θ side (a) and on the
    high-θ side (b) of the centre line of Ω.

    The paper's "amount of the invalid region adjacent to the center region on both sides" is read as the
    count on either side of the centre; the middle sub-region of an odd ``m`` belongs to neither side.
    ``Φ = K (a − b) α / 2`` then turns the probe away from the darker side.
    """
    m = np.asarray(mu, dtype=np.float64)
    if m.ndim != 1 or m.size < 2:
        raise ValueError(f"mu must be a 1-D array of at least 2 sub-region means, got shape {m.shape}")
    bad = m < float(sigma)
    n = m.size
    return int(bad[: n // 2].sum()), int(bad[(n + 1) // 2 :].sum())


def _stats(img: NDArray[np.float64], mask: ArrayLike, name: str) -> tuple[float, float]:
    mk = np.asarray(mask, dtype=bool)
    if mk.shape != img.shape:
        raise ValueError(f"{name} must have the image's shape {img.shape}, got {mk.shape}")
    if mk.sum() < 2:
        raise DegenerateInputError(f"{name} selects {int(mk.sum())} pixels; need at least 2")
    v = img[mk]
    return float(v.mean()), float(v.std())


def snr_db(image: ArrayLike, target_mask: ArrayLike) -> float:
    """SNR of a region (MORUSS Table 4): ``20 log10(μ_t / σ_t)`` in dB, grey values as given."""
    img = _image(image)
    mu, sd = _stats(img, target_mask, "target_mask")
    if sd == 0:
        return float("inf")
    return float(20.0 * np.log10(max(mu, 1e-12) / sd))


def cnr(image: ArrayLike, target_mask: ArrayLike, background_mask: ArrayLike) -> float:
    """CNR (MORUSS Table 4): ``|μ_t − μ_b| / sqrt(σ_t² + σ_b²)``, dimensionless."""
    img = _image(image)
    mt, st = _stats(img, target_mask, "target_mask")
    mb, sb = _stats(img, background_mask, "background_mask")
    den = np.hypot(st, sb)
    return float(abs(mt - mb) / den) if den > 0 else float("inf")


def target_lut(target: int | Sequence[int] | ArrayLike) -> NDArray[np.bool_]:
    """A 256-entry lookup, True at the target's labels (a target may be several tissues: myocardium and blood
    are the heart)."""
    lut = np.zeros(256, bool)
    lut[np.atleast_1d(np.asarray(target, dtype=np.int64))] = True
    return lut


@dataclass(frozen=True)
class TargetView:
    """How a frame shows its target (from the ground-truth label image)."""

    visibility: float
    """Fraction of the target's imaged cross-section that is coupled, in view and not shadowed, in [0, 1]."""
    angle: float
    """Angle (rad) at the image apex between the probe axis (image down) and the target's centroid, positive
    towards +col; NaN when the target is not in the image or no apex was given."""
    centring: float
    """``max(0, 1 − |angle| / half_sector)``; 0 without the target (or without ``half_sector``)."""
    area_px: int
    """Target pixels in the frame."""
    visible_px: int
    """Of those, the ones coupled, in view and not shadowed."""


def target_view(
    labels: ArrayLike,
    visible: ArrayLike,
    target: int | Sequence[int] | NDArray[np.bool_],
    apex: tuple[float, float] | None = None,
    half_sector: float | None = None,
) -> TargetView:
    """The target's visibility, centroid angle and centring in one frame — the one implementation the envs'
    rewards, their info and :func:`target_visibility` share.

    ``target``: a label, several labels, or a :func:`target_lut`. ``apex``: the polar centre (row, col) of the
    image. The centroid comes from integer moments over the target's pixel count, which gives the same float64
    means as ``np.nonzero``'s indices without building them.
    """
    lab = np.asarray(labels)
    vis = np.asarray(visible, dtype=bool)
    if lab.shape != vis.shape or lab.ndim != 2:
        raise ValueError(f"labels {lab.shape} and visible {vis.shape} must be 2-D images of the same shape")
    if isinstance(target, np.ndarray) and target.dtype == bool:
        lut = target
    else:
        lut = target_lut(target)
    tgt = lut[lab] if lab.dtype == np.uint8 else np.isin(lab, np.flatnonzero(lut))
    rows = tgt.sum(axis=1)
    n = int(rows.sum())
    if n == 0:
        return TargetView(0.0, float("nan"), 0.0, 0, 0)
    seen = (tgt & vis).sum()
    visibility = float(seen / n)
    angle, centring = float("nan"), 0.0
    if apex is not None:
        cols = tgt.sum(axis=0)
        r_mean = float(int(rows @ np.arange(rows.size))) / n
        c_mean = float(int(cols @ np.arange(cols.size))) / n
        angle = float(np.arctan2(c_mean - apex[1], r_mean - apex[0]))
        if half_sector is not None:
            centring = max(0.0, 1.0 - abs(angle) / half_sector)
    return TargetView(visibility, angle, centring, n, int(seen))


def target_visibility(
    labels: ArrayLike,
    visible: ArrayLike,
    target: int | Sequence[int],
    section_labels: ArrayLike | None = None,
    pixel_ratio: float = 1.0,
) -> float:
    """Fraction of the target's true cross-section that is imaged and not shadowed, in [0, 1].

    Args:
        labels: the frame's ground-truth labels (``Frame.labels``).
        visible: the frame's not-shadowed, coupled, in-view mask (``Frame.visible``).
        target: the target tissue label (or labels).
        section_labels: labels of the whole image plane (``Simulator.plane_labels``), to count the parts of
            the cross-section outside the field of view; default ``labels`` (only the imaged part counts, as
            :func:`target_view`).
        pixel_ratio: area of a ``section_labels`` pixel over that of a ``labels`` pixel.

    Returns 0 when the plane does not cut the target.
    """
    view = target_view(labels, visible, target)
    if section_labels is None:
        return view.visibility
    total = float(np.isin(np.asarray(section_labels), np.atleast_1d(target)).sum())
    total *= check_range("pixel_ratio", pixel_ratio, 1e-6, 1e6)
    if total == 0:
        return 0.0
    return float(min(view.visible_px / total, 1.0))


def target_centring_angle(labels: ArrayLike, target: int | Sequence[int], center: tuple[float, float]) -> float:
    """Angle (rad) at the polar ``center`` (row, col) between the probe axis (image down) and the target's
    centroid, positive towards +col; NaN when the target is not in the image (:func:`target_view`)."""
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise ValueError(f"labels must be 2-D, got shape {lab.shape}")
    return target_view(lab, np.ones(lab.shape, bool), target, apex=center).angle


def confidence_map(
    beam: ArrayLike, coupling: ArrayLike | None = None, beta: float = 4.0, gamma: float = 0.5
) -> FloatArray:
    """Confidence in [0, 1] of each beam-space sample ``(n_lines, n_samples)``.

    ``C(l, s) = c_l · exp(−γ s/S − β Σ_{s' < s} I(l, s')² / S)`` with ``I`` the grey value in [0, 1]: like the
    random-walk confidence of Karamalis et al. 2012, confidence is lost with depth (γ) and behind strong
    echoes (β), and it is zero on scanlines whose first 5 % of samples carry no signal or whose coupling is 0.
    """
    b = _image(beam, "beam")
    n_l, n_s = b.shape
    e = b**2
    acc = np.cumsum(e, axis=1) - e
    s = np.arange(n_s) / n_s
    c = np.exp(-gamma * s[None, :] - beta * acc / n_s)
    head = b[:, : max(1, n_s // 20)].mean(axis=1)
    alive = (head > 2.0 / 255.0).astype(np.float64)
    if coupling is not None:
        cp = np.asarray(coupling, dtype=np.float64)
        if cp.shape != (n_l,):
            raise ValueError(f"coupling must have shape ({n_l},), got {cp.shape}")
        alive = alive * cp
    return np.asarray(c * alive[:, None])


def quality_score(beam: ArrayLike, coupling: ArrayLike | None = None) -> float:
    """Scalar image quality in [0, 1]: the mean of :func:`confidence_map` weighted by the grey value —
    high when the sector is coupled, bright and not shadowed."""
    b = _image(beam, "beam")
    c = confidence_map(b, coupling)
    return float(np.mean(c * np.sqrt(np.clip(b, 0, 1))))
