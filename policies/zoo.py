"""Trained agents shipped in ``policies/zoo/<env id>/<algo>[/<variant>]/`` and their loader.

Each entry directory holds

- ``model.zip`` — the SB3 model (the run's best model on the ``val`` subjects);
- ``meta.json`` — the command that produced it, env id and kwargs, observation and action spaces,
  training time on the machine that trained it, timesteps, git commit, package versions;
- ``curve.png`` — its training curve;
- ``vecnormalize.pkl`` — the observation-normalisation statistics, when the run used them.

Entries are written by ``python -m training.export RUN_DIR --name RusCardiac-v0/ppo``.

A model file is a pickle: **loading it runs code**. Load only files you trust.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import gymnasium as gym
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from rus_gym.errors import CorruptFileError, UnknownNameError

from .normalize import normalized_predict

__all__ = ["ZOO_DIR", "ZooEntry", "available", "detect_algo", "entry", "load", "load_file", "stats_file_for"]

ZOO_DIR: Final[Path] = Path(__file__).resolve().parent / "zoo"
_ALGOS: Final[dict[str, type[BaseAlgorithm]]] = {"ppo": PPO, "sac": SAC, "td3": TD3}
# Attributes SB3 saves in the zip's "data" that only one of the algorithms has.
_SIGNATURE_KEYS: Final[tuple[tuple[str, str], ...]] = (
    ("target_policy_noise", "td3"),
    ("target_entropy", "sac"),
    ("clip_range", "ppo"),
)


@dataclass(frozen=True)
class ZooEntry:
    """The files of one zoo entry and its ``meta.json``."""

    name: str
    directory: Path
    meta: dict[str, Any]

    @property
    def model_path(self) -> Path:
        """``model.zip`` of the entry."""
        return self.directory / "model.zip"

    @property
    def vecnormalize_path(self) -> Path | None:
        """``vecnormalize.pkl`` of the entry, or ``None`` when the run did not normalise observations."""
        path = self.directory / "vecnormalize.pkl"
        return path if path.is_file() else None


def available(zoo_dir: str | Path = ZOO_DIR) -> list[str]:
    """Names of the zoo entries (``"RusCardiac-v0/ppo"``, …): directories holding ``model.zip`` and
    ``meta.json``."""
    root = Path(zoo_dir)
    if not root.is_dir():
        return []
    return sorted(
        p.parent.relative_to(root).as_posix()
        for p in root.rglob("meta.json")
        if (p.parent / "model.zip").is_file()
    )


def _read_meta(path: Path) -> dict[str, Any]:
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CorruptFileError(f"meta={str(path)!r} is not valid JSON: {e}") from e
    if not isinstance(meta, dict):
        raise CorruptFileError(f"meta={str(path)!r} is not a JSON object")
    return meta


def entry(name: str, zoo_dir: str | Path = ZOO_DIR) -> ZooEntry:
    """The zoo entry ``name``; :class:`UnknownNameError` (with the closest names) if there is none."""
    names = available(zoo_dir)
    if name not in names:
        raise UnknownNameError("name", name, names)
    directory = Path(zoo_dir) / name
    return ZooEntry(name, directory, _read_meta(directory / "meta.json"))


def _zip_data(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"path={str(path)!r} does not exist; allowed: an SB3 model .zip")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            missing = {"data", "policy.pth"} - names
            if missing:
                raise CorruptFileError(
                    f"model={str(path)!r} is not an SB3 model: no {', '.join(sorted(missing))}"
                )
            data = json.loads(zf.read("data"))
    except (zipfile.BadZipFile, OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"model={str(path)!r} is not a readable SB3 model zip: {e}") from e
    if not isinstance(data, dict):
        raise CorruptFileError(f"model={str(path)!r}: its 'data' is not a JSON object")
    return data


def detect_algo(path: str | Path) -> str:
    """The algorithm of an SB3 model zip (``"ppo"``, ``"sac"``, ``"td3"``): from a ``meta.json`` beside it,
    else from the attributes SB3 stored in the zip."""
    path = Path(path)
    meta_path = path.parent / "meta.json"
    if meta_path.is_file():
        algo = _read_meta(meta_path).get("algo")
        if algo in _ALGOS:
            return str(algo)
    data = _zip_data(path)
    for key, algo in _SIGNATURE_KEYS:
        if key in data:
            return algo
    raise CorruptFileError(f"model={str(path)!r}: cannot tell its algorithm; allowed: {', '.join(_ALGOS)}")


def _spaces_of(env: gym.Env | VecEnv) -> tuple[gym.Space, gym.Space]:
    return env.observation_space, env.action_space


def check_spaces(model: BaseAlgorithm, env: gym.Env | VecEnv, source: str = "model") -> None:
    """``ValueError`` naming both spaces when ``model`` was trained on other observation/action spaces."""
    obs_space, act_space = _spaces_of(env)
    if model.observation_space != obs_space:
        raise ValueError(
            f"{source} observation space {model.observation_space} does not match "
            f"the env's observation space {obs_space}"
        )
    if model.action_space != act_space:
        raise ValueError(
            f"{source} action space {model.action_space} does not match the env's action space {act_space}"
        )


def _read_normalizer(path: Path) -> VecNormalize:
    try:
        with path.open("rb") as f:
            vecnorm = pickle.load(f)
    except Exception as e:  # unpickling a damaged file raises anything
        raise CorruptFileError(f"vecnormalize={str(path)!r} cannot be read: {type(e).__name__}: {e}") from e
    if not isinstance(vecnorm, VecNormalize):
        raise CorruptFileError(
            f"vecnormalize={str(path)!r} holds a {type(vecnorm).__name__}, not VecNormalize"
        )
    vecnorm.training = False
    vecnorm.norm_reward = False
    return vecnorm


def _normalize_inputs(model: BaseAlgorithm, vecnorm: VecNormalize) -> None:
    """Make ``model.predict`` take raw observations: it normalises them with the training statistics
    first (as the VecNormalize wrapper did during training). ``model.obs_normalizer`` holds them."""
    setattr(model, "predict", normalized_predict(model.predict, vecnorm))  # noqa: B010  (shadows the method)
    setattr(model, "obs_normalizer", vecnorm)  # noqa: B010


def matching_key(model: BaseAlgorithm, env: gym.Env | VecEnv) -> str | None:
    """The key of ``env``'s ``Dict`` observation space whose subspace is the model's observation space
    (e.g. ``"features"`` for an agent trained with ``obs_mode="features"`` run on a ``"dict"`` env), else
    ``None`` (also when the spaces match as they are)."""
    obs_space = env.observation_space
    if model.observation_space == obs_space or not isinstance(obs_space, gym.spaces.Dict):
        return None
    for key, sub in obs_space.spaces.items():
        if model.observation_space == sub:
            return key
    return None


def _select_key(model: BaseAlgorithm, key: str) -> None:
    """Make ``model.predict`` take the env's dict observations and read only ``obs[key]``."""
    inner_predict = model.predict

    def predict(
        observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = False
    ) -> Any:
        return inner_predict(observation[key], state, episode_start, deterministic)

    predict.__doc__ = inner_predict.__doc__
    setattr(model, "predict", predict)  # noqa: B010
    setattr(model, "observation_key", key)  # noqa: B010


def load_file(
    path: str | Path, env_id: str | None = None, env: gym.Env | VecEnv | None = None, **env_kwargs: Any
) -> BaseAlgorithm:
    """Load the SB3 model at ``path`` (any ``.zip``), detecting its algorithm (:func:`detect_algo`).

    Args:
        path: the model file. **Loading runs code from it: only trusted files.**
        env_id: check the model against this env: its ``meta.json`` (if any) must name the same env id,
            and its spaces must match ``gymnasium.make(env_id, **env_kwargs)``'s.
        env: check the model against this env instance and attach it (``model.get_env()``). A model trained
            on one entry of a dict observation (``obs_mode="features"``) also runs on the ``"dict"`` env: its
            ``predict`` then takes the dict and reads that entry (``model.observation_key``); it is not
            attached then.

    When the run's statistics lie beside ``path`` (:func:`stats_file_for`: ``vecnormalize.pkl``, or
    ``best_vecnormalize.pkl`` beside ``best_model.zip`` and so on: the run normalised observations), the returned
    model's ``predict`` takes *raw* observations and normalises them itself with those statistics
    (kept in ``model.obs_normalizer``), so ``model.predict(env_obs)`` and
    ``evaluate_policy(model, env)`` are right without a VecNormalize wrapper. (Continuing training on
    such a model needs the statistics as a VecNormalize wrapper instead.)

    Raises:
        CorruptFileError: not a readable SB3 model.
        ValueError: the model was trained for another env id or on other spaces (both are named).
    """
    path = Path(path)
    algo = detect_algo(path)
    meta_path = path.parent / "meta.json"
    meta = _read_meta(meta_path) if meta_path.is_file() else {}
    if env_id is not None and meta.get("env_id") not in (None, env_id):
        raise ValueError(
            f"model={str(path)!r} was trained on env {meta['env_id']!r}, not on env_id={env_id!r}"
        )
    try:
        model = _ALGOS[algo].load(path, device="cpu")
    except Exception as e:  # SB3 raises whatever torch/pickle/zipfile raise on a damaged file
        raise CorruptFileError(
            f"model={str(path)!r} cannot be loaded as {algo}: {type(e).__name__}: {e}"
        ) from e
    if env_id is not None:
        kwargs = (
            {**(meta.get("env_kwargs") or {}), **env_kwargs} if meta.get("env_id") == env_id else env_kwargs
        )
        probe = gym.make(env_id, **kwargs)
        try:
            if matching_key(model, probe) is None or model.action_space != probe.action_space:
                check_spaces(model, probe, f"model {path.name}")
        finally:
            probe.close()
    key = matching_key(model, env) if env is not None else None
    if env is not None and key is None:
        check_spaces(model, env, f"model {path.name}")
        # loading with the env (not set_env) accepts another number of envs than the run trained with
        model = _ALGOS[algo].load(path, env=env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env]),
                                  device="cpu")
    elif env is not None and model.action_space != env.action_space:
        check_spaces(model, env, f"model {path.name}")  # raises, naming the action spaces
    vecnorm_file = stats_file_for(path)
    if vecnorm_file is not None:
        _normalize_inputs(model, _read_normalizer(vecnorm_file))
    if key is not None:
        _select_key(model, key)
    return model


def stats_file_for(model_file: str | Path) -> Path | None:
    """The VecNormalize statistics saved beside ``model_file``, or ``None``: ``<prefix>_vecnormalize.pkl`` for
    ``<prefix>_model.zip`` (``best``/``final``/``bc`` of a training run), ``rl_model_vecnormalize_<N>_steps.pkl``
    for ``rl_model_<N>_steps.zip`` (a checkpoint), else ``vecnormalize.pkl`` (a zoo entry)."""
    p = Path(model_file)
    stem = p.name.removesuffix(".zip")
    candidates = [p.parent / "vecnormalize.pkl"]
    if stem.endswith("_model"):
        candidates.insert(0, p.parent / f"{stem.removesuffix('_model')}_vecnormalize.pkl")
    if stem.startswith("rl_model_") and stem.endswith("_steps"):
        candidates.insert(0, p.parent / f"rl_model_vecnormalize_{stem.removeprefix('rl_model_')}.pkl")
    return next((c for c in candidates if c.is_file()), None)


def load(name: str, env: gym.Env | VecEnv | None = None, zoo_dir: str | Path = ZOO_DIR) -> BaseAlgorithm:
    """The zoo agent ``name`` (e.g. ``"RusCardiac-v0/ppo"``; see :func:`available`) as an SB3 model.

    With ``env`` the model's spaces are checked against it and it is attached. ``predict`` takes raw
    observations also when the run normalised them (see :func:`load_file`). **Loading runs code from
    the model file.**

    Raises:
        UnknownNameError: no such entry (the closest names are suggested).
        CorruptFileError, ValueError: as :func:`load_file`.
    """
    e = entry(name, zoo_dir)
    return load_file(e.model_path, env=env)
