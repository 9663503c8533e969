"""Train an SB3 agent on a registered Gymnasium env: ``python -m training.train``.

Example::

    python -m training.train --algo ppo --env RusCardiac-v0 --env-kwargs obs_mode:dict \\
        --timesteps 200000 --n-envs 2 --seed 0 --out runs/cardiac-ppo
    python -m training.train --resume runs/cardiac-ppo          # after Ctrl-C / SIGTERM / a crash
    python -m training.train --algo ppo --env RusCardiac-v0 --n-envs 8 --backend ray --address auto \\
        --timesteps 2000000 --out runs/cardiac-ppo-ray            # the envs in Ray actors on a cluster

The run directory ``DIR`` holds

- ``config.yaml`` — the exact configuration (:class:`training.config.TrainConfig`), the command, the
  package versions, the git commit, and one line per resume;
- ``status.json`` — timesteps reached, cumulative training time, whether finished or interrupted, and the
  subjects skipped because they could not be set up (id → error; also ``train/subjects_skipped`` in TensorBoard
  and a warning line each);
- ``checkpoints/`` — periodic and on-signal checkpoints (model, replay buffer, VecNormalize stats);
- ``best_model.zip`` (+ ``best_vecnormalize.pkl``) and ``eval/evaluations.npz`` — the periodic
  evaluation on the ``val`` subjects;
- ``final_model.zip`` (+ ``final_vecnormalize.pkl``) — the model at the end of training;
- ``monitor/`` — per-episode training returns; ``tb/`` — TensorBoard logs.

SIGINT and SIGTERM stop training at the next env step and save a checkpoint (exit status 130 / 143);
``--resume DIR`` continues from the latest checkpoint with the same configuration and the remaining
timesteps (``--timesteps`` may raise the total). ``--init-from MODEL [--init-new-features NAME …]`` starts a new
run from a trained model's weights, also after features were added to the env's observation
(:mod:`training.warm_start`; recorded in ``DIR/warm_start.json``). ``--bc-expert SPEC --bc-timesteps N`` first
clones the new policy from an expert's ``N`` steps on the training envs (:mod:`training.bc`; ``DIR/bc_model.zip``,
``DIR/bc.json``), then trains it by RL. A model file runs code when it is loaded: resume
only runs you trust.

Fine-tuning (a curriculum): ``--resume DIR --timesteps N --env-kwargs k:v …`` continues the run on a changed
task — the given env kwargs are merged over the run's (``obs_mode`` cannot change: it fixes the observation space).
The resume's line in ``config.yaml`` records the kwargs before and after, and ``best_model.zip`` is chosen again
from the evaluations after the change (earlier ones scored another task and stay in ``eval/evaluations.npz``)::

    python -m training.train --resume runs/forensic --timesteps 900000 --env-kwargs targets:liver
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import platform
import signal
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import yaml
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.vec_env import VecEnv

from rus_gym.cli_args import run_cli
from rus_gym.errors import check_choice
from rus_gym.files import provenance

from .callbacks import (
    Checkpoint,
    GracefulStop,
    PeriodicCheckpoint,
    ResumableEvalCallback,
    SaveVecNormalize,
    SkippedSubjects,
    StopOnSignal,
    TqdmProgress,
    latest_checkpoint,
    save_checkpoint,
)
from .config import ALGOS, HYPERPARAMS_DIR, TrainConfig, algo_class, load_hyperparams, parse_env_kwargs, thaw
from .envs import check_env_id, check_env_kwargs, make_vec_env, obs_mode_of, split_env_kwargs, wrap_normalize

__all__ = ["build_config", "finish", "learn", "main", "parse_args", "train"]

_RESUMABLE_OVERRIDES = ("timesteps", "vec")
_VERSION_PACKAGES = ("stable_baselines3", "torch", "gymnasium", "numpy", "mujoco", "rus_gym")
_EXIT_ON_SIGNAL = {signal.SIGINT: 130, signal.SIGTERM: 143}


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line; run options default to ``None`` so that ``--resume`` can tell what was given."""
    p = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", help=f"one of {', '.join(ALGOS)}")
    p.add_argument("--env", help="a registered Gymnasium env id, e.g. RusCardiac-v0")
    p.add_argument(
        "--env-kwargs", nargs="*", metavar="K:V", help="gymnasium.make kwargs, values parsed as YAML"
    )
    p.add_argument(
        "--hyperparams", metavar="FILE", help="YAML keyed by env id (default training/hyperparams/ALGO.yml)"
    )
    p.add_argument("--timesteps", type=int, help="total env steps (default: the entry's n_timesteps)")
    p.add_argument("--n-envs", type=int, help="parallel training envs (default: the entry's n_envs, else 1)")
    p.add_argument("--seed", type=int, help="seed (default 0)")
    p.add_argument("--out", metavar="DIR", help="run directory (must not hold a run yet)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its latest checkpoint")
    p.add_argument(
        "--init-from", metavar="MODEL", help="a new run starting from this model's weights (training.warm_start)"
    )
    p.add_argument(
        "--init-new-features", nargs="+", metavar="NAME",
        help="with --init-from: observation features the model was not trained with (names or indices)",
    )
    p.add_argument(
        "--bc-expert", metavar="SPEC",
        help="clone the new policy from this policy spec first, e.g. scripted:fan_sweep (training.bc)",
    )
    p.add_argument("--bc-timesteps", type=int, help="with --bc-expert: env steps of demonstrations")
    p.add_argument(
        "--eval-freq", type=int, help="evaluate on val every N total steps, 0: never (default 10000)"
    )
    p.add_argument("--eval-episodes", type=int, help="episodes per evaluation (default 5)")
    p.add_argument(
        "--checkpoint-freq",
        type=int,
        help="checkpoint every N total steps (default 10000; 0: only on a signal and at the end)",
    )
    p.add_argument(
        "--vec", choices=("subproc", "dummy", "ray"), help="vectorisation (default subproc when n-envs > 1)"
    )
    p.add_argument(
        "--backend", choices=("local", "ray"), default=None,
        help="ray: the training envs in Ray actors (= --vec ray; pip install -e .[distributed]); default local",
    )
    p.add_argument("--address", default=None, help="ray: a running cluster (auto or HOST:PORT; default: local)")
    p.add_argument(
        "--torch-threads", type=int, default=1, help="torch CPU threads of the learner (default 1)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def _apply_backend(args: argparse.Namespace) -> None:
    """``--backend ray`` is ``--vec ray`` (checked against an explicit ``--vec``); it needs the Ray extra."""
    if args.backend == "ray":
        if args.vec not in (None, "ray"):
            raise ValueError(f"--backend ray with --vec {args.vec}; allowed: --vec ray or no --vec")
        args.vec = "ray"
    if args.vec == "ray":
        from eval.ray_backend import require_ray

        require_ray("--backend ray")
    elif args.address is not None:
        raise ValueError(f"--address {args.address} needs --backend ray")


def build_config(args: argparse.Namespace) -> TrainConfig:
    """A new run's :class:`TrainConfig` from the command line (validates algo, env id and hyperparameters)."""
    for name in ("algo", "env", "out"):
        if getattr(args, name) is None:
            raise ValueError(f"--{name} is required (unless --resume DIR is given)")
    algo = check_choice("algo", args.algo, ALGOS)
    env_id = check_env_id(args.env)
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    check_env_kwargs(env_id, env_kwargs)
    hp_file = Path(args.hyperparams) if args.hyperparams else HYPERPARAMS_DIR / f"{algo}.yml"
    # The YAML is keyed by the bare id ("RusCardiac-v0", also for "some.module:RusCardiac-v0").
    hp = load_hyperparams(algo, env_id.rpartition(":")[2], obs_mode_of(env_id, env_kwargs), hp_file)
    timesteps = args.timesteps if args.timesteps is not None else hp.n_timesteps
    if timesteps is None:
        raise ValueError(f"--timesteps is required: {hp_file} [{env_id}] sets no n_timesteps")
    n_envs = args.n_envs if args.n_envs is not None else (hp.n_envs or 1)
    return TrainConfig(
        algo=algo,
        env_id=env_id,
        env_kwargs=env_kwargs,
        hyperparams=hp,
        hyperparams_file=str(hp_file),
        timesteps=timesteps,
        n_envs=n_envs,
        seed=args.seed if args.seed is not None else 0,
        out=str(Path(args.out).resolve()),
        eval_freq=args.eval_freq if args.eval_freq is not None else 10_000,
        eval_episodes=args.eval_episodes if args.eval_episodes is not None else 5,
        checkpoint_freq=args.checkpoint_freq if args.checkpoint_freq is not None else 10_000,
        vec=args.vec or "subproc",
        init_from=str(Path(args.init_from).resolve()) if args.init_from is not None else None,
        init_new_features=tuple(args.init_new_features or ()),
        bc_expert=args.bc_expert,
        bc_timesteps=args.bc_timesteps if args.bc_timesteps is not None else 0,
    )


def resume_config(args: argparse.Namespace) -> TrainConfig:
    """The configuration saved in ``--resume DIR``, with ``--timesteps`` / ``--vec`` applied if given."""
    run_dir = Path(args.resume)
    given = [
        n
        for n in (
            "algo",
            "env",
            "hyperparams",
            "n_envs",
            "seed",
            "out",
            "eval_freq",
            "eval_episodes",
            "checkpoint_freq",
            "init_from",
            "init_new_features",
            "bc_expert",
            "bc_timesteps",
        )
        if getattr(args, n) is not None
    ]
    if given:
        raise ValueError(
            f"--{given[0].replace('_', '-')} cannot be combined with --resume: {run_dir}/config.yaml "
            "fixes it; "
            f"allowed with --resume: {', '.join('--' + n for n in _RESUMABLE_OVERRIDES)}"
        )
    config = read_config(run_dir)
    overrides: dict[str, Any] = {n: getattr(args, n) for n in _RESUMABLE_OVERRIDES if getattr(args, n) is not None}
    if args.env_kwargs is not None:
        overrides["env_kwargs"] = fine_tuned_env_kwargs(config, parse_env_kwargs(args.env_kwargs))
    return replace(config, out=str(run_dir.resolve()), **overrides)


def fine_tuned_env_kwargs(config: TrainConfig, changes: Mapping[str, Any]) -> dict[str, Any]:
    """The run's env kwargs with ``changes`` merged over them (``--resume DIR --env-kwargs …``); ``obs_mode``
    must stay as it is (the model's observation space)."""
    before = thaw(config.env_kwargs)
    after = {**before, **thaw(dict(changes))}
    old_mode, new_mode = obs_mode_of(config.env_id, before), obs_mode_of(config.env_id, after)
    if new_mode != old_mode:
        raise ValueError(
            f"env_kwargs obs_mode={new_mode!r} cannot change on --resume (the run's model observes {old_mode!r}); "
            "allowed: any other env kwarg, or a new run"
        )
    check_env_kwargs(config.env_id, after)
    return after


def fine_tuning_resumes(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The ``resumes`` items of a run's config.yaml ``doc`` that changed the env kwargs (fine-tuning), in order."""
    return [r for r in doc.get("resumes") or [] if r.get("env_kwargs_changed")]


def task_changed_at(run_dir: str | Path) -> int | None:
    """The timestep of the run's last fine-tuning resume (one that changed the env kwargs), or ``None``."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        return None
    changed = fine_tuning_resumes(yaml.safe_load(path.read_text()) or {})
    return int(changed[-1]["num_timesteps"]) if changed else None


def read_config(run_dir: str | Path) -> TrainConfig:
    """The :class:`TrainConfig` of the run in ``run_dir`` (from its ``config.yaml``)."""
    path = Path(run_dir) / "config.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"resume={str(run_dir)!r} holds no config.yaml; allowed: a run directory")
    return TrainConfig.from_dict(yaml.safe_load(path.read_text())["config"])


def _provenance() -> dict[str, Any]:
    """``versions``, ``git_commit``, ``git_dirty`` of config.yaml, from :func:`rus_gym.files.provenance`."""
    p = provenance(_VERSION_PACKAGES)
    return {"versions": p["versions"], "git_commit": p["commit"], "git_dirty": p["dirty"]}


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def write_config(config: TrainConfig, argv: Sequence[str], resumed_from: Checkpoint | None) -> Path:
    """Write (new run) or extend (resume: one more ``resumes`` item) ``DIR/config.yaml``."""
    path = Path(config.out) / "config.yaml"
    command = ["python", "-m", "training.train", *argv]
    if resumed_from is None:
        doc: dict[str, Any] = {
            "config": config.to_dict(),
            "command": command,
            **_provenance(),
            "host": platform.node(),
            "started": _now(),
            "resumes": [],
        }
    else:
        doc = yaml.safe_load(path.read_text())
        before = dict(doc["config"].get("env_kwargs") or {})
        doc["config"] = config.to_dict()
        after = dict(doc["config"].get("env_kwargs") or {})
        record: dict[str, Any] = {
            "time": _now(),
            "command": command,
            "checkpoint": resumed_from.model.name,
            "num_timesteps": resumed_from.steps,
        }
        if after != before:
            record["env_kwargs_changed"] = {"before": before, "after": after}
        doc.setdefault("resumes", []).append({**record, **_provenance()})
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _read_status(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "status.json"
    return json.loads(path.read_text()) if path.is_file() else {"train_time_s": 0.0}


def _write_status(run_dir: Path, **fields: Any) -> None:
    status = {**_read_status(run_dir), **fields, "updated": _now()}
    (run_dir / "status.json").write_text(json.dumps(status, indent=2))


def build_envs(
    config: TrainConfig, checkpoint: Checkpoint | None, address: str | None = None
) -> tuple[VecEnv, VecEnv | None]:
    """Training envs (``subjects="train"`` where accepted) and the evaluation env (``subjects="val"``).

    The evaluation env is made first, in this process: a constructor error then shows as itself rather
    than as a dead SubprocVecEnv worker.
    """
    hp = config.hyperparams
    env_kwargs = thaw(config.env_kwargs)
    eval_env = None
    if config.eval_freq > 0:
        val_kwargs = split_env_kwargs(config.env_id, env_kwargs, "val")
        eval_env = wrap_normalize(
            make_vec_env(config.env_id, val_kwargs, 1, config.seed + 10_000, "dummy"), hp, training=False
        )
    try:
        train_env = make_vec_env(
            config.env_id,
            split_env_kwargs(config.env_id, env_kwargs, "train"),
            config.n_envs,
            config.seed,
            config.vec,
            Path(config.out) / "monitor",
            "train",
            append_monitor=checkpoint is not None,
            address=address,
        )
    except BaseException:
        if eval_env is not None:
            eval_env.close()
        raise
    stats = checkpoint.vecnormalize if checkpoint else None
    return wrap_normalize(train_env, hp, training=True, stats_file=stats), eval_env


def build_model(config: TrainConfig, env: VecEnv, checkpoint: Checkpoint | None) -> BaseAlgorithm:
    """A new SB3 model from the hyperparameters, or the checkpoint's model (with its replay buffer)."""
    cls = algo_class(config.algo)
    tb = str(Path(config.out) / "tb")
    if checkpoint is not None:
        model = cls.load(checkpoint.model, env=env, device="cpu", tensorboard_log=tb)
        if checkpoint.replay_buffer is not None and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(checkpoint.replay_buffer)
        return model
    hp = config.hyperparams
    action_dim = int(env.action_space.shape[0]) if env.action_space.shape else None
    return cls(
        hp.policy,
        env,
        policy_kwargs=hp.resolved_policy_kwargs(),
        tensorboard_log=tb,
        seed=config.seed,
        verbose=0,
        device="cpu",
        **hp.resolved_algo_kwargs(action_dim),
    )


def _warm_start(model: BaseAlgorithm, config: TrainConfig) -> None:
    """Start ``model`` from ``config.init_from`` (:mod:`training.warm_start`); the record goes to
    ``DIR/warm_start.json``."""
    from .envs import feature_names_of
    from .warm_start import new_feature_indices, warm_start

    n_obs = int(model.observation_space.shape[0]) if model.observation_space.shape else 0
    assert config.init_from is not None
    new = new_feature_indices(config.init_new_features, feature_names_of(config.env_id), n_obs)
    record = warm_start(model, config.init_from, new)
    (Path(config.out) / "warm_start.json").write_text(json.dumps(record, indent=2))


def _behaviour_clone(model: BaseAlgorithm, train_env: VecEnv, config: TrainConfig) -> float:
    """Clone ``model`` from ``config.bc_expert`` on the training envs (:mod:`training.bc`); returns the wall
    time. The expert is built for an env made here (a policy spec needs the env's feature table)."""
    import gymnasium as gym

    from policies.registry import resolve_policy

    from .bc import behaviour_clone
    from .envs import split_env_kwargs

    assert config.bc_expert is not None
    probe_env = gym.make(config.env_id, **split_env_kwargs(config.env_id, thaw(config.env_kwargs), "train"))
    try:
        expert = resolve_policy(config.bc_expert, probe_env, config.env_id, seed=config.seed)
    finally:
        probe_env.close()
    record = behaviour_clone(model, train_env, expert, config.bc_timesteps, config.out, config.bc_expert)
    rmse = record["val_action_rmse"]
    print(f"cloned {config.bc_expert} from {record['steps']} steps in {record['wall_s']:.0f} s "
          f"(held-out action RMSE {rmse}): {Path(config.out) / 'bc_model.zip'}", file=sys.stderr)
    return float(record["wall_s"])


class _FirstFalseStops(CallbackList):
    """A CallbackList that stops at the first callback returning ``False`` (so no evaluation or
    checkpoint runs after a stop signal)."""

    def _on_step(self) -> bool:
        return all(cb.on_step() for cb in self.callbacks)


def build_callbacks(
    config: TrainConfig,
    model: BaseAlgorithm,
    eval_env: VecEnv | None,
    stop: GracefulStop,
    progress: bool,
    skipped: SkippedSubjects | None = None,
) -> tuple[CallbackList, StopOnSignal]:
    """Stop-on-signal, progress bar, skipped-subject log, periodic checkpoints and evaluation, aligned to
    ``model.num_timesteps`` (a resumed run keeps the same checkpoint and evaluation schedule)."""
    out = Path(config.out)
    stopper = StopOnSignal(stop)
    callbacks: list[BaseCallback] = [stopper, TqdmProgress(config.timesteps, disable=not progress)]
    if skipped is not None:
        callbacks.append(skipped)
    if config.checkpoint_freq > 0:
        callbacks.append(
            PeriodicCheckpoint(max(config.checkpoint_freq // config.n_envs, 1), out / "checkpoints")
        )
    if eval_env is not None:
        evaluator = ResumableEvalCallback(
            eval_env,
            n_eval_episodes=config.eval_episodes,
            eval_freq=max(config.eval_freq // config.n_envs, 1),
            log_path=str(out / "eval"),
            best_model_save_path=str(out),
            deterministic=True,
            verbose=1,
            callback_on_new_best=SaveVecNormalize(out / "best_vecnormalize.pkl"),
            stop=stop,
            eval_seed=config.seed + 10_000,
        )
        evaluator.restore(since=task_changed_at(out), until=int(model.num_timesteps))
        callbacks.append(evaluator)
    calls_done = int(model.num_timesteps) // config.n_envs
    for cb in callbacks:
        cb.n_calls = calls_done
    return _FirstFalseStops(callbacks), stopper


def learn(model: BaseAlgorithm, config: TrainConfig, callbacks: CallbackList, resume: bool) -> float:
    """``model.learn`` for the timesteps still missing to ``config.timesteps``; returns the wall time."""
    remaining = config.timesteps - int(model.num_timesteps)
    t0 = time.perf_counter()
    if remaining > 0:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
            model.learn(
                remaining,
                callback=callbacks,
                reset_num_timesteps=not resume,
                tb_log_name=config.algo,
                progress_bar=False,
            )
    return time.perf_counter() - t0


def finish(
    model: BaseAlgorithm,
    config: TrainConfig,
    elapsed: float,
    signum: int | None,
    skipped: SkippedSubjects | None = None,
) -> int:
    """Save the checkpoint (and, when training completed, the final model) and ``status.json`` (with the
    subjects skipped because they could not be set up); returns the exit status."""
    out = Path(config.out)
    saved = save_checkpoint(model, out / "checkpoints")
    previous = _read_status(out)
    failed = {str(k): v for k, v in previous.get("subjects_skipped", {}).items()}
    if skipped is not None:
        skipped.collect()
        failed.update({str(k): v for k, v in skipped.failed.items()})
    fields: dict[str, Any] = {
        "num_timesteps": saved.steps,
        "target_timesteps": config.timesteps,
        "train_time_s": float(previous["train_time_s"]) + elapsed,
        "subjects_skipped": failed,
    }
    if signum is not None:
        name = signal.Signals(signum).name
        print(
            f"{name}: saved checkpoint {saved.model} at {saved.steps} steps; continue with --resume {out}",
            file=sys.stderr,
        )
        _write_status(out, **fields, finished=False, interrupted_by=name)
        return _EXIT_ON_SIGNAL.get(signal.Signals(signum), 1)
    model.save(out / "final_model.zip")
    if (vecnorm := model.get_vec_normalize_env()) is not None:
        vecnorm.save(str(out / "final_vecnormalize.pkl"))
    _write_status(out, **fields, finished=True, interrupted_by=None)
    print(f"trained {saved.steps} steps ({fields['train_time_s']:.0f} s in all): {out / 'final_model.zip'}")
    return 0


def train(
    config: TrainConfig,
    argv: Sequence[str],
    resume: bool,
    stop: GracefulStop,
    progress: bool = True,
    address: str | None = None,
    callbacks: Sequence[BaseCallback] = (),
) -> int:
    """Run (or continue) training for ``config``; returns the process exit status (0, or 130 / 143 after
    SIGINT / SIGTERM, once the checkpoint is saved). ``address``: the Ray cluster of ``vec="ray"``;
    ``callbacks`` are added after the run's own (e.g. the sweep's report of each evaluation)."""
    checkpoint = latest_checkpoint(Path(config.out) / "checkpoints") if resume else None
    write_config(config, argv, checkpoint)
    train_env, eval_env = build_envs(config, checkpoint, address)
    try:
        model = build_model(config, train_env, checkpoint)
        if checkpoint is None and config.init_from is not None:
            _warm_start(model, config)
        bc_s = _behaviour_clone(model, train_env, config) if checkpoint is None and config.bc_expert else 0.0
        skipped = SkippedSubjects()
        callback_list, stopper = build_callbacks(config, model, eval_env, stop, progress, skipped)
        for cb in callbacks:
            cb.n_calls = int(model.num_timesteps) // config.n_envs
            callback_list.callbacks.append(cb)
        elapsed = bc_s + (learn(model, config, callback_list, resume) if not stop.requested else 0.0)
        if stop.requested and stopper.started:
            model.num_timesteps = stopper.learned_timesteps  # drop a cut-short on-policy rollout
        return finish(model, config, elapsed, stop.signum, skipped)
    finally:
        train_env.close()
        if eval_env is not None:
            eval_env.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m training.train``; returns the exit status. Errors propagate."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    _apply_backend(args)
    with GracefulStop() as stop:
        if args.resume is not None:
            config = resume_config(args)
        else:
            config = build_config(args)
            out = Path(config.out)
            if (out / "config.yaml").exists():
                raise FileExistsError(
                    f"out={str(out)!r} already holds a run; allowed: a new DIR, or --resume {out}"
                )
            out.mkdir(parents=True, exist_ok=True)
        import torch

        torch.set_num_threads(max(args.torch_threads, 1))
        return train(config, argv, resume=args.resume is not None, stop=stop, progress=not args.no_progress,
                     address=args.address)


def cli() -> int:
    """``main()`` with configuration errors printed as one line (exit status 2) instead of a traceback."""
    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
