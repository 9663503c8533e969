"""training.bench registers its throughput benchmarks (they are run by ``python -m rus_gym.bench``)."""

from __future__ import annotations

import gymnasium as gym

from rus_gym.bench import registry


def test_ppo_throughput_benchmarks_are_registered() -> None:
    import training.bench  # noqa: F401

    names = registry()
    assert names["training.Pendulum-v1.ppo_steps_per_s"].unit == "1/s"
    assert names["training.UltrasoundExtractor.samples_per_s"].unit == "1/s"
    assert ("training.RusCardiac-v0.ppo_steps_per_s" in names) == ("RusCardiac-v0" in gym.registry)
