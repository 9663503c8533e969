"""Bootstrap means, confidence intervals and paired differences for evaluation reports.

All intervals are percentile bootstrap intervals (Efron & Tibshirani 1993, §13.3): resample the episodes
with replacement ``n_resamples`` times, take the mean of each resample, and report the
``(1 − confidence)/2`` and ``(1 + confidence)/2`` quantiles of those means. The resampling generator is
seeded explicitly, so the same inputs always give the same interval.

Non-finite values (NaN, ±inf — e.g. ``force_rmse`` of an env that reports no force) are dropped before
anything is computed; with no finite value left the mean and both bounds are ``None``.

A comparison of a policy with a baseline is *paired* when both were run on the same episode keys
(``(subject, seed)``): the differences per key are bootstrapped, which removes the subject-to-subject
variance both share. Without common keys the two samples are resampled independently and the
difference of their means is reported.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from rus_gym.errors import check_range

DEFAULT_RESAMPLES = 5000
DEFAULT_CONFIDENCE = 0.95
DEFAULT_SEED = 0


@dataclass(frozen=True)
class Estimate:
    """A sample mean with its bootstrap confidence interval; ``None`` fields when there was no data."""

    mean: float | None
    lo: float | None
    hi: float | None
    n: int

    def as_dict(self) -> dict[str, object]:
        """The results.json form: ``{"mean": m, "ci95": [lo, hi], "n": n}``."""
        return {"mean": self.mean, "ci95": [self.lo, self.hi], "n": self.n}


@dataclass(frozen=True)
class Difference:
    """Mean difference ``policy − baseline`` with its bootstrap confidence interval."""

    diff_mean: float | None
    lo: float | None
    hi: float | None
    n: int
    paired: bool


def finite(values: ArrayLike) -> np.ndarray:
    """Return the finite entries of ``values`` as a flat float64 array (booleans count as 0/1)."""
    a = np.asarray(values, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


def _check_args(n_resamples: int, confidence: float) -> None:
    if int(n_resamples) != n_resamples or n_resamples < 1:
        raise ValueError(f"n_resamples={n_resamples!r} is invalid; allowed: an integer >= 1")
    check_range("confidence", confidence, 1e-9, 1.0 - 1e-9)


def _resampled_means(a: np.ndarray, rng: np.random.Generator, n_resamples: int) -> np.ndarray:
    """Means of ``n_resamples`` bootstrap resamples of ``a``, in chunks to bound memory."""
    n = a.size
    out = np.empty(n_resamples)
    chunk = max(1, 2_000_000 // n)
    for start in range(0, n_resamples, chunk):
        stop = min(n_resamples, start + chunk)
        idx = rng.integers(0, n, size=(stop - start, n))
        out[start:stop] = a[idx].mean(axis=1)
    return out


def _interval(means: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def bootstrap_mean(
    values: ArrayLike,
    *,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = DEFAULT_SEED,
) -> Estimate:
    """Mean of the finite ``values`` and its percentile-bootstrap confidence interval.

    One finite value gives the degenerate interval ``[x, x]``; none gives ``Estimate(None, None, None, 0)``.
    """
    _check_args(n_resamples, confidence)
    a = finite(values)
    if a.size == 0:
        return Estimate(None, None, None, 0)
    mean = float(a.mean())
    if a.size == 1 or np.all(a == a[0]):
        return Estimate(mean, mean, mean, int(a.size))
    rng = np.random.default_rng(seed)
    lo, hi = _interval(_resampled_means(a, rng, int(n_resamples)), confidence)
    # Quantiles of floating-point means can miss the sample mean by an ulp; keep lo <= mean <= hi.
    return Estimate(mean, min(lo, mean), max(hi, mean), int(a.size))


def paired_differences(
    values: Mapping[Hashable, float], baseline: Mapping[Hashable, float]
) -> tuple[list[Hashable], np.ndarray]:
    """Keys present in both mappings with finite values on both sides, and ``values[k] − baseline[k]``.

    Keys keep the order of ``values``.
    """
    keys: list[Hashable] = []
    diffs: list[float] = []
    for k, v in values.items():
        if k not in baseline:
            continue
        d = float(v) - float(baseline[k])
        if math.isfinite(d):
            keys.append(k)
            diffs.append(d)
    return keys, np.asarray(diffs, dtype=np.float64)


def bootstrap_difference(
    values: Mapping[Hashable, float],
    baseline: Mapping[Hashable, float],
    *,
    n_resamples: int = DEFAULT_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int = DEFAULT_SEED,
) -> Difference:
    """Mean of ``values − baseline`` with a bootstrap confidence interval, paired when keys are shared.

    ``values`` and ``baseline`` map an episode key (e.g. ``(subject, seed)``) to a metric. If at least one
    key has finite values on both sides, the per-key differences are bootstrapped (paired); otherwise
    both samples are resampled independently and the interval is that of the difference of means.
    """
    _check_args(n_resamples, confidence)
    _, d = paired_differences(values, baseline)
    if d.size > 0:
        est = bootstrap_mean(d, n_resamples=n_resamples, confidence=confidence, seed=seed)
        return Difference(est.mean, est.lo, est.hi, est.n, paired=True)
    a, b = finite(list(values.values())), finite(list(baseline.values()))
    if a.size == 0 or b.size == 0:
        return Difference(None, None, None, 0, paired=False)
    rng = np.random.default_rng(seed)
    means = _resampled_means(a, rng, int(n_resamples)) - _resampled_means(b, rng, int(n_resamples))
    diff = float(a.mean() - b.mean())
    lo, hi = _interval(means, confidence)
    return Difference(diff, min(lo, diff), max(hi, diff), int(min(a.size, b.size)), paired=False)


def mean_or_none(values: Iterable[float]) -> float | None:
    """Mean of the finite values, or ``None`` when there is none."""
    a = finite(list(values))
    return float(a.mean()) if a.size else None
