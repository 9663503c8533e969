"""Hyperparameter search over ``training.train`` runs: ``python -m training.sweep``.

Example::

    python -m training.sweep --algo ppo --env RusCardiac-v0 --space training/hyperparams/ppo_sweep.yml \\
        --trials 16 --backend ray --address auto --out runs/sweep-cardiac
    python -m training.sweep --resume runs/sweep-cardiac [--trials 24]   # after Ctrl-C, a crash, a lost node

Each trial is one ``training.train`` run with the trial's hyperparameters over the env's entry of the
hyperparameter file (``--hyperparams``, default ``training/hyperparams/ALGO.yml``): its own run directory
``DIR/trials/<trial>/`` (``config.yaml``, checkpoints, ``eval/evaluations.npz``, ``final_model.zip`` …, exactly
what ``training.train`` writes). The objective is the **val return**: the mean return of the trial's final model
on ``eval_episodes`` episodes of the ``val`` subjects, from an evaluation env seeded ``seed + 10000`` — the same
episodes for every trial (``final_eval.json`` in the run directory; :func:`final_val_return`).
``best_val_return``, the best of that and of the ``evaluations - 1`` periodic evaluations during training, is
reported beside it. The ``test`` subjects are never used.

Backends. ``local``: the trials one after another in this process, Optuna's TPE sampler (seeded by ``--seed``)
with its study in ``DIR/optuna.db``. ``ray``: Ray Tune with the Optuna search algorithm
(``ray.tune.search.optuna.OptunaSearch``, the same sampler and seed), ``--workers`` trials at a time on the cluster
at ``--address`` (default: a local Ray instance), its experiment in ``DIR/tune/``; each trial's run directory is
written by the node that runs it (use a shared file system for ``DIR`` on a cluster).

Resuming (``--resume DIR``): the settings come from ``DIR/sweep.yaml``; finished trials are kept, an interrupted
trial continues from its run directory's latest checkpoint with its own hyperparameters (``training.train
--resume``), and new trials are drawn until ``--trials`` (which may be raised) have finished.

Space file (YAML)::

    timesteps: 20000        # per trial (default: --timesteps, else the entry's n_timesteps)
    evaluations: 4          # val evaluations per trial: evaluations - 1 during training, 1 of the final model
    eval_episodes: 5
    space:                  # hyperparameter key -> one distribution
      learning_rate: {loguniform: [1.0e-5, 1.0e-3]}
      gamma: {uniform: [0.9, 0.999]}
      n_epochs: {int: [5, 20]}          # inclusive
      n_steps: {choice: [256, 512, 1024]}

Keys are constructor arguments of the algorithm (as in the hyperparameter files) or ``normalize``; ``choice``
values are scalars (Optuna's categorical). ``DIR/results.json`` lists every finished trial (number, params,
val return, run directory) and the best; ``DIR/best_hyperparams.yml`` is the best trial's entry in the
hyperparameter-file format, ready for ``training.train --hyperparams``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rus_gym.cli_args import run_cli
from rus_gym.errors import RusGymError, UnknownNameError, check_choice

from .config import (
    ALGOS,
    HYPERPARAMS_DIR,
    Hyperparams,
    TrainConfig,
    algo_kwarg_defaults,
    load_hyperparams,
    parse_env_kwargs,
    thaw,
)
from .envs import check_env_id, check_env_kwargs, obs_mode_of

__all__ = ["SweepSettings", "load_space", "main", "run_sweep", "run_trial", "trial_hyperparams"]

METRIC = "val_return"
BACKENDS = ("local", "ray")
_DISTRIBUTIONS = ("uniform", "loguniform", "int", "choice")
_SPACE_KEYS = ("timesteps", "evaluations", "eval_episodes", "space")
_EXTRA_KEYS = ("normalize",)


def _missing_extra(what: str) -> RusGymError:
    from eval.ray_backend import EXTRA, MissingExtraError

    return MissingExtraError(f"{what} is not installed; install the optional extra: {EXTRA} (ray[tune] and optuna)")


def _optuna() -> Any:
    try:
        import optuna
    except ImportError as exc:
        raise _missing_extra("training.sweep needs Optuna, which") from exc
    return optuna


def load_space(path: str | Path, algo: str) -> dict[str, Any]:
    """Read and check a space file (module docstring); returns ``{"space": {key: optuna distribution}, …}``."""
    optuna = _optuna()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"space={str(path)!r} does not exist; allowed: a YAML space file")
    doc = yaml.safe_load(path.read_text()) or {}
    if not isinstance(doc, Mapping):
        raise ValueError(f"space={str(path)!r} is not a mapping; allowed: keys {', '.join(_SPACE_KEYS)}")
    for key in doc:
        check_choice(f"key of {path}", key, _SPACE_KEYS)
    raw = doc.get("space")
    if not isinstance(raw, Mapping) or not raw:
        raise ValueError(f"{path}: space={raw!r} is not valid; allowed: a non-empty mapping key -> distribution")
    allowed = sorted({*algo_kwarg_defaults(algo), *_EXTRA_KEYS})
    space: dict[str, Any] = {}
    for key, spec in raw.items():
        if key not in allowed:
            raise UnknownNameError(f"hyperparameter key in {path}", key, allowed)
        if not isinstance(spec, Mapping) or len(spec) != 1:
            raise ValueError(f"{path}: {key}={spec!r} is not valid; allowed: one of {{{', '.join(_DISTRIBUTIONS)}: …}}")
        (kind, args), = spec.items()
        check_choice(f"distribution of {key} in {path}", kind, _DISTRIBUTIONS)
        if kind == "choice":
            if not isinstance(args, list) or not args or not all(
                    isinstance(v, str | int | float | bool) for v in args):
                raise ValueError(f"{path}: {key}: choice={args!r}; allowed: a non-empty list of scalars")
            space[key] = optuna.distributions.CategoricalDistribution(args)
            continue
        if (not isinstance(args, list) or len(args) != 2 or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in args) or not args[0] < args[1]):
            raise ValueError(f"{path}: {key}: {kind}={args!r}; allowed: [low, high] numbers with low < high")
        if kind == "int":
            if not all(isinstance(v, int) for v in args):
                raise ValueError(f"{path}: {key}: int={args!r}; allowed: two integers")
            space[key] = optuna.distributions.IntDistribution(int(args[0]), int(args[1]))
        else:
            if kind == "loguniform" and args[0] <= 0:
                raise ValueError(f"{path}: {key}: loguniform={args!r}; allowed: 0 < low < high")
            space[key] = optuna.distributions.FloatDistribution(float(args[0]), float(args[1]),
                                                                log=kind == "loguniform")
    out: dict[str, Any] = {"space": space}
    for key in ("timesteps", "evaluations", "eval_episodes"):
        value = doc.get(key)
        if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
            raise ValueError(f"{path}: {key}={value!r} is not valid; allowed: a positive integer")
        out[key] = value
    return out


@dataclass(frozen=True)
class SweepSettings:
    """What a sweep is (saved as ``DIR/sweep.yaml`` and reused by ``--resume``)."""

    algo: str
    env_id: str
    space_file: str
    trials: int
    out: str
    backend: str = "local"
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    hyperparams_file: str = ""
    timesteps: int = 0
    n_envs: int = 1
    seed: int = 0
    evaluations: int = 4
    eval_episodes: int = 5
    vec: str = "dummy"
    workers: int = 1

    def to_dict(self) -> dict[str, Any]:
        return {k: thaw(v) if isinstance(v, Mapping) else v for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SweepSettings:
        allowed = list(cls.__dataclass_fields__)
        for key in data:
            check_choice("key of sweep.yaml", key, allowed)
        return cls(**dict(data))


def trial_hyperparams(settings: SweepSettings, params: Mapping[str, Any]) -> Hyperparams:
    """The env's hyperparameter entry with the trial's ``params`` over it (validated as a file entry is)."""
    bare = settings.env_id.rpartition(":")[2]
    hp = load_hyperparams(settings.algo, bare, obs_mode_of(settings.env_id, settings.env_kwargs),
                          settings.hyperparams_file)
    d = hp.to_dict()
    d["algo_kwargs"] = dict(d.get("algo_kwargs") or {})
    for key, value in params.items():
        plain = value.item() if isinstance(value, np.generic) else value
        if key in _EXTRA_KEYS:
            d[key] = plain
        else:
            d["algo_kwargs"][key] = plain
    return Hyperparams.from_dict(d)


def _periodic_val_returns(run_dir: Path) -> list[float]:
    """The mean return of each periodic evaluation of a run (``eval/evaluations.npz``; none: ``[]``)."""
    path = run_dir / "eval" / "evaluations.npz"
    if not path.is_file():
        return []
    with np.load(path) as z:
        return [float(np.mean(r)) for r in z["results"]]


def final_val_return(config: TrainConfig, run_dir: Path) -> tuple[float, list[float]]:
    """Mean return of the run's final model on ``eval_episodes`` episodes of the ``val`` subjects, from a fresh
    evaluation env seeded ``seed + 10000`` (the same episodes for every trial of a sweep: a paired comparison);
    saved as ``final_eval.json`` in the run directory and read from there when present."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    from rus_gym.files import write_atomic

    from .config import algo_class
    from .envs import make_vec_env, split_env_kwargs

    saved = run_dir / "final_eval.json"
    if saved.is_file():
        doc = json.loads(saved.read_text())
        return float(doc["mean"]), [float(r) for r in doc["returns"]]
    kwargs = split_env_kwargs(config.env_id, thaw(config.env_kwargs), "val")
    venv = make_vec_env(config.env_id, kwargs, 1, config.seed + 10_000, "dummy")
    try:
        stats = run_dir / "final_vecnormalize.pkl"
        if stats.is_file():
            venv = VecNormalize.load(str(stats), venv)
            venv.training = False
            venv.norm_reward = False
        model = algo_class(config.algo).load(run_dir / "final_model.zip", device="cpu")
        returns, _ = evaluate_policy(model, venv, n_eval_episodes=config.eval_episodes, deterministic=True,
                                     return_episode_rewards=True)
    finally:
        venv.close()
    values = [float(r) for r in returns]  # type: ignore[union-attr]
    mean = float(np.mean(values))
    write_atomic(saved, json.dumps({"mean": mean, "returns": values, "seed": config.seed + 10_000}) + "\n")
    return mean, values


def run_trial(settings: SweepSettings, params: Mapping[str, Any], run_dir: str | Path) -> dict[str, Any]:
    """Train (or, when ``run_dir`` holds a run, resume) one trial; returns its report (``val_return`` …).

    Raises ``KeyboardInterrupt`` when training stopped on a signal (its checkpoint is saved: resumable)."""
    import torch

    from .callbacks import GracefulStop
    from .train import read_config, train

    torch.set_num_threads(1)  # as training.train does: one learner thread (and the same numbers on any backend)
    run_dir = Path(run_dir).resolve()
    resume = (run_dir / "config.yaml").is_file()
    if resume:
        config = read_config(run_dir)
    else:
        periodic = settings.evaluations - 1  # the last evaluation is the final model's (final_val_return)
        eval_freq = settings.timesteps // settings.evaluations if periodic else 0
        config = TrainConfig(
            algo=settings.algo, env_id=settings.env_id, env_kwargs=settings.env_kwargs,
            hyperparams=trial_hyperparams(settings, params), hyperparams_file=settings.space_file,
            timesteps=settings.timesteps, n_envs=settings.n_envs, seed=settings.seed, out=str(run_dir),
            eval_freq=eval_freq, eval_episodes=settings.eval_episodes,
            checkpoint_freq=max(settings.timesteps // settings.evaluations, 1), vec=settings.vec,
        )
        run_dir.mkdir(parents=True, exist_ok=True)
    argv = ["--resume", str(run_dir)] if resume else ["(training.sweep trial)", json.dumps(dict(params), default=str)]
    stop = GracefulStop()
    if threading.current_thread() is threading.main_thread():
        with stop:
            status = train(config, argv, resume=resume, stop=stop, progress=False)
    else:  # a Ray Tune trial runs in a thread: Tune itself handles the signals
        status = train(config, argv, resume=resume, stop=stop, progress=False)
    if status != 0:
        raise KeyboardInterrupt(f"trial {run_dir.name} stopped by a signal (exit status {status}); resumable")
    final, _ = final_val_return(config, run_dir)
    during = _periodic_val_returns(run_dir)
    return {METRIC: final, "best_val_return": max([final, *during]), "evaluations": len(during) + 1,
            "run_dir": str(run_dir)}


# --------------------------------------------------------------------------------------------- backends


def _sweep_local(settings: SweepSettings, space: Mapping[str, Any], log: Callable[[str], None]) -> list[dict]:
    optuna = _optuna()
    out = Path(settings.out)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        study_name="sweep", storage=f"sqlite:///{out / 'optuna.db'}", direction="maximize",
        sampler=optuna.samplers.TPESampler(seed=settings.seed), load_if_exists=True,
    )
    states = optuna.trial.TrialState
    for t in study.get_trials(deepcopy=False, states=(states.RUNNING, states.WAITING)):
        if t.state == states.RUNNING:  # interrupted: continue its run with its own hyperparameters
            study.tell(t.number, state=states.FAIL)
            study.enqueue_trial(dict(t.params), user_attrs={"run_dir": t.user_attrs.get("run_dir", "")})
    while len(study.get_trials(deepcopy=False, states=(states.COMPLETE,))) < settings.trials:
        trial = study.ask(dict(space))
        run_dir = trial.user_attrs.get("run_dir") or str(out / "trials" / f"trial_{trial.number:04d}")
        trial.set_user_attr("run_dir", run_dir)
        log(f"trial {trial.number}: {json.dumps(trial.params, default=str)} -> {run_dir}")
        report = run_trial(settings, trial.params, run_dir)
        for k, v in report.items():
            trial.set_user_attr(k, v)
        study.tell(trial, report[METRIC])
        log(f"trial {trial.number}: val_return {report[METRIC]:.3f}")
    return [
        {"trial": t.number, "params": dict(t.params), METRIC: t.value,
         "best_val_return": t.user_attrs.get("best_val_return"), "run_dir": t.user_attrs.get("run_dir")}
        for t in study.get_trials(deepcopy=False, states=(states.COMPLETE,))
    ]


def _tune_trainable(config: dict[str, Any], settings: dict[str, Any]) -> None:
    from ray import tune

    s = SweepSettings.from_dict(settings)
    trial_id = tune.get_context().get_trial_id()
    report = run_trial(s, config, Path(s.out) / "trials" / f"trial_{trial_id}")
    tune.report({**report, "params": json.dumps(config, default=str)})


def _sweep_ray(settings: SweepSettings, space: Mapping[str, Any], address: str | None, resume: bool,
               log: Callable[[str], None]) -> list[dict]:
    from eval.ray_backend import init, require_ray

    require_ray("training.sweep --backend ray")
    _optuna()
    from ray import tune
    from ray.tune.search import ConcurrencyLimiter
    from ray.tune.search.optuna import OptunaSearch

    init(address, num_cpus=None if address else settings.workers,
         modules=[settings.env_id.rpartition(":")[0]] if ":" in settings.env_id else [])
    out = Path(settings.out).resolve()
    cpus = settings.n_envs if settings.vec == "subproc" else 1
    trainable = tune.with_resources(tune.with_parameters(_tune_trainable, settings=settings.to_dict()),
                                    {"cpu": cpus})
    exp = out / "tune"
    if resume and tune.Tuner.can_restore(str(exp)):
        log(f"restoring the Tune experiment {exp}")
        tuner = tune.Tuner.restore(str(exp), trainable=trainable, resume_unfinished=True, resume_errored=True)
    else:
        searcher = ConcurrencyLimiter(
            OptunaSearch(space=dict(space), metric=METRIC, mode="max", seed=settings.seed),
            max_concurrent=settings.workers)
        tuner = tune.Tuner(
            trainable,
            tune_config=tune.TuneConfig(search_alg=searcher, num_samples=settings.trials),
            run_config=tune.RunConfig(name="tune", storage_path=str(out), verbose=0,
                                      failure_config=tune.FailureConfig(max_failures=1)),
        )
    grid = tuner.fit()
    results = [grid[i] for i in range(len(grid))]
    rows = []
    for r in results:
        if r.error is not None or not r.metrics or METRIC not in r.metrics:
            continue
        m = r.metrics
        rows.append({"trial": m.get("trial_id"), "params": json.loads(m["params"]), METRIC: m[METRIC],
                     "best_val_return": m.get("best_val_return"), "run_dir": m.get("run_dir")})
    errors = [str(r.error) for r in results if r.error is not None]
    if errors:
        log(f"{len(errors)} trial(s) failed; the first: {errors[0][:500]}")
    return sorted(rows, key=lambda r: str(r["trial"]))


def run_sweep(settings: SweepSettings, *, address: str | None = None, resume: bool = False,
              log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run (or continue) the sweep; writes ``DIR/results.json`` and ``DIR/best_hyperparams.yml``; returns the
    results document."""
    from rus_gym.files import write_atomic

    space = load_space(settings.space_file, settings.algo)["space"]
    if settings.backend == "ray":
        rows = _sweep_ray(settings, space, address, resume, log)
    else:
        rows = _sweep_local(settings, space, log)
    if not rows:
        raise RuntimeError(f"no trial of the sweep in {settings.out} finished")
    best = max(rows, key=lambda r: r[METRIC] if r[METRIC] is not None and math.isfinite(r[METRIC]) else -math.inf)
    doc = {"metric": METRIC, "mode": "max", "settings": settings.to_dict(), "trials": rows, "best": best}
    out = Path(settings.out)
    write_atomic(out / "results.json", json.dumps(doc, indent=2, default=str) + "\n")
    hp = trial_hyperparams(settings, best["params"]).to_dict()
    entry = {**{k: v for k, v in hp.items() if k not in ("algo", "algo_kwargs") and v is not None},
             **(hp.get("algo_kwargs") or {})}
    write_atomic(out / "best_hyperparams.yml",
                 f"# best trial of {out}: {METRIC} {best[METRIC]:.4f}\n"
                 + yaml.safe_dump({settings.env_id.rpartition(':')[2]: entry}, sort_keys=False))
    return doc


# --------------------------------------------------------------------------------------------- command line


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", help=f"one of {', '.join(ALGOS)}")
    p.add_argument("--env", help="a registered Gymnasium env id")
    p.add_argument("--space", metavar="FILE.yml", help="the search space (format: module docstring)")
    p.add_argument("--trials", type=int, help="trials to finish (with --resume: may be raised)")
    p.add_argument("--backend", choices=BACKENDS, default=None, help="local (Optuna here) or ray (Ray Tune)")
    p.add_argument("--address", default=None, help="ray: a running cluster (auto or HOST:PORT; default: local)")
    p.add_argument("--workers", type=int, default=None, help="ray: trials at a time (default 2)")
    p.add_argument("--out", metavar="DIR", help="sweep directory (must not hold a sweep yet)")
    p.add_argument("--resume", metavar="DIR", help="continue the sweep in DIR")
    p.add_argument("--env-kwargs", nargs="*", metavar="K:V", help="gymnasium.make kwargs, values parsed as YAML")
    p.add_argument("--hyperparams", metavar="FILE", help="the base entries (default training/hyperparams/ALGO.yml)")
    p.add_argument("--timesteps", type=int, help="env steps per trial (default: the space file's, else the entry's)")
    p.add_argument("--n-envs", type=int, help="training envs per trial (default: the entry's n_envs, else 1)")
    p.add_argument("--vec", choices=("dummy", "subproc"), default=None, help="vectorisation in a trial (dummy)")
    p.add_argument("--seed", type=int, default=None, help="seed of the sampler and of every trial (default 0)")
    return p.parse_args(argv)


def build_settings(args: argparse.Namespace) -> SweepSettings:
    for name in ("algo", "env", "space", "trials", "out"):
        if getattr(args, name) is None:
            raise ValueError(f"--{name} is required (unless --resume DIR is given)")
    algo = check_choice("algo", args.algo, ALGOS)
    env_id = check_env_id(args.env)
    env_kwargs = parse_env_kwargs(args.env_kwargs)
    check_env_kwargs(env_id, env_kwargs)
    space = load_space(args.space, algo)
    hp_file = str(Path(args.hyperparams).resolve() if args.hyperparams else HYPERPARAMS_DIR / f"{algo}.yml")
    hp = load_hyperparams(algo, env_id.rpartition(":")[2], obs_mode_of(env_id, env_kwargs), hp_file)
    timesteps = args.timesteps or space["timesteps"] or hp.n_timesteps
    if not timesteps:
        raise ValueError(f"--timesteps is required: neither {args.space} nor {hp_file} sets one")
    settings = SweepSettings(
        algo=algo, env_id=env_id, space_file=str(Path(args.space).resolve()), trials=args.trials,
        out=str(Path(args.out).resolve()), backend=args.backend or "local", env_kwargs=env_kwargs,
        hyperparams_file=hp_file, timesteps=int(timesteps), n_envs=args.n_envs or hp.n_envs or 1,
        seed=args.seed if args.seed is not None else 0, evaluations=space["evaluations"] or 4,
        eval_episodes=space["eval_episodes"] or 5, vec=args.vec or "dummy", workers=args.workers or 2,
    )
    _check_settings(settings)
    return settings


def _check_settings(s: SweepSettings) -> None:
    for name in ("trials", "timesteps", "n_envs", "evaluations", "eval_episodes", "workers"):
        value = getattr(s, name)
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}={value!r} is not valid; allowed: a positive integer")
    check_choice("backend", s.backend, BACKENDS)


def resume_settings(args: argparse.Namespace) -> SweepSettings:
    run = Path(args.resume)
    path = run / "sweep.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"resume={str(run)!r} holds no sweep.yaml; allowed: a sweep directory")
    fixed = [n for n in ("algo", "env", "space", "out", "env_kwargs", "hyperparams", "timesteps", "n_envs", "vec",
                         "seed") if getattr(args, n) is not None]
    if fixed:
        raise ValueError(f"--{fixed[0].replace('_', '-')} cannot be combined with --resume: {path} fixes it; "
                         "allowed with --resume: --trials, --backend, --address, --workers")
    settings = SweepSettings.from_dict(yaml.safe_load(path.read_text())["settings"])
    overrides = {k: v for k, v in (("trials", args.trials), ("backend", args.backend), ("workers", args.workers))
                 if v is not None}
    settings = replace(settings, out=str(run.resolve()), **overrides)
    _check_settings(settings)
    return settings


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parse_args(argv)
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"workers={args.workers!r} is not valid; allowed: a positive integer")
    if args.resume is not None:
        settings = resume_settings(args)
    else:
        settings = build_settings(args)
        out = Path(settings.out)
        if (out / "sweep.yaml").exists():
            raise FileExistsError(f"out={str(out)!r} already holds a sweep; allowed: a new DIR, or --resume {out}")
        out.mkdir(parents=True, exist_ok=True)
    if settings.backend == "ray":
        from eval.ray_backend import require_ray

        require_ray("training.sweep --backend ray")
    _optuna()
    out = Path(settings.out)
    from rus_gym.files import write_atomic

    write_atomic(out / "sweep.yaml", yaml.safe_dump(
        {"settings": settings.to_dict(), "command": ["python", "-m", "training.sweep", *argv]}, sort_keys=False))
    try:
        doc = run_sweep(settings, address=args.address, resume=args.resume is not None)
    except KeyboardInterrupt:
        print(f"interrupted; continue with: python -m training.sweep --resume {out}", file=sys.stderr)
        return 130
    best = doc["best"]
    print(f"{len(doc['trials'])} trials; best val_return {best[METRIC]:.4f} with {json.dumps(best['params'])}\n"
          f"  run: {best['run_dir']}\n  results: {out / 'results.json'}\n  entry: {out / 'best_hyperparams.yml'}")
    return 0


def cli() -> int:
    """``main()`` with configuration errors printed as one line (exit status 2) instead of a traceback."""
    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
