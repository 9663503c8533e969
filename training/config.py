"""Typed training configuration and the per-environment hyperparameter files.

Hyperparameter files
--------------------
One YAML file per algorithm, ``training/hyperparams/{ppo,sac,td3}.yml``, keyed by env id (as
rl-baselines3-zoo does). An entry may contain:

``policy``
    an SB3 policy alias of the algorithm: ``MlpPolicy``, ``CnnPolicy`` or ``MultiInputPolicy``.
``policy_kwargs``
    keyword arguments of that policy class. Class-valued entries are *names* looked up in a registry,
    never evaluated: ``features_extractor_class`` in :data:`policies.extractors.FEATURE_EXTRACTORS`,
    ``activation_fn`` in :data:`ACTIVATIONS`, ``optimizer_class`` in :data:`OPTIMIZERS`.
``normalize``, ``normalize_kwargs``
    wrap the training env in ``VecNormalize`` (keyword arguments of ``VecNormalize``); image keys are
    never normalised.
``action_noise``
    off-policy exploration noise, ``{type: normal | ornstein-uhlenbeck, std: float}``.
``n_timesteps``, ``n_envs``
    defaults for ``--timesteps`` and ``--n-envs``.
``obs_modes``
    per observation mode overrides, ``{dict: {...}, image: {...}, features: {...}}``, merged over the
    entry when the env is made with that ``obs_mode`` (``--env-kwargs obs_mode:dict`` or the env's
    default); this is where ``UltrasoundExtractor`` is made the default for image and dict modes.
anything else
    a keyword argument of the algorithm's constructor (``learning_rate``, ``n_steps``, ``batch_size``,
    ``buffer_size``, …). ``learning_rate``, ``clip_range`` and ``clip_range_vf`` also accept
    ``lin_<x>``: a schedule decaying linearly from ``x`` to 0.

Unknown keys raise :class:`rus_gym.errors.UnknownNameError` naming the key, the closest valid keys
and all allowed ones; values of the wrong type raise ``ValueError`` naming the key and the value.

The run's whole configuration is a frozen :class:`TrainConfig`, saved as ``DIR/config.yaml``.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Final

import numpy as np
import yaml
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, OrnsteinUhlenbeckActionNoise
from stable_baselines3.common.utils import LinearSchedule
from torch import nn, optim

from policies.extractors import FEATURE_EXTRACTORS
from rus_gym.cli_args import parse_env_kwargs
from rus_gym.errors import UnknownNameError, check_choice

__all__ = [
    "ACTIVATIONS",
    "ALGOS",
    "HYPERPARAMS_DIR",
    "OPTIMIZERS",
    "Hyperparams",
    "TrainConfig",
    "load_hyperparams",
    "parse_env_kwargs",
    "thaw",
]

#: Algorithms the CLI trains, by their command-line name.
ALGOS: Final[Mapping[str, type[BaseAlgorithm]]] = MappingProxyType({"ppo": PPO, "sac": SAC, "td3": TD3})
ACTIVATIONS: Final[Mapping[str, type[nn.Module]]] = MappingProxyType(
    {
        "ReLU": nn.ReLU,
        "Tanh": nn.Tanh,
        "ELU": nn.ELU,
        "LeakyReLU": nn.LeakyReLU,
        "GELU": nn.GELU,
        "SiLU": nn.SiLU,
    }
)
OPTIMIZERS: Final[Mapping[str, type[optim.Optimizer]]] = MappingProxyType(
    {"Adam": optim.Adam, "AdamW": optim.AdamW, "RMSprop": optim.RMSprop}
)
_CLASS_REGISTRIES: Final[Mapping[str, Mapping[str, Any]]] = MappingProxyType(
    {
        "features_extractor_class": FEATURE_EXTRACTORS,
        "activation_fn": ACTIVATIONS,
        "optimizer_class": OPTIMIZERS,
    }
)
HYPERPARAMS_DIR: Final[Path] = Path(__file__).resolve().parent / "hyperparams"

_RESERVED_KEYS: Final[frozenset[str]] = frozenset(
    {
        "policy",
        "policy_kwargs",
        "normalize",
        "normalize_kwargs",
        "action_noise",
        "n_timesteps",
        "n_envs",
        "obs_modes",
    }
)
# Constructor arguments the CLI sets itself.
_CLI_OWNED: Final[frozenset[str]] = frozenset(
    {
        "self",
        "policy",
        "env",
        "tensorboard_log",
        "policy_kwargs",
        "verbose",
        "seed",
        "device",
        "_init_setup_model",
        "action_noise",
    }
)
_SCHEDULE_KEYS: Final[frozenset[str]] = frozenset({"learning_rate", "clip_range", "clip_range_vf"})
_NOISE_TYPES: Final[tuple[str, ...]] = ("normal", "ornstein-uhlenbeck")
_OBS_MODES: Final[tuple[str, ...]] = ("dict", "image", "features")
_VECNORMALIZE_KEYS: Final[frozenset[str]] = frozenset(
    {"norm_obs", "norm_reward", "clip_obs", "clip_reward", "gamma", "epsilon", "norm_obs_keys"}
)


def _freeze(value: Any) -> Any:
    """Dicts → read-only mappings, lists → tuples, recursively (so a frozen config is frozen all the way)."""
    if isinstance(value, Mapping):
        return MappingProxyType({str(k): _freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    return value


def thaw(value: Any) -> Any:
    """The inverse of :func:`_freeze`: plain dicts and lists (what SB3, gymnasium.make and YAML expect)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return [thaw(v) for v in value]
    return value


def algo_class(algo: str) -> type[BaseAlgorithm]:
    """The SB3 class of ``algo`` (``"ppo"``, ``"sac"``, ``"td3"``); :class:`UnknownNameError` otherwise."""
    return ALGOS[check_choice("algo", algo, ALGOS)]


def algo_kwarg_defaults(algo: str) -> dict[str, Any]:
    """The algorithm's constructor arguments a hyperparameter file may set, with their defaults."""
    sig = inspect.signature(algo_class(algo).__init__)
    return {n: p.default for n, p in sig.parameters.items() if n not in _CLI_OWNED}


def _check_type(where: str, key: str, value: Any, default: Any) -> None:
    is_number = isinstance(value, int | float) and not isinstance(value, bool)
    if key in _SCHEDULE_KEYS:
        if value is None and default is None:
            return
        if is_number or (isinstance(value, str) and _parse_lin(value) is not None):
            return
        raise ValueError(f"{where}: {key}={value!r} is not valid; allowed: a number or 'lin_<number>'")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{where}: {key}={value!r} is not valid; allowed: true or false")
    elif isinstance(default, float) and not is_number:
        raise ValueError(f"{where}: {key}={value!r} is not valid; allowed: a number (write 1.0e-3, not 1e-3)")
    elif isinstance(default, int) and not (
        isinstance(value, int | list | tuple) and not isinstance(value, bool)
    ):
        raise ValueError(f"{where}: {key}={value!r} is not valid; allowed: an integer")


def _parse_lin(text: str) -> float | None:
    if not text.startswith("lin_"):
        return None
    try:
        return float(text[4:])
    except ValueError:
        return None


@dataclass(frozen=True)
class Hyperparams:
    """The hyperparameters of one (algorithm, env id, obs mode), as read from a YAML entry.

    Class-valued policy arguments stay names here (so the config is YAML-serialisable); they are
    resolved by :meth:`resolved_policy_kwargs`.
    """

    algo: str
    policy: str = "MlpPolicy"
    policy_kwargs: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    algo_kwargs: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    normalize: bool = False
    normalize_kwargs: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    action_noise: Mapping[str, Any] | None = None
    n_timesteps: int | None = None
    n_envs: int | None = None

    @classmethod
    def from_entry(cls, algo: str, entry: Mapping[str, Any], where: str = "hyperparams") -> Hyperparams:
        """Validate a YAML entry (``obs_modes`` already merged) and build the config; see the module doc."""
        algo = check_choice("algo", algo, ALGOS)
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where}={entry!r} is not valid; allowed: a mapping of hyperparameter keys")
        defaults = algo_kwarg_defaults(algo)
        allowed = sorted((_RESERVED_KEYS - {"obs_modes"}) | defaults.keys())
        for key in entry:
            if key not in allowed:
                raise UnknownNameError(f"hyperparameter key in {where}", key, allowed)
        algo_kwargs = {k: v for k, v in entry.items() if k in defaults}
        for key, value in algo_kwargs.items():
            _check_type(where, key, value, defaults[key])
        policy = str(entry.get("policy", "MlpPolicy"))
        policy_cls = algo_class(algo).policy_aliases.get(policy)
        if policy_cls is None:
            raise UnknownNameError(f"policy in {where}", policy, algo_class(algo).policy_aliases)
        policy_kwargs = dict(entry.get("policy_kwargs") or {})
        policy_params = set(inspect.signature(policy_cls.__init__).parameters) - {
            "self",
            "observation_space",
            "action_space",
            "lr_schedule",
        }
        for key, value in policy_kwargs.items():
            if key not in policy_params:
                raise UnknownNameError(f"policy_kwargs key in {where}", key, policy_params)
            if key in _CLASS_REGISTRIES:
                check_choice(f"{where}: policy_kwargs.{key}", value, _CLASS_REGISTRIES[key])
        normalize = entry.get("normalize", False)
        if not isinstance(normalize, bool):
            raise ValueError(f"{where}: normalize={normalize!r} is not valid; allowed: true or false")
        normalize_kwargs = dict(entry.get("normalize_kwargs") or {})
        for key in normalize_kwargs:
            if key not in _VECNORMALIZE_KEYS:
                raise UnknownNameError(f"normalize_kwargs key in {where}", key, _VECNORMALIZE_KEYS)
        noise = entry.get("action_noise")
        if noise is not None:
            if algo == "ppo":
                raise ValueError(f"{where}: action_noise is not valid for algo='ppo'; allowed: sac, td3")
            if not isinstance(noise, Mapping) or set(noise) != {"type", "std"}:
                raise ValueError(
                    f"{where}: action_noise={noise!r} is not valid; allowed: {{type: ..., std: ...}}"
                )
            check_choice(f"{where}: action_noise.type", noise["type"], _NOISE_TYPES)
            if not isinstance(noise["std"], int | float) or noise["std"] <= 0:
                raise ValueError(f"{where}: action_noise.std={noise['std']!r}; allowed: a positive number")
        for key in ("n_timesteps", "n_envs"):
            value = entry.get(key)
            if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value < 1):
                raise ValueError(f"{where}: {key}={value!r} is not valid; allowed: a positive integer")
        return cls(
            algo=algo,
            policy=policy,
            policy_kwargs=_freeze(policy_kwargs),
            algo_kwargs=_freeze(algo_kwargs),
            normalize=normalize,
            normalize_kwargs=_freeze(normalize_kwargs),
            action_noise=_freeze(noise) if noise is not None else None,
            n_timesteps=entry.get("n_timesteps"),
            n_envs=entry.get("n_envs"),
        )

    def resolved_policy_kwargs(self) -> dict[str, Any]:
        """``policy_kwargs`` with class names replaced by the registered classes."""
        out = thaw(self.policy_kwargs)
        for key, registry in _CLASS_REGISTRIES.items():
            if key in out:
                out[key] = registry[out[key]]
        return out

    def resolved_algo_kwargs(self, action_dim: int | None = None) -> dict[str, Any]:
        """Constructor keyword arguments of the algorithm: schedules built, ``train_freq`` as a tuple,
        and the action noise (which needs the action dimension)."""
        out = thaw(self.algo_kwargs)
        for key in _SCHEDULE_KEYS & out.keys():
            if isinstance(out[key], str):
                start = _parse_lin(out[key])
                assert start is not None  # checked by from_entry
                out[key] = LinearSchedule(start=start, end=0.0, end_fraction=1.0)
        if isinstance(out.get("train_freq"), list):
            out["train_freq"] = tuple(out["train_freq"])
        if self.action_noise is not None:
            if action_dim is None:
                raise ValueError("action_dim=None; allowed: the action dimension, needed for action_noise")
            out["action_noise"] = make_action_noise(
                self.action_noise["type"], self.action_noise["std"], action_dim
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain, YAML-serialisable form (the inverse of :meth:`from_dict`)."""
        return {k: thaw(v) for k, v in self.__dict__.items()}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Hyperparams:
        """Rebuild from :meth:`to_dict` output (as read back from ``config.yaml``)."""
        entry = {k: v for k, v in data.items() if k not in ("algo", "algo_kwargs") and v is not None}
        entry.update(data.get("algo_kwargs") or {})
        return cls.from_entry(str(data["algo"]), entry, where="config.yaml hyperparams")


def make_action_noise(kind: str, std: float, action_dim: int) -> ActionNoise:
    """Gaussian or Ornstein–Uhlenbeck exploration noise of standard deviation ``std`` per action dim."""
    kind = check_choice("action_noise.type", kind, _NOISE_TYPES)
    mean, sigma = np.zeros(action_dim), float(std) * np.ones(action_dim)
    if kind == "normal":
        return NormalActionNoise(mean=mean, sigma=sigma)
    return OrnsteinUhlenbeckActionNoise(mean=mean, sigma=sigma)


def read_hyperparams_file(path: str | Path) -> dict[str, Any]:
    """Read a hyperparameter YAML file (a mapping env id → entry) with ``yaml.safe_load``."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"hyperparams={str(path)!r} does not exist; allowed: a YAML file keyed by env id"
        )
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"hyperparams={str(path)!r} is not valid YAML: {e}") from e
    if not isinstance(data, dict) or not all(isinstance(v, dict | type(None)) for v in data.values()):
        raise ValueError(
            f"hyperparams={str(path)!r} is not valid; allowed: a mapping env id → mapping of keys"
        )
    return data


def load_hyperparams(
    algo: str, env_id: str, obs_mode: str | None = None, path: str | Path | None = None
) -> Hyperparams:
    """Hyperparameters for ``env_id`` from ``path`` (default ``training/hyperparams/<algo>.yml``),
    with the ``obs_modes[obs_mode]`` overrides merged in.

    Raises:
        UnknownNameError: ``algo`` unknown, ``env_id`` has no entry in the file, or a key is unknown.
        ValueError: a value has the wrong type.
    """
    algo = check_choice("algo", algo, ALGOS)
    path = Path(path) if path is not None else HYPERPARAMS_DIR / f"{algo}.yml"
    data = read_hyperparams_file(path)
    if env_id not in data:
        raise UnknownNameError(f"env (no entry in {path})", env_id, data)
    entry = dict(data[env_id] or {})
    where = f"{path} [{env_id}]"
    overrides = entry.pop("obs_modes", None) or {}
    if not isinstance(overrides, dict):
        raise ValueError(f"{where}: obs_modes={overrides!r} is not valid; allowed: a mapping obs mode → keys")
    for mode in overrides:
        check_choice(f"obs_modes key in {where}", mode, _OBS_MODES)
    if obs_mode is not None and obs_mode in overrides:
        override = dict(overrides[obs_mode] or {})
        merged_pk = {**(entry.get("policy_kwargs") or {}), **(override.pop("policy_kwargs", None) or {})}
        entry.update(override)
        if merged_pk:
            entry["policy_kwargs"] = merged_pk
        where = f"{where} obs_modes.{obs_mode}"
    return Hyperparams.from_entry(algo, entry, where=where)


_VEC_KINDS: Final[tuple[str, ...]] = ("subproc", "dummy", "ray")


@dataclass(frozen=True)
class TrainConfig:
    """Everything that determines a training run; saved as ``DIR/config.yaml`` and reused by ``--resume``.

    Attributes:
        algo: ``ppo``, ``sac`` or ``td3``.
        env_id: a registered Gymnasium env id.
        env_kwargs: keyword arguments of ``gymnasium.make`` for both training and evaluation envs
            (the CLI adds ``subjects="train"`` / ``"val"`` when the env accepts it).
        hyperparams: the resolved hyperparameter entry.
        hyperparams_file: the YAML file it came from.
        timesteps: total environment steps to train for.
        n_envs: parallel training envs.
        seed: seed of the algorithm (``seed=``) and of the envs (``seed + rank``).
        out: the run directory.
        eval_freq: evaluate every this many total env steps (0: never).
        eval_episodes: episodes per evaluation.
        checkpoint_freq: checkpoint every this many total env steps (0: only on interrupt and at the end).
        vec: ``subproc``, ``dummy`` or ``ray`` vectorisation (``ray``: the envs in Ray actors,
            ``--backend ray``).
        init_from: a model ``.zip`` whose weights (and VecNormalize statistics) the new run starts from
            (:mod:`training.warm_start`), or ``None`` for a fresh policy.
        init_new_features: observation features ``init_from`` was not trained with (names or indices).
        bc_expert: a policy spec the new policy is first cloned from (:mod:`training.bc`), or ``None``.
        bc_timesteps: env steps of the expert's demonstrations (with ``bc_expert``).
    """

    algo: str
    env_id: str
    env_kwargs: Mapping[str, Any]
    hyperparams: Hyperparams
    hyperparams_file: str
    timesteps: int
    n_envs: int
    seed: int
    out: str
    eval_freq: int = 10_000
    eval_episodes: int = 5
    checkpoint_freq: int = 10_000
    vec: str = "subproc"
    init_from: str | None = None
    init_new_features: tuple[str, ...] = ()
    bc_expert: str | None = None
    bc_timesteps: int = 0

    def __post_init__(self) -> None:
        check_choice("algo", self.algo, ALGOS)
        check_choice("vec", self.vec, _VEC_KINDS)
        for name in ("timesteps", "n_envs"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name}={value!r} is not valid; allowed: a positive integer")
        for name in ("eval_freq", "eval_episodes", "checkpoint_freq", "seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name}={value!r} is not valid; allowed: an integer >= 0")
        if self.eval_freq > 0 and self.eval_episodes < 1:
            raise ValueError(
                f"eval_episodes={self.eval_episodes!r} is not valid; allowed: >= 1 when eval_freq > 0"
            )
        if self.hyperparams.algo != self.algo:
            raise ValueError(f"hyperparams.algo={self.hyperparams.algo!r} does not match algo={self.algo!r}")
        object.__setattr__(self, "env_kwargs", _freeze(dict(self.env_kwargs)))
        object.__setattr__(self, "init_new_features", tuple(str(n) for n in self.init_new_features))
        if self.init_new_features and self.init_from is None:
            raise ValueError(f"init_new_features={list(self.init_new_features)!r} needs init_from (a model .zip)")
        if self.bc_expert is not None:
            if not isinstance(self.bc_timesteps, int) or isinstance(self.bc_timesteps, bool) or self.bc_timesteps < 1:
                raise ValueError(f"bc_timesteps={self.bc_timesteps!r} is not valid; allowed: a positive integer "
                                 "with bc_expert")
            if self.init_from is not None:
                raise ValueError(f"bc_expert={self.bc_expert!r} and init_from={self.init_from!r}; allowed: one way "
                                 "to start the policy")
        elif self.bc_timesteps:
            raise ValueError(f"bc_timesteps={self.bc_timesteps!r} needs bc_expert (a policy spec)")

    def to_dict(self) -> dict[str, Any]:
        """Plain, YAML-serialisable form."""
        out = {k: thaw(v) for k, v in self.__dict__.items() if k != "hyperparams"}
        out["hyperparams"] = self.hyperparams.to_dict()
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TrainConfig:
        """Rebuild from :meth:`to_dict` output; unknown keys raise :class:`UnknownNameError`."""
        allowed = [f for f in cls.__dataclass_fields__]
        for key in data:
            if key not in allowed:
                raise UnknownNameError("config key", key, allowed)
        kwargs = dict(data)
        kwargs["hyperparams"] = Hyperparams.from_dict(data["hyperparams"])
        return cls(**kwargs)
