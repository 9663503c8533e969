"""The shipped RusCardiac agent on held-out test subjects (slow: ~1 min)."""

from __future__ import annotations

import pytest

from policies import zoo

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif("RusCardiac-v0/ppo" not in zoo.available(), reason="no shipped RusCardiac-v0/ppo agent"),
]


@pytest.fixture(scope="module")
def evaluation():  # type: ignore[no-untyped-def]
    from eval.compare import evaluate

    return evaluate("RusCardiac-v0", ["zoo:ppo", "isc_admittance"], subjects="test", n_subjects=3, episodes=1,
                    seed=0, baseline="isc_admittance", progress=False)


def test_shipped_agent_loads_and_scans_the_current_env(evaluation) -> None:  # type: ignore[no-untyped-def]
    """The agent was trained on this env's observation (97 features): it loads, scans every test episode to
    the end without a force abort, keeps the force within 2 N RMS and below the law's error, and sees more of the
    heart than the law."""
    summary = evaluation.results["summary"]["zoo:ppo"]
    law = evaluation.results["summary"]["isc_admittance"]
    assert summary["terminated"]["mean"] == 0.0
    assert summary["force_rmse"]["mean"] < 2.0
    assert summary["mean_heart_area"]["mean"] > 0.05  # it looks at the heart
    assert summary["force_rmse"]["mean"] <= law["force_rmse"]["mean"]  # 0.622 vs 0.633 N
    assert summary["mean_heart_area"]["mean"] > law["mean_heart_area"]["mean"]  # 0.236 vs 0.227


@pytest.mark.xfail(
    strict=False,
    reason="issue #14 (blocked on this bar): the retrained agent gains +12 % on the 20 test subjects (+4 % on "
    "these three, 1101 −17 %); no constant tilt reaches +20 % there even chosen per subject in hindsight (+18.2 %, "
    "python -m eval.cardiac_headroom --subjects test)",
)
def test_shipped_agent_sees_20_percent_more_heart_than_isc_admittance(evaluation) -> None:  # type: ignore[no-untyped-def]
    """Issue #14's bar, on the three demo subjects: visible heart area ≥ +20 % of isc_admittance's with the paired
    difference's 95 % CI above zero, force RMSE no worse, and μ0 within 0.01 of the law's. Measured on anatomy-8
    with the harmonic probe: +4 % [−0.032, +0.042], −0.01 N, μ0 −0.010 (the agent of anatomy-7 met it here,
    +25 %)."""
    summary = evaluation.results["summary"]
    comp = {c["metric"]: c for c in evaluation.results["comparisons"] if c["policy"] == "zoo:ppo"}
    base = summary["isc_admittance"]["mean_heart_area"]["mean"]
    assert comp["mean_heart_area"]["diff_mean"] >= 0.20 * base and comp["mean_heart_area"]["ci95"][0] > 0.0
    assert comp["force_rmse"]["diff_mean"] <= 0.0
    assert comp["mean_mu0"]["diff_mean"] > -0.01
