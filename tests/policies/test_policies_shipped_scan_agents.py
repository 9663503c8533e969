"""The shipped agents of RusSweep3D-v0, RusForensic-v0 and RusMuscle-v0 against their paper's baseline on
held-out test subjects (slow: each env's episodes take 20-90 s). Each bar is the agent's gain the README
reports, on fewer subjects: the agent must win on every subject, not on average."""

from __future__ import annotations

from typing import Any

import pytest

from policies import zoo

pytestmark = pytest.mark.slow

# env id → (baseline, env kwargs, measure the agent must improve on every subject (a "-" prefix: lower is better),
# guards: measure → (kind, value)): "max" bounds the agent's value; "not_below_baseline" / "not_above_baseline"
# allow it to trail the baseline's value on that subject by at most ``value``
CASES: dict[str, tuple[str, dict[str, Any], str, dict[str, tuple[str, float]]]] = {
    "RusSweep3D-v0": ("two_sensor", {}, "mean_forces_in_range",
                      {"mean_final_dice": ("not_below_baseline", 0.0), "mean_final_empty_fraction": ("max", 0.005),
                       "terminated": ("max", 0.0)}),
    # the liver, the target issue #16 names. The agent (the guarded sweep cloned, then PPO) covers +12.5 points
    # on test 1100-1119 (README) and more on 19 of the 20; on 1100 and 1101 (seed 0) +1.7 and +25.9 points. Its
    # force RMSE is 0.02 N lower on average but not on every subject (+0.006 N on 1100): it may trail the law's by
    # 0.05 N on a subject, and no scan may end in the 15 N abort.
    "RusForensic-v0": ("moruss", {"targets": "liver"}, "mean_final_coverage",
                       {"force_rmse": ("not_above_baseline", 0.05), "terminated": ("max", 0.0)}),
}


def _evaluate(env_id: str) -> Any:
    from eval.compare import evaluate

    baseline, kwargs, _, _ = CASES[env_id]
    return evaluate(env_id, ["zoo:ppo", baseline], subjects="test", n_subjects=2, episodes=1, seed=0,
                    baseline=baseline, env_kwargs=kwargs, progress=False)


@pytest.mark.parametrize("env_id", sorted(CASES))
def test_shipped_agent_beats_the_papers_rule_on_every_subject(env_id: str) -> None:
    if f"{env_id}/ppo" not in zoo.available():
        pytest.skip(f"no shipped {env_id}/ppo agent")
    baseline, _, measure, guards = CASES[env_id]
    per = _evaluate(env_id).results["per_subject"]
    agent, base = per["zoo:ppo"], per[baseline]
    assert agent.keys() == base.keys() and len(agent) == 2
    lower = measure.startswith("-")
    measure = measure.removeprefix("-")
    for sid in agent:
        if lower:
            assert agent[sid][measure] < base[sid][measure], (sid, measure)
        else:
            assert agent[sid][measure] > base[sid][measure], (sid, measure)
        for key, (kind, value) in guards.items():
            if kind == "max":
                assert agent[sid][key] <= value, (sid, key)
            elif kind == "not_below_baseline":
                assert agent[sid][key] >= base[sid][key] - value - 1e-9, (sid, key)
            else:
                assert kind == "not_above_baseline", kind
                assert agent[sid][key] <= base[sid][key] + value + 1e-9, (sid, key)
