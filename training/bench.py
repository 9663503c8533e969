"""Training throughput: ``training.<env id>.ppo_steps_per_s`` — PPO env steps per second of wall time with
2 SubprocVecEnv workers, rollout collection and the PPO update included, with the env's shipped PPO
hyperparameters (``training/hyperparams/ppo.yml``; obs mode: the env's default, all train subjects, so it
includes building new subjects). ``training.RusCardiac-v0.features.ppo_steps_per_s``: the shipped agent's
configuration (features, a small subject pool already built).

Registered for Pendulum-v1 and, when ``import rus_gym`` has registered it, RusCardiac-v0.

``training.UltrasoundExtractor.samples_per_s`` — forward + backward passes of the dict-observation
extractor (1×128×128 image + 16 features, batch 64, one torch thread), against SB3's NatureCNN
(the default CNN of CombinedExtractor) on the same image measured in the same run.

Run: ``python -m rus_gym.bench --only training.``
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.torch_layers import NatureCNN

import rus_gym  # noqa: F401  (registers the suite's env ids)
from policies.extractors import UltrasoundExtractor
from rus_gym.bench import Reference, Result, median_time, register

from .config import algo_class, load_hyperparams
from .envs import make_vec_env, obs_mode_of, split_env_kwargs, wrap_normalize

N_WORKERS = 2


def ppo_steps_per_s(
    env_id: str, n_workers: int = N_WORKERS, repeat: int = 3, env_kwargs: dict[str, Any] | None = None
) -> Result:
    """Median env steps per second of ``PPO.learn`` over ``repeat`` rollout+update cycles."""
    torch.set_num_threads(1)
    kwargs = dict(env_kwargs or {})
    hp = load_hyperparams("ppo", env_id, obs_mode_of(env_id, kwargs))
    venv = wrap_normalize(
        make_vec_env(env_id, split_env_kwargs(env_id, kwargs, "train"), n_workers, seed=0, vec="subproc"),
        hp,
        training=True,
    )
    try:
        model = algo_class("ppo")(
            hp.policy,
            venv,
            policy_kwargs=hp.resolved_policy_kwargs(),
            seed=0,
            device="cpu",
            verbose=0,
            **hp.resolved_algo_kwargs(),
        )
        steps = int(model.n_steps) * n_workers  # type: ignore[attr-defined]
        seconds = median_time(lambda: model.learn(steps, reset_num_timesteps=False), warmup=1, repeat=repeat)
    finally:
        venv.close()
    return Result(
        steps / seconds, extra={"n_workers": n_workers, "steps_per_update": steps, "policy": hp.policy}
    )


@register("training.UltrasoundExtractor.samples_per_s", unit="1/s")
def extractor_samples_per_s(batch: int = 64) -> Result:
    """UltrasoundExtractor forward+backward samples/s on 1×128×128 + 16 features (ref: NatureCNN)."""
    torch.set_num_threads(1)
    image = gym.spaces.Box(0, 255, (1, 128, 128), np.uint8)
    space = gym.spaces.Dict({"image": image, "features": gym.spaces.Box(-np.inf, np.inf, (16,), np.float32)})
    gen = torch.Generator().manual_seed(0)
    obs = {
        "image": torch.rand(batch, 1, 128, 128, generator=gen),
        "features": torch.randn(batch, 16, generator=gen),
    }
    ours, nature = UltrasoundExtractor(space), NatureCNN(image, features_dim=128)

    def ours_step() -> None:
        ours(obs).sum().backward()

    def nature_step() -> None:
        nature(obs["image"]).sum().backward()

    t_ours = median_time(ours_step, warmup=2, repeat=7)
    t_nature = median_time(nature_step, warmup=2, repeat=7)
    return Result(
        batch / t_ours,
        reference=Reference("NatureCNN (SB3), image only", batch / t_nature, "1/s"),
        extra={"batch": batch, "features_dim": ours.features_dim},
    )


def _register(env_id: str) -> Callable[[], Result]:
    def bench() -> Result:
        return ppo_steps_per_s(env_id)

    bench.__doc__ = f"PPO training env steps/s on {env_id} with {N_WORKERS} SubprocVecEnv workers."
    return register(f"training.{env_id}.ppo_steps_per_s", unit="1/s")(bench)  # type: ignore[return-value]


for _env_id in ("Pendulum-v1", "RusCardiac-v0"):
    if _env_id in gym.registry:
        _register(_env_id)


@register("training.RusCardiac-v0.features.ppo_steps_per_s", unit="1/s")
def cardiac_features_ppo_steps_per_s() -> Result:
    """PPO training env steps/s on RusCardiac-v0 as the shipped agent trained: features, 2 workers, train
    subjects 0 and 1 (built during the warm-up cycle, as a run's subject pool is after its first episodes)."""
    return ppo_steps_per_s("RusCardiac-v0", env_kwargs={"obs_mode": "features", "subjects": [0, 1]})
