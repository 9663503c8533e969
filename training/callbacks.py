"""Callbacks and checkpoint files of a training run: graceful stop on SIGINT/SIGTERM, atomic checkpoints,
a resumable evaluation log, a tqdm progress bar.

Checkpoint files (``DIR/checkpoints/``) follow SB3's ``CheckpointCallback`` naming:
``rl_model_<steps>_steps.zip``, ``rl_model_replay_buffer_<steps>_steps.pkl`` (off-policy),
``rl_model_vecnormalize_<steps>_steps.pkl`` (with ``VecNormalize``). The model file is written last
and every file is written to a temporary name and renamed, so a checkpoint whose ``.zip`` exists is
complete.
"""

from __future__ import annotations

import re
import signal
import sys
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from tqdm import tqdm

from rus_gym.errors import CorruptFileError
from rus_gym.files import write_atomic

__all__ = [
    "Checkpoint",
    "GracefulStop",
    "PeriodicCheckpoint",
    "ResumableEvalCallback",
    "SaveVecNormalize",
    "SkippedSubjects",
    "StopOnSignal",
    "TqdmProgress",
    "latest_checkpoint",
    "save_checkpoint",
]

PREFIX = "rl_model"
_MODEL_RE = re.compile(rf"^{PREFIX}_(\d+)_steps\.zip$")


@dataclass(frozen=True)
class Checkpoint:
    """The files of one checkpoint; ``replay_buffer`` / ``vecnormalize`` are ``None`` when not saved."""

    steps: int
    model: Path
    replay_buffer: Path | None
    vecnormalize: Path | None


def save_checkpoint(model: BaseAlgorithm, directory: str | Path) -> Checkpoint:
    """Save model, replay buffer (off-policy) and VecNormalize statistics (if any), named by
    ``model.num_timesteps``.

    Only the newest replay buffer is kept (one holds up to ``buffer_size`` observations, hundreds of MB
    with images); the older checkpoints keep their model and statistics files.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    steps = int(model.num_timesteps)
    buffer_path = vecnorm_path = None
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        buffer_path = directory / f"{PREFIX}_replay_buffer_{steps}_steps.pkl"
        write_atomic(buffer_path, model.save_replay_buffer)
    vecnorm = model.get_vec_normalize_env()
    if vecnorm is not None:
        vecnorm_path = directory / f"{PREFIX}_vecnormalize_{steps}_steps.pkl"
        write_atomic(vecnorm_path, lambda p: vecnorm.save(str(p)))
    model_path = directory / f"{PREFIX}_{steps}_steps.zip"
    write_atomic(model_path, model.save)
    if buffer_path is not None:
        for old in directory.glob(f"{PREFIX}_replay_buffer_*_steps.pkl"):
            if old != buffer_path:
                old.unlink(missing_ok=True)
    return Checkpoint(steps, model_path, buffer_path, vecnorm_path)


def latest_checkpoint(directory: str | Path) -> Checkpoint:
    """The checkpoint with the most timesteps in ``directory``.

    Raises:
        FileNotFoundError: no checkpoint there.
    """
    directory = Path(directory)
    found = sorted(
        (int(m.group(1)), p)
        for p in directory.glob(f"{PREFIX}_*_steps.zip")
        if (m := _MODEL_RE.match(p.name))
    )
    if not found:
        raise FileNotFoundError(
            f"checkpoints={str(directory)!r} holds no {PREFIX}_<steps>_steps.zip; nothing to resume"
        )
    steps, model_path = found[-1]
    buffer_path = directory / f"{PREFIX}_replay_buffer_{steps}_steps.pkl"
    vecnorm_path = directory / f"{PREFIX}_vecnormalize_{steps}_steps.pkl"
    return Checkpoint(
        steps,
        model_path,
        buffer_path if buffer_path.is_file() else None,
        vecnorm_path if vecnorm_path.is_file() else None,
    )


class GracefulStop:
    """Context manager: while active, SIGINT and SIGTERM only set :attr:`signum` (the training loop
    stops at the next step and saves); a second signal raises ``KeyboardInterrupt`` at once."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return self.signum is not None

    def _handle(self, signum: int, frame: types.FrameType | None) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt(f"second signal {signal.Signals(signum).name}")
        self.signum = signum

    def __enter__(self) -> GracefulStop:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class StopOnSignal(BaseCallback):
    """Ends ``learn()`` at the next env step once :class:`GracefulStop` saw a signal.

    For on-policy algorithms a rollout cut short is never trained on, so :attr:`learned_timesteps` is
    the step count at the start of that rollout: the count the checkpoint should carry, so that the
    resumed run still trains on the full budget.
    """

    def __init__(self, stop: GracefulStop):
        super().__init__()
        self.stop = stop
        self._rollout_start = 0
        self._in_rollout = False

    def _on_rollout_start(self) -> None:
        self._rollout_start = int(self.model.num_timesteps)
        self._in_rollout = True

    def _on_rollout_end(self) -> None:
        self._in_rollout = False

    def _on_step(self) -> bool:
        return not self.stop.requested

    @property
    def started(self) -> bool:
        """Whether ``learn()`` has started with this callback."""
        return getattr(self, "model", None) is not None

    @property
    def learned_timesteps(self) -> int:
        """Timesteps the model has learned from (see the class docstring)."""
        model = getattr(self, "model", None)
        if model is None:  # learn() never started
            raise RuntimeError("learned_timesteps is not known before learn() starts")
        if self._in_rollout and not isinstance(model, OffPolicyAlgorithm):
            return self._rollout_start
        return int(model.num_timesteps)


class PeriodicCheckpoint(BaseCallback):
    """Every ``save_freq`` callback calls (each call is ``n_envs`` steps), :func:`save_checkpoint`.

    Off-policy models are saved at once. On-policy models are saved when the next rollout starts, i.e.
    after the update: a checkpoint then never counts steps its parameters have not learned from.
    """

    def __init__(self, save_freq: int, directory: str | Path):
        super().__init__()
        if save_freq < 1:
            raise ValueError(f"save_freq={save_freq!r} is not valid; allowed: a positive integer")
        self.save_freq = save_freq
        self.directory = Path(directory)
        self._due = False

    def _on_step(self) -> bool:
        if self.n_calls % self.save_freq == 0:
            if isinstance(self.model, OffPolicyAlgorithm):
                save_checkpoint(self.model, self.directory)
            else:
                self._due = True
        return True

    def _on_rollout_start(self) -> None:
        if self._due:
            save_checkpoint(self.model, self.directory)
            self._due = False


class _EvaluationAborted(Exception):
    pass


class ResumableEvalCallback(EvalCallback):
    """``EvalCallback`` that continues an existing ``evaluations.npz`` instead of overwriting it, and
    keeps the best mean reward of the earlier evaluations (so a resumed run does not replace the best
    model by a worse one).

    With ``stop``, an evaluation in progress is abandoned (not logged) as soon as a stop signal
    arrives, and training ends: long evaluation episodes do not delay the checkpoint past a
    scheduler's grace period.

    With ``eval_seed``, every evaluation starts by seeding the evaluation env with it, so that each one
    plays the same episodes (the same subjects, targets and start states drawn from the seed). Without it
    each evaluation drew new episodes from where the last one left the env's generator: on RusForensic-v0
    the same policy then scored 16–43 over five `val` episodes, too noisy to pick the best checkpoint.
    """

    def __init__(self, *args: Any, stop: GracefulStop | None = None, eval_seed: int | None = None,
                 **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.stop = stop
        self.eval_seed = eval_seed

    def _log_success_callback(self, locals_: dict[str, Any], globals_: dict[str, Any]) -> None:
        if self.stop is not None and self.stop.requested:
            raise _EvaluationAborted
        super()._log_success_callback(locals_, globals_)

    def _on_step(self) -> bool:
        if self.eval_seed is not None and self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:
            self.eval_env.seed(self.eval_seed)  # applies at the evaluation's first reset
        try:
            return super()._on_step()
        except _EvaluationAborted:
            return False

    def restore(self, since: int | None = None, until: int | None = None) -> None:
        """Read the earlier evaluations from :attr:`log_path` ``.npz``, if the file exists; the best mean reward
        to beat is the best of those after timestep ``since`` (a fine-tuning resume changed the task there: the
        evaluations before it scored another task). Evaluations after ``until`` (the checkpoint resumed from)
        are dropped: a resume from an earlier checkpoint discards the run's later steps, and their scores."""
        if self.log_path is None:
            return
        path = Path(f"{self.log_path}.npz")
        if not path.is_file():
            return
        try:
            with np.load(path) as data:
                self.evaluations_timesteps = [int(t) for t in data["timesteps"]]
                self.evaluations_results = [list(map(float, r)) for r in data["results"]]
                self.evaluations_length = [list(map(int, r)) for r in data["ep_lengths"]]
        except (OSError, KeyError, ValueError) as e:
            raise CorruptFileError(f"evaluations={str(path)!r} cannot be read: {e}") from e
        if until is not None:
            keep = [i for i, t in enumerate(self.evaluations_timesteps) if t <= until]
            self.evaluations_timesteps = [self.evaluations_timesteps[i] for i in keep]
            self.evaluations_results = [self.evaluations_results[i] for i in keep]
            self.evaluations_length = [self.evaluations_length[i] for i in keep]
        scores = [float(np.mean(r)) for t, r in zip(self.evaluations_timesteps, self.evaluations_results)
                  if since is None or t > since]
        self.best_mean_reward = max(scores) if scores else -np.inf


class SaveVecNormalize(BaseCallback):
    """Saves the VecNormalize statistics to ``path`` whenever called (as EvalCallback's
    ``callback_on_new_best``: the statistics that go with ``best_model.zip``)."""

    def __init__(self, path: str | Path):
        super().__init__()
        self.path = Path(path)

    def _on_step(self) -> bool:
        vecnorm = self.model.get_vec_normalize_env()
        if vecnorm is not None:
            write_atomic(self.path, lambda p: vecnorm.save(str(p)))
        return True


class TqdmProgress(BaseCallback):
    """A tqdm progress bar over the run's total timesteps (starting at the resumed count)."""

    def __init__(self, total: int, disable: bool = False):
        super().__init__()
        self.total = total
        self.disable = disable
        self.bar: tqdm | None = None

    def _on_training_start(self) -> None:
        self.bar = tqdm(
            total=self.total,
            initial=int(self.model.num_timesteps),
            unit="step",
            mininterval=1.0,
            disable=self.disable,
            dynamic_ncols=True,
        )

    def _on_step(self) -> bool:
        if self.bar is not None:
            self.bar.update(int(self.model.num_timesteps) - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class SkippedSubjects(BaseCallback):
    """Counts the subjects the training envs skipped because they could not be set up.

    A RUS env that draws such a subject warns and draws another (``failed_subjects`` of
    :class:`rus_gym.envs.base.RusEnv`); after each rollout this reads that record from every worker, prints one
    warning line per newly skipped subject and logs the count as ``train/subjects_skipped`` (TensorBoard).
    ``failed`` (id → error) goes into ``status.json``. Envs without the record are ignored.
    """

    def __init__(self) -> None:
        super().__init__()
        self.failed: dict[int, str] = {}
        self._available = True

    def collect(self) -> None:
        """Merge the workers' records (also called once more at the end of training)."""
        env = getattr(self, "training_env", None)  # set by init_callback, i.e. once learning started
        if not self._available or env is None:
            return
        # ask first: a SubprocVecEnv worker asked for an attribute its env lacks dies of the AttributeError
        if not env.has_attr("failed_subjects"):
            self._available = False
            return
        records = env.get_attr("failed_subjects")
        for record in records:
            for sid, error in dict(record).items():
                if int(sid) not in self.failed:
                    self.failed[int(sid)] = str(error)
                    print(f"warning: training skipped subject {sid}, which cannot be set up: {error}",
                          file=sys.stderr)
        if getattr(self.model, "_logger", None) is not None:  # the logger exists once learn() has started
            self.logger.record("train/subjects_skipped", len(self.failed))

    def _on_rollout_end(self) -> None:
        self.collect()

    def _on_step(self) -> bool:
        return True
