"""The shipped RusCardiac agent against the paper's system on held-out test subjects (slow: ~1 min)."""

from __future__ import annotations

import pytest

from policies import zoo


@pytest.mark.slow
@pytest.mark.skipif("RusCardiac-v0/ppo" not in zoo.available(), reason="no shipped RusCardiac-v0/ppo agent")
def test_shipped_cardiac_agent_beats_isc_admittance_on_test_subjects() -> None:
    """Issue target on three test subjects: mean μ0 at least 10 % above isc_admittance with the paired
    difference's 95 % CI above zero, and force RMSE no worse."""
    from eval.compare import evaluate

    ev = evaluate("RusCardiac-v0", ["zoo:ppo", "isc_admittance"], subjects="test", n_subjects=3, episodes=1,
                  seed=0, baseline="isc_admittance", progress=False)
    summary = ev.results["summary"]
    comp = {c["metric"]: c for c in ev.results["comparisons"] if c["policy"] == "zoo:ppo"}
    base_mu0 = summary["isc_admittance"]["mean_mu0"]["mean"]
    assert comp["mean_mu0"]["diff_mean"] >= 0.10 * base_mu0, (comp["mean_mu0"], base_mu0)
    assert comp["mean_mu0"]["ci95"][0] > 0.0, comp["mean_mu0"]
    assert comp["force_rmse"]["diff_mean"] <= 0.0, comp["force_rmse"]
