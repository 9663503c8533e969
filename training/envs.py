"""Building the training and evaluation environments of a run.

Generic over any registered Gymnasium env id. For envs whose constructor takes a ``subjects``
argument (the RUS environments), training envs get ``subjects="train"`` (unless the user chose a
list of ids) and the evaluation env always gets ``subjects="val"``; the ``test`` subjects are
never used during training.
"""

from __future__ import annotations

import importlib
import inspect
import multiprocessing
import signal
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from rus_gym.errors import UnknownNameError, check_choice

from .config import Hyperparams

__all__ = [
    "VEC_KINDS",
    "EnvFactory",
    "check_env_id",
    "check_env_kwargs",
    "env_accepts",
    "make_vec_env",
    "obs_mode_of",
    "split_env_kwargs",
    "wrap_normalize",
]

SPLITS = ("train", "val")
VEC_KINDS = ("subproc", "dummy", "ray")


def check_env_id(env_id: str) -> str:
    """Return ``env_id`` if it is registered (after ``import rus_gym`` has registered the suite's ids),
    else raise :class:`UnknownNameError` suggesting the closest registered ids.

    As in ``gymnasium.make``, ``"some.module:EnvId-v0"`` first imports ``some.module`` (which registers
    ``EnvId-v0``); the ``module:`` prefix is kept, so that worker processes import it too.
    """
    import rus_gym  # noqa: F401  (registers the suite's env ids)

    module, sep, name = env_id.rpartition(":")
    if sep:
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise ValueError(f"env={env_id!r}: module {module!r} cannot be imported: {e}") from e
    if name not in gym.registry:
        raise UnknownNameError("env", name, gym.registry.keys())
    return env_id


def _spec(env_id: str) -> gym.envs.registration.EnvSpec:
    return gym.spec(check_env_id(env_id).rpartition(":")[2])


def _entry_point(env_id: str) -> Any:
    """The spec's entry point (class or factory), or ``None``."""
    ep = _spec(env_id).entry_point
    return load_env_creator(ep) if isinstance(ep, str) else ep


def _constructor_parameters(env_id: str) -> Mapping[str, inspect.Parameter]:
    creator = _entry_point(env_id)
    if creator is None:
        return {}
    target = creator.__init__ if inspect.isclass(creator) else creator
    try:
        return inspect.signature(target).parameters
    except (TypeError, ValueError):
        return {}


def env_accepts(env_id: str, name: str) -> bool:
    """Whether ``gymnasium.make(env_id, **{name: ...})`` is meant to work: ``name`` is in the spec's
    kwargs or an explicitly named parameter of the entry point (a bare ``**kwargs`` does not count)."""
    if name in (_spec(env_id).kwargs or {}):
        return True
    param = _constructor_parameters(env_id).get(name)
    return param is not None and param.kind in (param.POSITIONAL_OR_KEYWORD, param.KEYWORD_ONLY)


def feature_names_of(env_id: str) -> tuple[str, ...] | None:
    """The names of the entry point's ``features`` observation (its :class:`~rus_gym.envs.features.FeatureTable`),
    or ``None`` for envs without one."""
    names = getattr(getattr(_entry_point(env_id), "features", None), "names", None)
    return tuple(names) if names is not None else None


def obs_mode_of(env_id: str, env_kwargs: Mapping[str, Any]) -> str | None:
    """The ``obs_mode`` the env will be made with: from ``env_kwargs``, else the spec's kwargs, else the
    constructor's default; ``None`` for envs without observation modes."""
    if "obs_mode" in env_kwargs:
        return str(env_kwargs["obs_mode"])
    spec_kwargs = _spec(env_id).kwargs or {}
    if "obs_mode" in spec_kwargs:
        return str(spec_kwargs["obs_mode"])
    param = _constructor_parameters(env_id).get("obs_mode")
    if param is None or param.default is inspect.Parameter.empty:
        return None
    default = param.default
    return str(getattr(default, "value", default))  # an Enum default → its value


# Keyword arguments of gymnasium.make itself (not passed to the env's constructor).
_MAKE_KWARGS = (
    "max_episode_steps",
    "autoreset",
    "apply_api_compatibility",
    "disable_env_checker",
    "render_mode",
)


def check_env_kwargs(env_id: str, env_kwargs: Mapping[str, Any]) -> None:
    """:class:`UnknownNameError` (with the closest names) for a key the env's constructor does not take;
    no check when the constructor takes ``**kwargs``."""
    params = _constructor_parameters(env_id)
    if not params or any(p.kind == p.VAR_KEYWORD for p in params.values()):
        return
    allowed = {n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)} - {"self"}
    allowed |= set(_spec(env_id).kwargs or {}) | set(_MAKE_KWARGS)
    for key in env_kwargs:
        if key not in allowed:
            raise UnknownNameError(f"--env-kwargs key for {env_id}", key, allowed)


def split_env_kwargs(env_id: str, env_kwargs: Mapping[str, Any], split: str) -> dict[str, Any]:
    """``env_kwargs`` for the ``train`` or ``val`` envs: adds ``subjects`` when the env accepts it.

    Training envs keep a user-given ``subjects`` list (never the ``test`` split); the evaluation env
    always uses ``subjects="val"``.
    """
    check_choice("split", split, SPLITS)
    out = dict(env_kwargs)
    if out.get("subjects") in ("test", "val"):
        raise ValueError(
            f"env_kwargs subjects={out['subjects']!r} is not valid for training; allowed: 'train' or a "
            "list of ids (evaluation runs on 'val' by itself; 'test' is kept for the final reports)"
        )
    if env_accepts(env_id, "subjects"):
        if split == "val":
            out["subjects"] = "val"
        else:
            out.setdefault("subjects", "train")
    elif "subjects" in out:
        raise ValueError(
            f"env_kwargs subjects={out['subjects']!r}: env {env_id!r} takes no subjects argument"
        )
    return out


@dataclass(frozen=True)
class EnvFactory:
    """A picklable ``() -> gym.Env`` for (Subproc)VecEnv: ``gymnasium.make`` + ``Monitor``.

    In a worker process it ignores SIGINT and SIGTERM, so that Ctrl-C in a terminal (delivered to the
    whole process group) reaches only the trainer, which then saves a checkpoint and closes the workers.
    """

    env_id: str
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    monitor_file: str | None = None
    append_monitor: bool = False

    def __call__(self) -> gym.Env:
        if multiprocessing.parent_process() is not None:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            import rus_gym  # noqa: F401  (a fresh worker has to register the suite's ids)
        env = gym.make(self.env_id, **dict(self.env_kwargs))
        return Monitor(env, filename=self.monitor_file, override_existing=not self.append_monitor)


def make_vec_env(
    env_id: str,
    env_kwargs: Mapping[str, Any],
    n_envs: int,
    seed: int,
    vec: str = "subproc",
    monitor_dir: str | Path | None = None,
    monitor_prefix: str = "train",
    append_monitor: bool = False,
    address: str | None = None,
) -> VecEnv:
    """``n_envs`` copies of the env, seeded ``seed, seed + 1, …``, in a SubprocVecEnv (``vec="subproc"``
    and ``n_envs > 1``), a DummyVecEnv, or Ray actors (``vec="ray"``: :class:`training.ray_vec_env.RayVecEnv`
    on the cluster at ``address``, default a local Ray instance). Each copy is wrapped in ``Monitor``, logging to
    ``monitor_dir/<prefix>_<rank>.monitor.csv`` when ``monitor_dir`` is given."""
    check_choice("vec", vec, VEC_KINDS)
    if n_envs < 1:
        raise ValueError(f"n_envs={n_envs!r} is not valid; allowed: a positive integer")
    if monitor_dir is not None:
        Path(monitor_dir).mkdir(parents=True, exist_ok=True)
    factories: list[Callable[[], gym.Env]] = [
        EnvFactory(
            env_id,
            dict(env_kwargs),
            str(Path(monitor_dir) / f"{monitor_prefix}_{rank}") if monitor_dir is not None else None,
            append_monitor,
        )
        for rank in range(n_envs)
    ]
    if vec == "ray":
        from .ray_vec_env import RayVecEnv

        module, sep, _ = env_id.rpartition(":")
        venv: VecEnv = RayVecEnv(factories, address=address, modules=[module] if sep else [])
    elif vec == "subproc" and n_envs > 1:
        venv = SubprocVecEnv(factories)
    else:
        venv = DummyVecEnv(factories)
    venv.seed(seed)
    return venv


def _normalize_kwargs(venv: VecEnv, hyperparams: Hyperparams) -> dict[str, Any]:
    kwargs = dict(hyperparams.normalize_kwargs)
    space = venv.observation_space
    if isinstance(space, gym.spaces.Dict) and "norm_obs_keys" not in kwargs:
        # Images are scaled by the policy (uint8 / 255); normalising them would waste the texture.
        kwargs["norm_obs_keys"] = [
            k for k, s in space.spaces.items() if not is_image_space(s, check_channels=False)
        ]
    elif isinstance(space, gym.spaces.Box) and is_image_space(space, check_channels=False):
        kwargs["norm_obs"] = False
    if "norm_obs_keys" in kwargs:
        kwargs["norm_obs_keys"] = list(kwargs["norm_obs_keys"])
    return kwargs


def wrap_normalize(
    venv: VecEnv, hyperparams: Hyperparams, training: bool, stats_file: str | Path | None = None
) -> VecEnv:
    """Wrap in ``VecNormalize`` if the hyperparameters ask for it (else return ``venv``).

    ``stats_file``: restore the running statistics saved by a checkpoint. An evaluation env
    (``training=False``) neither updates the statistics nor normalises the reward.
    """
    if not hyperparams.normalize:
        return venv
    if stats_file is not None:
        wrapped = VecNormalize.load(str(stats_file), venv)
    else:
        wrapped = VecNormalize(venv, **_normalize_kwargs(venv, hyperparams))
    wrapped.training = training
    if not training:
        wrapped.norm_reward = False
    return wrapped
