"""Behaviour cloning before RL: ``python -m training.train … --bc-expert SPEC --bc-timesteps N``.

A new run first drives its own training envs with the expert ``SPEC`` (any policy spec of
:mod:`policies.registry`: a scripted law such as ``scripted:fan_sweep``, a baseline, ``zoo:ALGO`` or a model
``.zip``) for ``N`` env steps, through the run's ``VecNormalize``, so the normaliser's statistics are those the
RL phase continues from. It then fits the fresh policy to the expert by regression of its deterministic action
on the expert's (mean squared error; a random tenth of the steps held out, neighbours of training steps, so
the held-out error is a fit check rather than a generalisation estimate), and, for PPO, fits the value head to
the discounted normalised returns of the expert's episodes, so that the first policy-gradient updates do not
start from a random critic (Rajeswaran et al. 2018, "DAPG": BC initialisation, then policy gradient). The
exploration noise stays the hyperparameters' ``log_std_init``.

The cloned policy is saved as ``DIR/bc_model.zip`` (+ ``bc_vecnormalize.pkl``; evaluate it with
``eval.compare --policies DIR/bc_model.zip``) and the record — expert, steps, the expert's episode returns, the
held-out action error, wall time — as ``DIR/bc.json``. The time counts into the run's ``train_time_s``. The RL
phase's step count starts at 0 after it; a run interrupted during cloning has no checkpoint, so start it again.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["Demonstrations", "behaviour_clone", "collect", "discounted_returns", "fit"]


@dataclass
class Demonstrations:
    """``T`` steps of ``n`` envs: the observations the policy sees (normalised), the expert's actions, the
    rewards the learner sees (normalised) and the episode ends, each ``(T, n, …)``; ``episode_returns``: the raw
    (unnormalised) returns of the expert's finished episodes."""

    obs: NDArray[np.float32]
    actions: NDArray[np.float32]
    rewards: NDArray[np.float64]
    dones: NDArray[np.bool_]
    episode_returns: list[float]


def collect(env: Any, expert: Any, n_steps: int) -> Demonstrations:
    """Run ``expert`` on the VecEnv ``env`` for ``n_steps`` env steps in all (rounded up to whole vector steps).

    The expert sees the raw observation. A ``VecNormalize`` updates its statistics on the way (as the RL phase
    would), and the observations and rewards are recorded normalised with its final statistics, so that every
    recorded step is what the policy sees after cloning. Actions are clipped to the action space."""
    import gymnasium as gym

    if not (isinstance(n_steps, int) and not isinstance(n_steps, bool) and n_steps > 0):
        raise ValueError(f"bc_timesteps={n_steps!r}; allowed: a positive number of env steps")
    if not isinstance(env.observation_space, gym.spaces.Box):
        raise ValueError(f"behaviour cloning records Box observations; the env has {env.observation_space}; "
                         "allowed: obs_mode 'features' (or 'image')")
    low, high = env.action_space.low, env.action_space.high
    n = env.num_envs
    T = -(-n_steps // n)
    norm = hasattr(env, "get_original_obs")
    obs = env.reset()
    raw = env.get_original_obs() if norm else obs
    rec_obs, rec_act, rec_rew, rec_done, returns = [], [], [], [], []
    running = np.zeros(n)
    for _ in range(T):
        act, _ = expert.predict(raw, deterministic=True)
        act = np.clip(np.asarray(act, dtype=np.float32).reshape(n, -1), low, high)
        if not np.all(np.isfinite(act)):
            raise ValueError(f"the expert returned a non-finite action {act!r}; allowed: finite actions")
        rec_obs.append(np.array(raw, dtype=np.float32))
        rec_act.append(act)
        obs, rew, done, _ = env.step(act)
        raw = env.get_original_obs() if norm else obs
        rec_rew.append(np.array(env.get_original_reward() if norm else rew, dtype=np.float64).reshape(n))
        rec_done.append(np.asarray(done, dtype=bool).reshape(n))
        running += rec_rew[-1]
        returns += [float(r) for r in running[rec_done[-1]]]
        running[rec_done[-1]] = 0.0
    obs_arr, rew_arr = np.stack(rec_obs), np.stack(rec_rew)
    if norm:
        obs_arr = np.asarray(env.normalize_obs(obs_arr), dtype=np.float32)
        rew_arr = np.asarray(env.normalize_reward(rew_arr), dtype=np.float64)
    return Demonstrations(obs_arr, np.stack(rec_act), rew_arr, np.stack(rec_done), returns)


def discounted_returns(rewards: NDArray[np.float64], dones: NDArray[np.bool_], gamma: float) -> NDArray[np.float64]:
    """``G_t = r_t + γ·G_{t+1}`` within each env's episodes (``(T, n)`` arrays; an episode ends where ``dones``);
    the unfinished tail bootstraps from 0."""
    g = np.zeros_like(rewards, dtype=np.float64)
    running = np.zeros(rewards.shape[1])
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = rewards[t] + gamma * running * (~dones[t])
        g[t] = running
    return g


def _batches(n: int, batch_size: int, rng: np.random.Generator) -> list[NDArray[np.int64]]:
    idx = rng.permutation(n)
    return [idx[i:i + batch_size] for i in range(0, n, batch_size)]


def fit(
    model: Any,
    demos: Demonstrations,
    epochs: int = 30,
    batch_size: int = 256,
    lr: float = 1e-3,
    gamma: float = 0.99,
    seed: int = 0,
) -> dict[str, Any]:
    """Fit ``model.policy``'s deterministic action to the expert's (and a PPO/A2C value head to the discounted
    returns, the tail of ``1/(1−γ)`` steps of each env left out); returns the held-out action errors."""
    import torch

    policy = model.policy
    T, n = demos.actions.shape[:2]
    obs = demos.obs.reshape(T * n, *demos.obs.shape[2:])
    act = demos.actions.reshape(T * n, -1)
    rng = np.random.default_rng(seed)
    order = rng.permutation(T * n)
    n_val = max(int(0.1 * T * n), 1) if T * n >= 10 else 0
    val, train = order[:n_val], order[n_val:]
    values = hasattr(policy, "predict_values")
    if values:
        horizon = int(min(np.ceil(1.0 / max(1.0 - gamma, 1e-6)), T // 2))
        g = discounted_returns(demos.rewards, demos.dones, gamma)
        g_mask = np.zeros((T, n), dtype=bool)
        g_mask[: T - horizon] = True
        g = g.reshape(-1)
        g_ok = g_mask.reshape(-1)
    params = list(policy.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    t_obs = torch.as_tensor(obs, dtype=torch.float32)
    t_act = torch.as_tensor(act, dtype=torch.float32)

    def action_of(i: NDArray[np.int64]) -> Any:
        return policy._predict(t_obs[i], deterministic=True).reshape(len(i), -1)

    history = []
    policy.set_training_mode(True)
    for _ in range(epochs):
        losses = []
        for b in _batches(len(train), batch_size, rng):
            i = train[b]
            loss = ((action_of(i) - t_act[i]) ** 2).mean()
            if values:
                ok = i[g_ok[i]]
                if len(ok):
                    v = policy.predict_values(t_obs[ok]).reshape(-1)
                    loss = loss + 0.5 * ((v - torch.as_tensor(g[ok], dtype=torch.float32)) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 0.5)
            opt.step()
            losses.append(loss.item())
        history.append(float(np.mean(losses)))
    policy.set_training_mode(False)
    with torch.no_grad():
        err = (action_of(val) - t_act[val]).numpy() if n_val else np.zeros((0, act.shape[1]))
    return {
        "epochs": epochs,
        "train_loss": history,
        "val_steps": int(n_val),
        "val_action_rmse": [float(x) for x in np.sqrt(np.mean(err**2, axis=0))] if n_val else None,
        "expert_action_sd": [float(x) for x in act.std(axis=0)],
    }


def behaviour_clone(
    model: Any, env: Any, expert: Any, n_steps: int, out: str | Path, expert_spec: str, epochs: int = 30
) -> dict[str, Any]:
    """Collect, fit, save ``bc_model.zip`` / ``bc_vecnormalize.pkl`` / ``bc.json`` in ``out`` (module docstring);
    returns the record."""
    t0 = time.perf_counter()
    demos = collect(env, expert, n_steps)
    t1 = time.perf_counter()
    gamma = float(getattr(model, "gamma", 0.99))
    record: dict[str, Any] = {"expert": expert_spec, "steps": int(demos.actions.shape[0] * demos.actions.shape[1])}
    record.update(fit(model, demos, epochs=epochs, gamma=gamma, seed=int(getattr(model, "seed", 0) or 0)))
    record["expert_episodes"] = len(demos.episode_returns)
    record["expert_mean_return"] = float(np.mean(demos.episode_returns)) if demos.episode_returns else None
    record["collect_s"] = t1 - t0
    record["wall_s"] = time.perf_counter() - t0
    out = Path(out)
    model.save(out / "bc_model.zip")
    if (vecnorm := model.get_vec_normalize_env()) is not None:
        vecnorm.save(str(out / "bc_vecnormalize.pkl"))
    (out / "bc.json").write_text(json.dumps(record, indent=2))
    return record
