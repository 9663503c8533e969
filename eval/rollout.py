"""Running a policy over episodes of a Gymnasium env and turning each episode into metrics and traces.

Generic over any registered env. For rus_gym envs (which take a ``subjects`` keyword) an episode is fixed
to one subject by ``reset(options={"subject": id})``; an env that rejects that option is re-made with
``subjects=[id]`` instead, and an env without a ``subjects`` keyword runs unfixed (subject ``None``).

Per episode (see :func:`episode_metrics`):

- ``return`` (sum of rewards), ``length`` (steps), ``terminated``, ``truncated`` (0/1);
- ``mean_<key>``: the mean over the steps of every finite scalar in ``info`` (all ``reward_<name>``
  terms, ``mu0``, ``steering_angle``, ``force``, ``force_error``, ``progress``, ``image_quality`` …);
- ``force_rmse`` = sqrt(mean(force_error²)) when the env reports ``force_error``.

Traces (per step, for the plots): the scalars of :data:`TRACE_KEYS` and the env's declared signals
(``env.unwrapped.signals``), the step index, ``probe_position``
(3,) when reported, and a bounded, evenly spaced set of frames (``env.render()`` with
``render_mode="rgb_array"`` when the env offers it, else the ``"image"`` observation).
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import gymnasium as gym
import numpy as np

from rus_gym.errors import SubjectSetupError

# Per-step scalar signals kept as traces for the plots (all episodes).
TRACE_KEYS: tuple[str, ...] = (
    "progress",
    "mu0",
    "steering_angle",
    "force",
    "force_error",
    "image_quality",
    "target_visibility",
)
# Scalars in info that identify the episode rather than measure it: no mean_<key> for them.
NON_SIGNAL_KEYS: frozenset[str] = frozenset(
    {"subject", "seed", "episode", "path_index", "actions_clipped_total", "TimeLimit.truncated"}
)
DEFAULT_MAX_STEPS = 10_000
DEFAULT_FRAMES = 8
MAX_FRAME_SIDE = 320


class Policy(Protocol):
    """Stable-Baselines3's prediction interface (baselines, zoo agents and test policies share it)."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[Any, Any]: ...


@dataclass
class Episode:
    """One finished episode: its identity, metrics and traces."""

    policy: str
    subject: int | str | None
    seed: int
    metrics: dict[str, float]
    traces: dict[str, np.ndarray] = field(default_factory=dict)
    frames: list[np.ndarray] = field(default_factory=list)  # env.render(), else the "image" observation
    frame_steps: list[int] = field(default_factory=list)  # the step of each frame (0: after reset)
    images: list[np.ndarray] = field(default_factory=list)  # the "image" observation (B-mode) at those steps

    @property
    def key(self) -> tuple[int | str | None, int]:
        """The pairing key ``(subject, seed)`` shared by all policies run on the same episode."""
        return (self.subject, self.seed)


def scalar(value: Any) -> float | None:
    """``value`` as a float if it is a real scalar (Python, numpy, 0-d or size-1 array), else ``None``."""
    if isinstance(value, bool | np.bool_):
        return float(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, np.ndarray) and value.size == 1 and np.issubdtype(value.dtype, np.number):
        return float(value.reshape(()))
    return None


def to_uint8_image(frame: Any, max_side: int = MAX_FRAME_SIDE) -> np.ndarray | None:
    """An (H, W) or (H, W, 3) uint8 copy of an image-like array, downsampled to ``max_side``; else None.

    Accepts channel-last or channel-first (SB3 image observations) layouts with 1, 3 or 4 channels, and
    float images in [0, 1] or [0, 255].
    """
    if frame is None:
        return None
    a = np.asarray(frame)
    if a.ndim == 3 and a.shape[0] in (1, 3, 4) and a.shape[-1] not in (1, 3, 4):
        a = np.moveaxis(a, 0, -1)
    if a.ndim == 3 and a.shape[-1] == 1:
        a = a[..., 0]
    if a.ndim == 3 and a.shape[-1] == 4:
        a = a[..., :3]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[-1] == 3)) or min(a.shape[:2]) < 2:
        return None
    if not np.issubdtype(a.dtype, np.number):
        return None
    if a.dtype != np.uint8:
        f = np.nan_to_num(a.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        if f.max(initial=0.0) <= 1.0 + 1e-9:
            f = f * 255.0
        a = np.clip(f, 0, 255).astype(np.uint8)
    step = max(1, math.ceil(max(a.shape[:2]) / max_side))
    return np.ascontiguousarray(a[::step, ::step])


class FrameSampler:
    """Keeps at most ``2·k`` frames at a stride that doubles as the episode grows; ``frames()`` picks k.

    Memory stays bounded for any episode length and the chosen frames are spread evenly over the episode.
    """

    def __init__(self, k: int):
        if k < 1:
            raise ValueError(f"k={k!r} is invalid; allowed: an integer >= 1")
        self.k = k
        self.stride = 1
        self._kept: list[tuple[int, Any]] = []

    def wants(self, step: int) -> bool:
        """Whether the frame of ``step`` would be kept (so the caller renders only those)."""
        return step % self.stride == 0

    def add(self, step: int, frame: Any) -> None:
        """Offer the frame of ``step``; frames off the current stride are ignored."""
        if not self.wants(step):
            return
        self._kept.append((step, frame))
        if len(self._kept) > 2 * self.k:
            self.stride *= 2
            self._kept = [(s, f) for s, f in self._kept if s % self.stride == 0]

    def selected(self) -> list[tuple[int, Any]]:
        """Up to ``k`` kept ``(step, frame)`` pairs, evenly spaced in time, first and last included."""
        n = len(self._kept)
        if n <= self.k:
            return list(self._kept)
        idx = np.unique(np.round(np.linspace(0, n - 1, self.k)).astype(int))
        return [self._kept[i] for i in idx]

    def frames(self) -> list[Any]:
        """The frames of :meth:`selected`."""
        return [f for _, f in self.selected()]


def observation_image(obs: Any) -> Any:
    """The ``"image"`` entry of a dict observation, or the observation itself if it looks like an image."""
    if isinstance(obs, Mapping):
        return obs.get("image")
    a = np.asarray(obs) if isinstance(obs, np.ndarray) else None
    return a if a is not None and a.ndim in (2, 3) else None


def episode_metrics(
    rewards: Sequence[float],
    infos: Sequence[Mapping[str, Any]],
    terminated: bool,
    truncated: bool,
) -> dict[str, float]:
    """The per-episode metrics (see the module docstring) from the step rewards and step infos."""
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    for info in infos:
        for key, value in info.items():
            if key in NON_SIGNAL_KEYS:
                continue
            v = scalar(value)
            if v is None or not math.isfinite(v):
                continue
            sums[key] = sums.get(key, 0.0) + v
            counts[key] = counts.get(key, 0) + 1
    metrics: dict[str, float] = {
        "return": float(np.sum(np.asarray(rewards, dtype=np.float64))),
        "length": float(len(rewards)),
        "terminated": float(bool(terminated)),
        "truncated": float(bool(truncated)),
    }
    errors = [scalar(i.get("force_error")) for i in infos]
    errs = np.array([e for e in errors if e is not None and math.isfinite(e)])
    if errs.size:
        metrics["force_rmse"] = float(np.sqrt(np.mean(errs**2)))
    for key in sorted(sums):
        metrics[f"mean_{key}"] = sums[key] / counts[key]
    return metrics


def _step_traces(infos: Sequence[Mapping[str, Any]], extra: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Per-step traces of :data:`TRACE_KEYS` and of the ``extra`` signals (an env's declared ones)."""
    traces: dict[str, np.ndarray] = {"step": np.arange(len(infos), dtype=np.float64)}
    for key in dict.fromkeys([*TRACE_KEYS, *extra]):
        vals = [scalar(i.get(key)) for i in infos]
        if any(v is not None for v in vals):
            traces[key] = np.array([np.nan if v is None else v for v in vals], dtype=np.float64)
    positions = []
    for info in infos:
        p = info.get("probe_position")
        a = np.asarray(p, dtype=np.float64).ravel() if p is not None else None
        positions.append(a if a is not None and a.size == 3 else np.full(3, np.nan))
    if any(np.isfinite(p).all() for p in positions):
        traces["probe_position"] = np.stack(positions)
    return traces


def run_episode(
    env: gym.Env,
    policy: Policy,
    *,
    policy_name: str,
    seed: int,
    subject: int | str | None = None,
    reset_options: Mapping[str, Any] | None = None,
    n_frames: int = 0,
    max_steps: int = DEFAULT_MAX_STEPS,
    deterministic: bool = True,
) -> Episode:
    """Run one episode of ``policy`` in ``env`` from ``reset(seed=seed, options=reset_options)``.

    A policy with a ``seed_episode(seed)`` method (the baselines) is reseeded with the episode's seed first.
    ``n_frames > 0`` keeps that many evenly spaced frames (the render, else the image observation; with a
    render also the image observation as ``images``). The episode ends on ``terminated`` or
    ``truncated``, or after ``max_steps`` steps (then counted as truncated). The recorded subject is
    ``info["subject"]`` after reset when the env reports it, else ``subject``.
    """
    if max_steps < 1:
        raise ValueError(f"max_steps={max_steps!r} is invalid; allowed: an integer >= 1")
    reseed = getattr(policy, "seed_episode", None)
    if callable(reseed):
        reseed(int(seed))  # a policy with a generator of its own: the episode depends on its seed only
    obs, info = env.reset(seed=int(seed), options=dict(reset_options) if reset_options else None)
    reported = info.get("subject") if isinstance(info, Mapping) else None
    as_number = scalar(reported)
    if as_number is not None:
        reported = int(as_number)
    sampler = FrameSampler(n_frames) if n_frames > 0 else None
    can_render = env.render_mode == "rgb_array"

    def grab(step: int, observation: Any) -> None:
        if sampler is None or not sampler.wants(step):
            return
        image = to_uint8_image(observation_image(observation))
        frame = to_uint8_image(env.render()) if can_render else image
        if frame is not None:
            sampler.add(step, (frame, image if can_render else None))

    grab(0, obs)
    state: Any = None
    episode_start = np.ones((1,), dtype=bool)
    rewards: list[float] = []
    infos: list[Mapping[str, Any]] = []
    terminated = truncated = False
    while not (terminated or truncated) and len(rewards) < max_steps:
        action, state = policy.predict(
            obs, state=state, episode_start=episode_start, deterministic=deterministic
        )
        episode_start = np.zeros((1,), dtype=bool)
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(reward))
        infos.append(info)
        grab(len(rewards), obs)
    if not (terminated or truncated):
        truncated = True
    kept = sampler.selected() if sampler is not None else []
    return Episode(
        policy=policy_name,
        subject=reported if reported is not None else subject,
        seed=int(seed),
        metrics=episode_metrics(rewards, infos, terminated, truncated),
        traces=_step_traces(infos, [sig.name for sig in getattr(env.unwrapped, "signals", ())]),
        frames=[f for _, (f, _) in kept],
        frame_steps=[t for t, _ in kept],
        images=[i for _, (_, i) in kept if i is not None],
    )


def _accepts_rgb_array(env_id: str) -> bool:
    spec = gym.spec(env_id)
    entry = spec.entry_point
    try:
        creator = gym.envs.registration.load_env_creator(entry) if isinstance(entry, str) else entry
    except Exception:  # a broken entry point is reported by gym.make itself
        return False
    modes = getattr(creator, "metadata", {}).get("render_modes", [])
    return "rgb_array" in modes


def _mentions(exc: BaseException, word: str) -> bool:
    return word in str(exc)


class EnvFactory:
    """Makes the env of an evaluation once per subject set, detecting what the env supports.

    ``subjects`` is a list of ids, a split name passed through to the env (when ids are unknown), or
    ``None`` for envs without subjects. :meth:`for_policy` makes the factory of one policy spec (a baseline
    that declares env kwargs of its own runs with them). Detection, once: does the env take ``subjects=``; does its
    ``reset`` take ``options={"subject": id}`` (else one env per subject with ``subjects=[id]``).
    """

    def __init__(
        self,
        env_id: str,
        subjects: Sequence[int | str] | str | None,
        env_kwargs: Mapping[str, Any] | None = None,
        *,
        render: bool = True,
    ):
        self.env_id = env_id
        self.subjects = subjects
        self.user_kwargs: dict[str, Any] = dict(env_kwargs or {})
        """The env kwargs as given (``env_kwargs`` adds ``render_mode`` when frames are rendered)."""
        self.env_kwargs = dict(env_kwargs or {})
        if render and "render_mode" not in self.env_kwargs and _accepts_rgb_array(env_id):
            self.env_kwargs["render_mode"] = "rgb_array"
        self.takes_subjects: bool | None = None if subjects is not None else False
        self.takes_subject_option: bool | None = None
        self._envs: dict[Any, gym.Env] = {}
        self.failed: dict[int | str, str] = {}
        """Subjects that could not be set up (id → error), found by :func:`rollout`; skipped from then on."""

    @classmethod
    def for_policy(
        cls,
        env_id: str,
        subjects: Sequence[int | str] | str | None,
        spec: Any,
        env_kwargs: Mapping[str, Any] | None = None,
        *,
        render: bool = True,
        policy_factories: Mapping[str, Any] | None = None,
    ) -> EnvFactory:
        """The factory of the envs policy ``spec`` runs in: ``env_kwargs`` with, for a spec naming one of the
        env's baselines, that baseline's own ``env_kwargs`` merged over them (the baseline wins a shared key:
        :func:`policies.registry.policy_env_kwargs`)."""
        from policies.registry import policy_env_kwargs

        kwargs = policy_env_kwargs(spec, env_id, env_kwargs, policy_factories)
        return cls(env_id, subjects, kwargs, render=render)

    def _make(self, subjects: Sequence[int | str] | str | None) -> gym.Env:
        kwargs = dict(self.env_kwargs)
        if subjects is not None and self.takes_subjects is not False:
            try:
                env = gym.make(
                    self.env_id, subjects=subjects if isinstance(subjects, str) else list(subjects), **kwargs
                )
                self.takes_subjects = True
                return env
            except TypeError as exc:
                if not _mentions(exc, "subjects"):
                    raise
                warnings.warn(
                    f"env {self.env_id!r} takes no 'subjects' keyword; running its own episodes "
                    f"(subject recorded as None)",
                    stacklevel=3,
                )
                self.takes_subjects = False
        return gym.make(self.env_id, **kwargs)

    def fixed_subjects(self) -> list[int | str | None]:
        """The subjects an episode can be fixed to (``[None]`` when they cannot be fixed)."""
        if self.subjects is None or isinstance(self.subjects, str) or self.takes_subjects is False:
            return [None]
        return list(self.subjects)

    def env_for(self, subject: int | str | None) -> tuple[gym.Env, dict[str, Any] | None]:
        """The env to run an episode of ``subject`` in, and the reset options that fix that subject."""
        if subject is None:
            if "all" not in self._envs:
                self._envs["all"] = self._make(self.subjects)
            return self._envs["all"], None
        if "all" not in self._envs:
            self._envs["all"] = self._make(self.subjects)
        if not self.takes_subjects:
            return self._envs["all"], None
        if self.takes_subject_option is not False:
            env = self._envs["all"]
            if self.takes_subject_option is None:
                probes = list(dict.fromkeys([subject, *self.fixed_subjects()[-1:]]))
                obeyed, raised = True, False
                for s in probes:
                    ok, failed = self._probe_subject_option(env, s)
                    raised |= failed
                    if not ok:
                        obeyed = False
                        break
                self.takes_subject_option = obeyed
                if raised:  # a probe's reset raised: that env's state is undefined, the episodes get a new one
                    self.discard(env)
                    env = self._envs["all"] = self._make(self.subjects)
            if self.takes_subject_option:
                return env, {"subject": subject}
        if subject not in self._envs:
            self._envs[subject] = self._make([subject])
        return self._envs[subject], None

    @staticmethod
    def _probe_subject_option(env: gym.Env, subject: int | str | None) -> tuple[bool, bool]:
        """Whether ``reset(options={"subject": subject})`` is accepted and (if reported) obeyed, and whether that
        reset raised."""
        try:
            _, info = env.reset(seed=0, options={"subject": subject})
        except SubjectSetupError as exc:  # the env tried to build the subject it was asked for: obeyed
            return str(exc.subject) == str(subject), True
        except (TypeError, KeyError, ValueError):
            return False, True
        reported = info.get("subject") if isinstance(info, Mapping) else None
        return reported is None or str(reported) == str(subject), False

    def discard(self, env: gym.Env) -> None:
        """Close ``env`` and forget it, so that the next episode that needs it gets a new one. After a reset that
        raised, an env's state is undefined — Gymnasium's passive checker, for one, has then used up its first
        reset without data and fails the env's first step."""
        for key in [k for k, e in self._envs.items() if e is env]:
            del self._envs[key]
        env.close()

    def close(self) -> None:
        """Close every env made so far."""
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    def __enter__(self) -> EnvFactory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class EpisodePlan:
    """Which episodes every policy runs: each subject with each seed."""

    subjects: list[int | str | None]
    seeds: list[int]

    def __iter__(self) -> Iterator[tuple[int | str | None, int]]:
        for subject in self.subjects:
            for seed in self.seeds:
                yield subject, seed

    def __len__(self) -> int:
        return len(self.subjects) * len(self.seeds)


def episode_seeds(seed: int, episodes: int) -> list[int]:
    """The reset seeds of ``episodes`` episodes per subject: ``seed, seed + 1, …``."""
    if int(episodes) != episodes or episodes < 1:
        raise ValueError(f"episodes={episodes!r} is invalid; allowed: an integer >= 1")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed={seed!r} is invalid; allowed: an integer >= 0")
    return [int(seed) + i for i in range(int(episodes))]


def rollout(
    factory: EnvFactory,
    policy: Policy,
    plan: EpisodePlan,
    *,
    policy_name: str,
    n_frames: int = DEFAULT_FRAMES,
    max_steps: int = DEFAULT_MAX_STEPS,
    on_episode: Callable[[Episode | None], None] | None = None,
) -> list[Episode]:
    """Run ``policy`` on every (subject, seed) of ``plan``; frames only for the first episode.

    A subject that cannot be set up (:class:`~rus_gym.errors.SubjectSetupError` at reset) is recorded in
    ``factory.failed`` and skipped, for this policy and every later one. ``on_episode`` is called after each
    episode and for each skipped one with ``None`` (the progress bar).
    """
    episodes: list[Episode] = []
    for subject, seed in plan:
        if subject is not None and subject in factory.failed:
            if on_episode is not None:
                on_episode(None)
            continue
        env = None
        try:
            env, options = factory.env_for(subject)
            ep = run_episode(
                env,
                policy,
                policy_name=policy_name,
                seed=seed,
                subject=subject,
                reset_options=options,
                n_frames=n_frames if not episodes else 0,
                max_steps=max_steps,
            )
        except SubjectSetupError as exc:
            if subject is None or str(exc.subject) != str(subject):
                raise  # not the subject this episode asked for: a fault of the env, not of a subject
            factory.failed[subject] = str(exc.cause)
            if env is not None:
                factory.discard(env)
            if on_episode is not None:
                on_episode(None)
            continue
        episodes.append(ep)
        if on_episode is not None:
            on_episode(ep)
    return episodes
