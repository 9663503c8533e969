"""eval.stats: bootstrap means, intervals and (paired) differences."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eval.stats import (
    Estimate,
    bootstrap_difference,
    bootstrap_mean,
    finite,
    mean_or_none,
    paired_differences,
)


def test_constant_sample_has_degenerate_interval():
    est = bootstrap_mean([2.5] * 7)
    assert est == Estimate(2.5, 2.5, 2.5, 7)
    assert est.as_dict() == {"mean": 2.5, "ci95": [2.5, 2.5], "n": 7}


def test_empty_and_non_finite_values_are_dropped():
    assert bootstrap_mean([]) == Estimate(None, None, None, 0)
    assert bootstrap_mean([math.nan, math.inf]) == Estimate(None, None, None, 0)
    est = bootstrap_mean([1.0, math.nan, 3.0, -math.inf])
    assert est.mean == 2.0 and est.n == 2
    assert 1.0 <= est.lo <= 2.0 <= est.hi <= 3.0
    assert finite([True, False, np.nan]).tolist() == [1.0, 0.0]
    assert mean_or_none([math.nan]) is None
    assert mean_or_none([1, 2, math.nan]) == 1.5


def test_interval_matches_normal_theory_for_a_large_sample():
    x = np.random.default_rng(1).normal(3.0, 2.0, 400)
    est = bootstrap_mean(x, n_resamples=4000, seed=5)
    half = 1.96 * x.std(ddof=1) / math.sqrt(x.size)
    assert est.mean == pytest.approx(x.mean())
    assert est.lo == pytest.approx(x.mean() - half, abs=0.15 * half)
    assert est.hi == pytest.approx(x.mean() + half, abs=0.15 * half)


def test_coverage_is_near_nominal():
    rng = np.random.default_rng(123)
    hits = 0
    trials = 200
    for i in range(trials):
        est = bootstrap_mean(rng.normal(0.0, 1.0, 40), n_resamples=1000, seed=i)
        hits += est.lo <= 0.0 <= est.hi
    assert 0.86 <= hits / trials <= 0.99


def test_fixed_seed_is_reproducible_and_seed_matters():
    x = np.random.default_rng(0).exponential(1.0, 25)
    assert bootstrap_mean(x, seed=3) == bootstrap_mean(x, seed=3)
    assert bootstrap_mean(x, seed=3) != bootstrap_mean(x, seed=4)
    narrow = bootstrap_mean(x, confidence=0.5)
    wide = bootstrap_mean(x, confidence=0.99)
    assert wide.lo < narrow.lo < narrow.hi < wide.hi


def test_paired_differences_use_common_finite_keys_in_order():
    keys, d = paired_differences(
        {"a": 3.0, "b": 5.0, "c": 1.0, "d": math.nan}, {"c": 0.5, "a": 1.0, "d": 2.0}
    )
    assert keys == ["a", "c"]
    assert d.tolist() == [2.0, 0.5]


def test_pairing_removes_shared_subject_variance():
    rng = np.random.default_rng(7)
    subject_effect = rng.normal(0.0, 10.0, 30)
    base = {(s, 0): subject_effect[s] + rng.normal(0, 0.1) for s in range(30)}
    pol = {(s, 0): subject_effect[s] + 1.0 + rng.normal(0, 0.1) for s in range(30)}
    paired = bootstrap_difference(pol, base)
    assert paired.paired and paired.n == 30
    assert paired.diff_mean == pytest.approx(1.0, abs=0.1)
    assert 0.0 < paired.lo < 1.0 < paired.hi < 2.0
    # The same samples under disjoint keys: unpaired, the subject variance swamps the effect.
    unpaired = bootstrap_difference({("x", k): v for k, v in pol.items()}, base)
    assert not unpaired.paired
    assert unpaired.diff_mean == pytest.approx(paired.diff_mean)
    assert unpaired.lo < 0.0 < unpaired.hi
    assert (unpaired.hi - unpaired.lo) > 10 * (paired.hi - paired.lo)


def test_difference_without_data_is_none():
    d = bootstrap_difference({"a": math.nan}, {"b": 1.0})
    assert (d.diff_mean, d.lo, d.hi, d.n) == (None, None, None, 0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_resamples": 0}, "n_resamples=0"),
        ({"confidence": 1.5}, "confidence=1.5"),
        ({"n_resamples": 2.5}, "n_resamples=2.5"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        bootstrap_mean([1.0, 2.0], **kwargs)
    with pytest.raises(ValueError, match=match):
        bootstrap_difference({"a": 1.0}, {"a": 2.0}, **kwargs)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.floats(min_value=-1e6, max_value=1e6), min_size=1, max_size=30))
def test_interval_always_brackets_the_mean(values):
    est = bootstrap_mean(values, n_resamples=200)
    assert est.n == len(values)
    assert min(values) <= est.lo <= est.mean <= est.hi <= max(values)
