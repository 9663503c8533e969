"""Shared machinery of the rus_gym environments.

One concrete environment per paper derives from :class:`RusEnv` (two levels: ``gymnasium.Env`` →
``RusEnv`` → e.g. ``CardiacEnv``). ``RusEnv`` owns what every scanning task has in common:

* subjects drawn from a split (``"train" | "val" | "test"``) or an explicit id list, with the env's
  ``np_random``; ``reset(options={"subject": id})`` fixes one. A subject whose task cannot be built raises
  :class:`~rus_gym.errors.SubjectSetupError` when it was asked for; when it was drawn, the env warns
  (:class:`~rus_gym.errors.SubjectSkippedWarning`), records it in ``failed_subjects`` and draws another from
  the rest (``info["subjects_skipped"]`` after reset counts them), so that a training run survives it;
* the per-subject task (scene, simulator, scripted plan) built once and cached per process
  (:meth:`_build_task` of the subclass);
* action validation (shape, NaN/inf → :class:`ValueError`; out-of-bound values clipped and counted);
* reward-term bookkeeping: every term in ``info["reward_<name>"]``, the terms sum to the reward;
* the termination rules shared by the papers' safety limits (:class:`TerminationRules`: force abort, and lost
  contact only where the task needs contact);
* what the env declares for policies, evaluation and the common tests: its info :data:`~RusEnv.signals`
  (name, unit, which way is better), the episode metrics that head a report (:data:`~RusEnv.key_metrics`),
  its baselines (:class:`Baseline`: which components of the paper's law each keeps) and where the law's
  commands sit in the features and the action (:data:`~RusEnv.law_components`).

The parts a scan is made of live beside it, for any env to compose: :mod:`rus_gym.envs.scan` (path follower,
probe command, multi-rate loop), :mod:`rus_gym.envs.sensing` (probe reading), :mod:`rus_gym.envs.features`
(declared feature tables), :mod:`rus_gym.envs.render` (the composite ``rgb_array`` frame) and
:mod:`rus_gym.envs.plans` (per-subject plans and their cache).

Timing (Tang et al. 2024, section 3): one env step is one 30 Hz robot control period; the force loop runs
at 200 Hz inside it and MuJoCo at ≥ 500 Hz underneath. Images are produced at 50 Hz; of the one or two
frames that fall inside a control period only the latest can influence the next robot command, so only
that one is rendered (lazy evaluation — the other would be overwritten before anything reads it).
"""

from __future__ import annotations

import math
import os
import re
import warnings
from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from pathlib import Path
from typing import Any, ClassVar, Generic, TypeVar

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from rus_gym.envs import _threads
from rus_gym.envs.scan import CONTROL_HZ, FORCE_HZ, IMAGE_HZ  # noqa: F401  (re-exported: the rates of every env)
from rus_gym.errors import SubjectSetupError, SubjectSkippedWarning, UnknownNameError, check_choice


class ObsMode(StrEnum):
    """What the agent observes."""

    IMAGE = "image"  # 1×H×W uint8 B-mode frame
    FEATURES = "features"  # float32 vector (documented per env)
    DICT = "dict"  # {"image": ..., "features": ...}


class ActionMode(StrEnum):
    """How the agent's action combines with the paper's law."""

    RESIDUAL = "residual"  # added to the paper's law
    ABSOLUTE = "absolute"  # replaces it


def parse_enum(argument: str, value: Any, enum: type[Enum]) -> Any:
    """``value`` (an enum member or its string value) as a member of ``enum``; clear error otherwise."""
    if isinstance(value, enum):
        return value
    allowed = [m.value for m in enum]
    check_choice(argument, value, allowed)
    return enum(value)


def resolve_subjects(subjects: str | int | os.PathLike[str] | Sequence[int | str | os.PathLike[str]]) -> list[int]:
    """Subject ids from a split name, an id spec (``"0-95"``, ``"1100-1119,1150"``), a bench phantom's name
    (:data:`rus_gym.anatomy.PHANTOMS`, e.g. ``"cirs_thyroid_074"``: its id in :data:`~rus_gym.anatomy.PHANTOM_IDS`)
    or an explicit list of ids, phantom names and imported subject directories (:mod:`rus_gym.anatomy.imported`,
    registered here); unknown splits, names, ids and paths raise. Which phantoms an env can scan is the env's
    business (its ``_build_task``)."""
    from rus_gym.anatomy import (
        SPLITS,  # imported lazily: anatomy builds nothing at import time
        imported,
    )
    from rus_gym.anatomy.phantoms import PHANTOM_IDS

    if isinstance(subjects, str) and subjects in SPLITS:
        return list(SPLITS[subjects])
    if isinstance(subjects, str) and subjects in PHANTOM_IDS:
        return [PHANTOM_IDS[subjects]]
    if isinstance(subjects, str) and re.fullmatch(r"[\d\s,-]*\d[\d\s,-]*", subjects) and not Path(subjects).exists():
        from rus_gym.cli_args import parse_ids

        return resolve_subjects(parse_ids(subjects))  # "0-95", "1100-1119,1150": ids and ranges, checked below
    if isinstance(subjects, str | os.PathLike):
        if not Path(subjects).exists():
            check_choice("subjects", subjects, [*SPLITS, *PHANTOM_IDS, "<imported subject directory>"])
        return [imported.register(subjects)]
    ids = [subjects] if isinstance(subjects, int | np.integer) else list(subjects)
    if not ids:
        raise ValueError("subjects=[] is empty; allowed: a split name (train, val, test) or a non-empty id list")
    valid: set[int] = set()
    for r in SPLITS.values():
        valid.update(r)
    out = []
    for s in ids:
        if isinstance(s, str) and s in PHANTOM_IDS:
            out.append(PHANTOM_IDS[s])
            continue
        if isinstance(s, str | os.PathLike):
            if not Path(s).exists():
                raise FileNotFoundError(f"subjects entry {str(s)!r} is neither a subject id nor an existing "
                                        "imported subject directory (python -m rus_gym.anatomy import-ct … --out DIR)")
            out.append(imported.register(s))
            continue
        if isinstance(s, bool) or not isinstance(s, int | np.integer):
            raise TypeError(f"subjects entries must be integer ids, got {s!r}")
        if int(s) not in valid and int(s) not in PHANTOM_IDS.values() and not imported.is_imported(int(s)):
            lo = min(valid)
            hi = max(valid)
            raise ValueError(f"subject id {s} is not a known subject; allowed: integers in [{lo}, {hi}], a phantom's "
                             f"id or name ({', '.join(f'{n}={i}' for n, i in PHANTOM_IDS.items())}) or an imported "
                             "subject directory")
        out.append(int(s))
    return out


def check_action(action: Any, shape: tuple[int, ...]) -> tuple[NDArray[np.float64], int]:
    """Validate an action for a Box[−1, 1] space: returns the clipped action and how many entries were clipped.

    NaN or infinite entries and a wrong shape raise :class:`ValueError` naming the value; finite values
    outside [−1, 1] are clipped (and counted, so a caller can see its policy saturating).
    """
    a = np.asarray(action, dtype=np.float64)
    if a.shape != shape:
        if a.size == int(np.prod(shape)):
            a = a.reshape(shape)
        else:
            raise ValueError(f"action has shape {a.shape}; allowed: shape {shape} with values in [-1, 1]")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action={a.tolist()} contains NaN or infinite values; allowed: finite values in [-1, 1]")
    clipped = np.clip(a, -1.0, 1.0)
    return clipped, int(np.count_nonzero(clipped != a))


TaskT = TypeVar("TaskT")


class TaskCache(Generic[TaskT]):
    """A small per-process LRU of built tasks, keyed by subject id (building one takes about a second)."""

    def __init__(self, maxsize: int = 8):
        self.maxsize = maxsize
        self._items: OrderedDict[Any, TaskT] = OrderedDict()

    def get(self, key: Any) -> TaskT | None:
        item = self._items.get(key)
        if item is not None:
            self._items.move_to_end(key)
        return item

    def put(self, key: Any, value: TaskT) -> None:
        self._items[key] = value
        self._items.move_to_end(key)
        while len(self._items) > self.maxsize:
            self._items.popitem(last=False)


class RewardBook:
    """Named reward terms of one step; ``total`` is their sum, ``info`` their ``reward_<name>`` entries."""

    def __init__(self) -> None:
        self.terms: dict[str, float] = {}

    def add(self, name: str, value: float) -> None:
        if not math.isfinite(value):
            raise FloatingPointError(f"reward term {name!r} is not finite ({value})")
        self.terms[name] = self.terms.get(name, 0.0) + float(value)

    @property
    def total(self) -> float:
        return float(sum(self.terms.values()))

    def info(self) -> dict[str, float]:
        return {f"reward_{k}": v for k, v in self.terms.items()}


@dataclass(frozen=True)
class Signal:
    """A scalar an env reports in ``info`` every step, as evaluation and reports read it."""

    name: str
    unit: str = ""
    """SI unit (``""``: none); reports convert m → mm and rad → deg at their edge."""
    better: str | None = None
    """``"higher"``, ``"lower"`` or ``None`` (neither: a state, not a measure)."""
    doc: str = ""

    def __post_init__(self) -> None:
        check_choice("better", str(self.better), ["higher", "lower", "None"])


@dataclass(frozen=True)
class Metric:
    """An episode metric that heads the env's evaluation report (computed by ``eval`` from the signals:
    ``mean_<signal>``, ``force_rmse``, ``return`` …)."""

    name: str
    label: str
    unit: str = ""
    better: str = "higher"
    doc: str = ""


class FrozenKwargs(Mapping[str, Any]):
    """A read-only, hashable mapping of keyword arguments (a frozen dataclass field that stays hashable)."""

    __slots__ = ("_items",)

    def __init__(self, items: Mapping[str, Any] | None = None):
        for key in items or {}:
            if not isinstance(key, str) or not key:
                raise TypeError(f"env_kwargs key {key!r} is invalid; allowed: a non-empty keyword name (str)")
        self._items: dict[str, Any] = dict(items or {})

    def __getitem__(self, key: str) -> Any:
        return self._items[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)

    def __len__(self) -> int:
        return len(self._items)

    def __hash__(self) -> int:
        return hash(tuple(sorted(self._items.items())))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Mapping) and dict(self._items) == dict(other)

    def __repr__(self) -> str:
        return f"FrozenKwargs({self._items!r})"


@dataclass(frozen=True)
class Baseline:
    """One of the paper's laws as a baseline: which components of the law (:data:`RusEnv.law_components`) it
    keeps. In residual mode it cancels the others (action = −law on them); in absolute mode it applies the
    kept ones (action = law on them). ``random`` draws uniform actions instead.

    ``env_kwargs``: env constructor arguments the baseline needs (e.g. a fixed base placement, a local visual
    servo). Evaluation builds this baseline's envs with them merged over the user's env kwargs; for a key the
    user also gives, the baseline's value wins, with a warning (:func:`policies.registry.policy_env_kwargs`).
    Stored as a read-only :class:`FrozenKwargs`, so a ``Baseline`` stays hashable."""

    name: str
    doc: str
    keeps: tuple[str, ...] = ()
    random: bool = False
    env_kwargs: Mapping[str, Any] = field(default_factory=FrozenKwargs)

    def __post_init__(self) -> None:
        if not isinstance(self.env_kwargs, Mapping):
            raise TypeError(f"env_kwargs={self.env_kwargs!r}; allowed: a mapping of env keyword arguments")
        if not isinstance(self.env_kwargs, FrozenKwargs):
            object.__setattr__(self, "env_kwargs", FrozenKwargs(self.env_kwargs))


RANDOM_BASELINE = Baseline("random", "uniform random actions", (), random=True)
"""The baseline every env offers beside its paper's laws."""


@dataclass
class TerminationRules:
    """The papers' safety limits as episode ends: force above ``force_abort`` (N) ends the episode
    (``"force_abort"``); with ``contact_loss_s`` set, contact lost for longer than that (s) ends it too
    (``"contact_lost"``). ``contact_loss_s=None`` for a task that lifts the probe on purpose (between patches)."""

    force_abort: float = 15.0
    contact_loss_s: float | None = 0.5
    _no_contact_s: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        if not (self.force_abort > 0 and np.isfinite(self.force_abort)):
            raise ValueError(f"force_abort={self.force_abort!r}; allowed: a positive force in N")
        if self.contact_loss_s is not None and not (self.contact_loss_s > 0 and np.isfinite(self.contact_loss_s)):
            raise ValueError(f"contact_loss_s={self.contact_loss_s!r}; allowed: a positive duration in s, or None")

    def reset(self) -> None:
        self._no_contact_s = 0.0

    def check(self, force: float, in_contact: bool, dt: float) -> str | None:
        """The reason the episode ends after this step, or ``None``."""
        reason = "force_abort" if force > self.force_abort else None
        if in_contact:
            self._no_contact_s = 0.0
        elif self.contact_loss_s is not None:
            self._no_contact_s += dt
            if self._no_contact_s > self.contact_loss_s and reason is None:
                reason = "contact_lost"
        return reason


class RusEnv(gym.Env[Any, NDArray[np.float32]]):
    """Base class: subject handling, action checks, reward bookkeeping, safety rules and rendering.

    Subclasses implement :meth:`_build_task`, :meth:`_reset_task`, :meth:`_step_task` and
    :meth:`_observe`, set ``action_space`` / ``observation_space`` in ``__init__``, and declare
    :data:`signals`, :data:`key_metrics`, :data:`baselines` and :data:`law_components`.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": int(CONTROL_HZ)}  # noqa: RUF012
    signals: ClassVar[tuple[Signal, ...]] = ()
    """The scalars of ``info`` every step (beyond the reward terms)."""
    key_metrics: ClassVar[tuple[Metric, ...]] = ()
    """The episode metrics an evaluation report opens with: the success measure first."""
    baselines: ClassVar[tuple[Baseline, ...]] = ()
    """The paper's laws as baselines (plus ``random``)."""
    law_components: ClassVar[Mapping[str, int]] = {}
    """Feature name → action index of each component of the paper's law, in action units (the features
    observation carries the law's command for the step, so a baseline reads it as an agent would)."""
    features: ClassVar[Any] = None
    """The env's :class:`~rus_gym.envs.features.FeatureTable` (the ``features`` observation), if it has one."""

    def __init__(
        self,
        *,
        subjects: str | int | Sequence[int] = "train",
        obs_mode: str | ObsMode = ObsMode.DICT,
        action_mode: str | ActionMode = ActionMode.RESIDUAL,
        render_mode: str | None = None,
        force_abort: float = 15.0,
        contact_loss_s: float | None = 0.5,
        task_cache_size: int = 8,
    ):
        super().__init__()
        self.subject_ids = resolve_subjects(subjects)
        self.obs_mode: ObsMode = parse_enum("obs_mode", obs_mode, ObsMode)
        self.action_mode: ActionMode = parse_enum("action_mode", action_mode, ActionMode)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UnknownNameError("render_mode", render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.termination = TerminationRules(float(force_abort),
                                            None if contact_loss_s is None else float(contact_loss_s))
        self._tasks: TaskCache[Any] = TaskCache(task_cache_size)
        self.task: Any = None
        self.subject_id: int | None = None
        self.failed_subjects: dict[int, str] = {}
        """Subjects drawn at reset whose task could not be built (id → error), skipped from then on."""
        self._clipped_total = 0
        self.dt = 1.0 / CONTROL_HZ

    # --- subclass hooks ----------------------------------------------------------------------------------
    def _build_task(self, subject_id: int) -> Any:
        raise NotImplementedError

    def _reset_task(self, options: dict[str, Any]) -> dict[str, Any]:
        raise NotImplementedError

    def _step_task(self, action: NDArray[np.float64], book: RewardBook) -> dict[str, Any]:
        raise NotImplementedError

    def _observe(self) -> Any:
        raise NotImplementedError

    def _render_frame(self) -> NDArray[np.uint8]:
        raise NotImplementedError

    @staticmethod
    def _positive(**values: float) -> None:
        """Raise for any argument that is not a positive finite number (naming it)."""
        for name, v in values.items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name}={v!r}; allowed: a positive finite number")

    @staticmethod
    def _weights(**weights: float) -> dict[str, float]:
        """Reward weights ``w_<term>=value`` as ``{term: value}``; each a finite number >= 0."""
        for name, v in weights.items():
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r}; allowed: a finite weight >= 0")
        return {name.removeprefix("w_"): v for name, v in weights.items()}

    def _setup_probe_scan(self, max_tilt_step_deg: float, max_tilt_deg: float, max_depth_mm: float,
                          feature_space: gym.spaces.Box, image_size: int = 128) -> None:
        """What every probe-scanning env sets up: the tilt and depth limits (SI), the 3-D ``Box(−1, 1)`` action
        of :class:`~rus_gym.envs.scan.ProbeCommand`, the observation space, the control period and the
        multi-rate loop."""
        from rus_gym.envs.scan import MultiRateLoop

        self._positive(max_tilt_step_deg=max_tilt_step_deg, max_tilt_deg=max_tilt_deg, max_depth_mm=max_depth_mm)
        self.max_tilt_step = float(np.deg2rad(max_tilt_step_deg))
        self.max_tilt = float(np.deg2rad(max_tilt_deg))
        self.max_depth = float(max_depth_mm) * 1e-3
        self.action_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
        self._declare_observations(gym.spaces.Box(0, 255, (1, image_size, image_size), np.uint8), feature_space)
        self.dt = 1.0 / CONTROL_HZ
        self._loop = MultiRateLoop()

    def _declare_observations(self, image_space: gym.spaces.Box, feature_space: gym.spaces.Box) -> None:
        """Set ``observation_space`` for the env's ``obs_mode`` from its image and feature spaces."""
        if self.obs_mode is ObsMode.IMAGE:
            self.observation_space: gym.Space[Any] = image_space
        elif self.obs_mode is ObsMode.FEATURES:
            self.observation_space = feature_space
        else:
            self.observation_space = gym.spaces.Dict({"image": image_space, "features": feature_space})

    def _compose_observation(self, image: NDArray[np.uint8], features: Any) -> Any:
        """The observation for ``obs_mode``: the image (copied, 1×H×W), ``features()`` (called only when
        needed), or both."""
        img = image[None].copy()
        if self.obs_mode is ObsMode.IMAGE:
            return img
        f = features()
        if self.obs_mode is ObsMode.FEATURES:
            return f
        return {"image": img, "features": f}

    def _end_info(self) -> dict[str, Any]:
        """Extra ``info`` of the episode's last step (e.g. a final coverage); none by default."""
        return {}

    def _surface_points_around(self, points_world: NDArray[np.float64], margin: float,
                               step: int = 4) -> NDArray[np.float64]:
        """World points (N×3) of the subject's skin within ``margin`` of ``points_world`` in the body's x-y
        plane, every ``step`` heightmap cells (for reports' 3D path plots)."""
        sc = self.task.scene
        hm = sc.heightmap
        pb = points_world @ sc.T_body_world[:3, :3].T + sc.T_body_world[:3, 3]
        lo, hi = pb.min(axis=0) - margin, pb.max(axis=0) + margin
        ny, nx = hm.shape
        X, Y = np.meshgrid(hm.x0 + np.arange(0, nx, step) * hm.dx, hm.y0 + np.arange(0, ny, step) * hm.dy)
        Z = hm.z[::step, ::step]
        sel = (lo[0] <= X) & (hi[0] >= X) & (lo[1] <= Y) & (hi[1] >= Y) & (Z > 0)
        body = np.stack([X[sel], Y[sel], Z[sel]], axis=-1)
        return body @ sc.T_world_body[:3, :3].T + sc.T_world_body[:3, 3]

    # --- gymnasium API -----------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        if "subject" in options:
            sid = int(options.pop("subject"))
            if sid not in self.subject_ids:
                raise ValueError(
                    f"options['subject']={sid} is not one of this env's subjects; allowed: {self.subject_ids[:20]}"
                    + (" …" if len(self.subject_ids) > 20 else ""))
            task = self._task_for(sid)
        else:
            sid, task = self._draw_task()
        self.task = task
        self.subject_id = sid
        self.termination.reset()
        self._clipped_total = 0
        with _threads.single_blas():
            info = self._reset_task(options)
            info["subject"] = sid
            info["subjects_skipped"] = len(self.failed_subjects)
            return self._observe(), info

    def _task_for(self, sid: int) -> Any:
        """The task of subject ``sid``, built on first use; :class:`SubjectSetupError` if it cannot be."""
        task = self._tasks.get(sid)
        if task is None:
            try:
                task = self._build_task(sid)
            except Exception as exc:  # whatever the subject does to the pipeline, name the subject
                raise SubjectSetupError(sid, exc) from exc
            finally:
                _threads.refresh()  # building may have loaded scipy's or numba's BLAS
            self._tasks.put(sid, task)
        return task

    def _draw_task(self) -> tuple[int, Any]:
        """A subject drawn with ``np_random`` and its task; subjects that cannot be set up are skipped."""
        while True:
            pool = self.subject_ids
            if self.failed_subjects:
                pool = [s for s in pool if s not in self.failed_subjects]
                if not pool:
                    raise SubjectSetupError(
                        "(all)", RuntimeError(f"none of the env's {len(self.subject_ids)} subjects can be set up; "
                                              f"failures: {self.failed_subjects}"))
            sid = int(pool[int(self.np_random.integers(len(pool)))])
            try:
                return sid, self._task_for(sid)
            except SubjectSetupError as exc:
                self.failed_subjects[sid] = str(exc.cause)
                warnings.warn(f"{exc}; skipped, drawing another subject ({len(self.failed_subjects)} skipped "
                              "so far)", SubjectSkippedWarning, stacklevel=3)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.task is None:
            raise RuntimeError("step() called before reset()")
        shape = self.action_space.shape
        assert shape is not None
        a, n_clipped = check_action(action, tuple(shape))
        self._clipped_total += n_clipped
        book = RewardBook()
        with _threads.single_blas():  # the step's tiny linear algebra would only wake spinning BLAS threads
            info = self._step_task(a, book)
            obs = self._observe()
        reason = self.termination.check(float(info.get("force", 0.0)), bool(info.get("in_contact", True)), self.dt)
        if reason is None:  # an env's own safety abort (e.g. RusMuscle-v0's pause timeout)
            reason = info.pop("abort_reason", None)
        terminated = reason is not None
        if reason is not None:
            info["termination"] = reason
        truncated = bool(info.pop("path_end", False))
        if terminated or truncated:
            info.update(self._end_info())
        info.update(book.info())
        info["actions_clipped"] = n_clipped
        info["actions_clipped_total"] = self._clipped_total
        info["subject"] = self.subject_id
        return obs, book.total, terminated, truncated and not terminated, info

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Names of the ``features`` observation's entries, in order."""
        return tuple(self.features.names) if self.features is not None else ()

    @classmethod
    def baseline_names(cls) -> list[str]:
        return [b.name for b in cls.baselines]

    @classmethod
    def signal(cls, name: str) -> Signal:
        """The declared signal ``name``; :class:`UnknownNameError` listing them otherwise."""
        for sig in cls.signals:
            if sig.name == name:
                return sig
        raise UnknownNameError("signal", name, [s.name for s in cls.signals])

    def render(self) -> NDArray[np.uint8] | None:
        if self.render_mode != "rgb_array":
            return None
        if self.task is None:
            raise RuntimeError("render() called before reset()")
        return self._render_frame()
