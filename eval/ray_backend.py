"""The Ray backend of evaluation and training (issue #18): connecting, pinning threads, and episodes as Ray tasks.

``ray`` is an optional extra (``pip install -e .[distributed]``); :func:`require_ray` raises
:class:`MissingExtraError` naming it when it is absent, so ``--backend ray`` fails with that message and
nothing else of the project imports Ray.

:func:`init` joins a running cluster (``address="auto"`` or ``"HOST:PORT"``, as ``ray start`` prints it) or
starts a local one. Every worker process gets one BLAS/OpenMP/numba thread (:data:`THREAD_VARS` in the job's
runtime environment) and ``torch.set_num_threads(1)`` when it starts, the project's directory and the
directories of the ``--gym-packages`` modules on its ``PYTHONPATH``, and the driver's ``RUS_GYM_CACHE`` /
``RUS_GYM_MMAP`` / ``RUS_GYM_MAPPED_GB`` (a cluster reads the same cache path on every node: a shared file
system, or a store built per node with ``python -m rus_gym.anatomy build`` there).

:func:`run_episodes` runs ``(policy, subject, seed)`` episodes on ``workers`` :class:`EpisodeWorker` actors —
one process and one env per worker, reused for every episode it is given (one env per (env id, env kwargs,
subject set), as :class:`eval.rollout.EnvFactory` does locally). An episode depends only on its reset seed,
its subject and its policy's spec (the baselines reseed per episode: ``seed_episode``), not on the episodes a
worker ran before, so the results equal the local backend's whatever the assignment of episodes to workers.

What is pickled to a worker: the env id, the env kwargs, the subject set, each policy's spec string (the
worker resolves it: a baseline, ``zoo:ALGO``, a model path readable on that node, a registered name of an
imported module) or, for a policy object, the object itself; back come the :class:`eval.rollout.Episode`
records (metrics, traces, frames as numpy arrays).
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from rus_gym.errors import RusGymError, SubjectSetupError

__all__ = [
    "BACKENDS",
    "EXTRA",
    "THREAD_VARS",
    "EpisodeJob",
    "EpisodeOutcome",
    "MissingExtraError",
    "init",
    "require_ray",
    "run_episodes",
    "runtime_env",
]

BACKENDS: tuple[str, ...] = ("local", "ray")
EXTRA = "pip install -e .[distributed]"
"""How to install the optional Ray extra (``ray[tune]``, ``optuna``)."""
THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
_PASSED_VARS: tuple[str, ...] = ("RUS_GYM_CACHE", "RUS_GYM_MMAP", "RUS_GYM_MAPPED_GB")
_ROOT = Path(__file__).resolve().parents[1]


class MissingExtraError(RusGymError, ImportError):
    """An optional extra (Ray) that a chosen option needs is not installed."""


def require_ray(option: str = "--backend ray") -> ModuleType:
    """The ``ray`` module, or :class:`MissingExtraError` naming the extra to install."""
    try:
        import ray
    except ImportError as exc:
        raise MissingExtraError(
            f"{option} needs Ray, which is not installed; install the optional extra: {EXTRA} "
            f"(ray[tune] and optuna), or use --backend local"
        ) from exc
    return ray


def module_dirs(modules: Iterable[str]) -> list[str]:
    """The ``sys.path`` entries the given modules were imported from (so that workers can import them)."""
    dirs: list[str] = []
    for name in modules:
        mod = sys.modules.get(name) or importlib.import_module(name)
        top = sys.modules.get(name.split(".")[0], mod)
        file = getattr(top, "__file__", None)
        if file is None:
            continue
        p = Path(file).resolve().parent
        if Path(file).name == "__init__.py":
            p = p.parent
        dirs.append(str(p))
    return list(dict.fromkeys(dirs))


def runtime_env(modules: Iterable[str] = ()) -> dict[str, Any]:
    """Ray's ``runtime_env`` of the project's jobs: one thread per worker, the import path, the cache."""
    paths = [str(_ROOT), *module_dirs(modules)]
    old = os.environ.get("PYTHONPATH")
    env_vars = {
        **dict.fromkeys(THREAD_VARS, "1"),
        "PYTHONPATH": os.pathsep.join(dict.fromkeys([*paths, *([old] if old else [])])),
        **{k: os.environ[k] for k in _PASSED_VARS if k in os.environ},
    }
    return {"env_vars": env_vars}


def init(address: str | None = None, *, num_cpus: int | None = None, modules: Iterable[str] = ()) -> ModuleType:
    """Connect to Ray (``address``: ``"auto"``, ``"HOST:PORT"``; ``None``: a running one if this process
    already joined it, else a local instance with ``num_cpus``); returns the ``ray`` module."""
    ray = require_ray()
    if ray.is_initialized():
        return ray
    kwargs: dict[str, Any] = {
        "runtime_env": runtime_env(modules),
        "include_dashboard": False,
        "log_to_driver": False,
        "configure_logging": False,
    }
    if address is not None:
        kwargs["address"] = address
    elif num_cpus is not None:
        kwargs["num_cpus"] = int(num_cpus)
    ray.init(**kwargs)
    return ray


def check_workers(workers: int | None) -> int | None:
    if workers is not None and (int(workers) != workers or workers < 1):
        raise ValueError(f"workers={workers!r} is invalid; allowed: an integer >= 1 (or None: the cluster's CPUs)")
    return None if workers is None else int(workers)


def pin_threads() -> None:
    """One torch/BLAS thread in this (worker) process."""
    for k in THREAD_VARS:
        os.environ[k] = "1"
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # torch is a dependency; guard only for minimal workers
        pass


@dataclass(frozen=True)
class EpisodeJob:
    """One episode for a worker: which env (id, kwargs, subject set), which policy, which (subject, seed)."""

    index: int
    env_id: str
    env_kwargs: Mapping[str, Any]
    subjects: Sequence[int | str] | str | None
    policy_name: str
    policy: Any  # a spec string, or a picklable policy object
    subject: int | str | None
    seed: int
    n_frames: int
    max_steps: int
    policy_seed: int = 0


@dataclass(frozen=True)
class EpisodeOutcome:
    """What a worker returns: the episode, or the subject's setup error."""

    index: int
    episode: Any = None  # eval.rollout.Episode
    failed_subject: int | str | None = None
    error: str | None = None


class EpisodeWorker:
    """A worker process's envs and policies, made once and reused (the body of the Ray actor)."""

    def __init__(self, modules: Sequence[str] = ()):
        pin_threads()
        import rus_gym  # noqa: F401  (registers the suite's env ids)

        for m in modules:
            importlib.import_module(m)
        self._factories: dict[str, Any] = {}
        self._policies: dict[tuple[str, str], Any] = {}

    @staticmethod
    def _key(job: EpisodeJob) -> str:
        import json

        return json.dumps([job.env_id, dict(job.env_kwargs), job.subjects], sort_keys=True, default=repr)

    def run(self, job: EpisodeJob) -> EpisodeOutcome:
        from eval.rollout import EnvFactory, run_episode
        from policies.registry import resolve_policy

        key = self._key(job)
        factory = self._factories.get(key)
        if factory is None:
            factory = self._factories[key] = EnvFactory(job.env_id, job.subjects, job.env_kwargs)
        env = None
        try:
            env, options = factory.env_for(job.subject)
            if isinstance(job.policy, str):
                pkey = (key, job.policy)
                if pkey not in self._policies:
                    self._policies[pkey] = resolve_policy(
                        job.policy, factory.env_for(None)[0], job.env_id, seed=job.policy_seed)
                policy = self._policies[pkey]
            else:
                policy = job.policy
            ep = run_episode(env, policy, policy_name=job.policy_name, seed=job.seed, subject=job.subject,
                             reset_options=options, n_frames=job.n_frames, max_steps=job.max_steps)
        except SubjectSetupError as exc:
            if job.subject is None or str(exc.subject) != str(job.subject):
                raise
            if env is not None:
                factory.discard(env)
            return EpisodeOutcome(job.index, failed_subject=job.subject, error=str(exc.cause))
        return EpisodeOutcome(job.index, episode=ep)

    def pid(self) -> int:
        return os.getpid()


def run_episodes(
    jobs: Sequence[EpisodeJob],
    *,
    workers: int | None = None,
    address: str | None = None,
    modules: Sequence[str] = (),
    on_outcome: Callable[[EpisodeOutcome], None] | None = None,
) -> list[EpisodeOutcome]:
    """Run ``jobs`` on ``workers`` Ray actors (default: the cluster's CPUs, at most one per job); the outcomes
    come back in the order of ``jobs``. ``on_outcome`` is called as each one arrives (the progress bar)."""
    workers = check_workers(workers)
    ray = init(address, num_cpus=workers, modules=modules)
    if not jobs:
        return []
    n = workers if workers is not None else max(int(ray.cluster_resources().get("CPU", 1)), 1)
    n = min(n, len(jobs))
    actors = _actors(ray, n, tuple(modules))
    pending: dict[Any, int] = {}
    queue = list(jobs)
    outcomes: dict[int, EpisodeOutcome] = {}
    free = list(range(n))
    try:
        while queue or pending:
            while free and queue:
                k = free.pop()
                pending[actors[k].run.remote(queue.pop(0))] = k
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                free.append(pending.pop(ref))
                try:
                    out: EpisodeOutcome = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:  # the worker's own exception, as local would raise it
                    raise exc.as_instanceof_cause() from None
                outcomes[out.index] = out
                if on_outcome is not None:
                    on_outcome(out)
    except BaseException:
        for actor in actors:  # a worker may be mid-episode: start afresh next time
            ray.kill(actor)
        _ACTORS.clear()
        raise
    return [outcomes[j.index] for j in jobs]


_ACTORS: dict[tuple[str, tuple[str, ...]], list[Any]] = {}


def _actors(ray: Any, n: int, modules: tuple[str, ...]) -> list[Any]:
    """``n`` episode workers of this Ray job importing ``modules``, started once and reused by later calls
    (a worker keeps its envs: an env is made once per worker process)."""
    key = (ray.get_runtime_context().get_job_id(), modules)
    pool = _ACTORS.setdefault(key, [])
    actor_cls = ray.remote(num_cpus=1)(EpisodeWorker)
    while len(pool) < n:
        pool.append(actor_cls.remote(list(modules)))
    return pool[:n]
