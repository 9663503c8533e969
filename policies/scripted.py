"""Scripted policies: hand-written feedback laws of the ``features`` observation beyond the papers' baselines.

They are comparison rows (``eval.compare --policies scripted:fan_sweep``) and experts for imitation
(``training.train --bc-expert scripted:fan_sweep``, :mod:`training.bc`). Each is a function of the current
observation only — no hidden state — so that a network policy of the same observation can represent it
exactly, and it behaves as SB3's ``predict`` does on single and batched observations.

``fan_sweep`` (RusForensic-v0, residual mode): the paper's outlook (MORUSS IV-C, "adaptive probe orientation
to optimize acoustic windows") as a sonographer's sweep. Along every line the probe fans out of plane between
±``amp_deg`` at ``rate`` of the tilt-rate limit per step; the direction is the sign of the last step's change
(``tilt_rate_1``; upward from rest) and turns at the limits. The depth adds a proportional term on the force
error to the paper's integrating P law (``k_p`` 0.2 mm/N per period): ``depth_gain`` of the depth range per unit
of ``(f − f_target)/f_target`` (0.3 of 10 mm per 2.5 N: 1.2 mm/N), which holds the force while the face rolls.
Chosen on train subjects only (liver, seed 0, one episode each; ``/tmp`` scripts, figures in issue #16's note):
on subjects 6–9 and 11–14, ±14° at 0.5 of the rate limit with this gain covers +4 to +17 points more of the liver
than ``moruss`` at a lower force RMSE on every subject. The same fan without the depth term costs about 0.02 N
over the law, at 1° per step about 0.19 N; ±15° (the tilt limit) lost coverage on subject 11, and a gain of 0.5
(2 mm/N) made the force loop ring (0.8–1.0 N RMSE).

The force guard: above ``guard_n`` (5 N, twice the target) the sweep tilts back toward upright at ``guard_rate``
of the rate limit (1.0) until the force falls, then goes on through upright. Without it the face chatters when it
rolls onto its edge on some bodies (0 → 6 → 0 → 12 → 16 N at 4–8° of tilt) and the scan ends in the 15 N abort:
on train subjects 0–30 (liver, seed 0, one episode each) the unguarded sweep aborted on subject 27, the guarded
one on none but 28, where the paper's law itself aborts after 12 steps. The guard changed the coverage by less than
a point on 28 of the 31 subjects; on 23 it cost 3 points at 0.2 N less force RMSE, on 26 it gained 3 points at
0.15 N less, on 27 it gained 2.8 points at half the force RMSE (0.66 against 1.32 N). A threshold of 4 N or a rate
of 0.5 did no better.

``heart_steer`` (RusCardiac-v0, residual mode): a sonographer's aim at the heart through the window. Both tilts
turn the beam toward the plan's heart prior (the ``heart_prior_bearing`` feature: the planned probe positions'
centroid plus the training subjects' mean offset, :func:`rus_gym.envs.cardiac.heart_prior` — what the pipeline
knows, not the subject's true heart), at most ``rate`` of the tilt-rate limit per step (a P law saturated at that
rate: the bearing's angle in the image plane, ``atan2(b_x, b_z)``, is approached by a positive in-plane tilt, the
out-of-plane one, ``atan2(b_y, b_z)``, by a negative out-of-plane tilt — the beam is the probe's +z, the tilts
rotate it about +y and +x), while the paper's image steering keeps ``isc_keep`` of its increment (the rest of it is
cancelled: at full strength the ISC's dithering on speckle costs force, and it pulls the sector toward bright
tissue, away from the blood pools). The depth is the paper's admittance law, untouched.
Chosen on train subjects only (``paths="one"``, seeds 0 and 1, ``/tmp`` scripts, figures in issue #14's note):
on subjects 2–9, against the law's visible heart area 0.121, μ0 0.365, force RMSE 0.65 N, the steer at 0.125 of
the limit (0.25° per step) with half the ISC saw 0.157 (+30 %), μ0 0.378 (+4 %), 0.61 N; with the ISC cancelled
0.164 (+36 %) but μ0 only +0.6 %; with the full ISC kept 0.159 at 0.71 N; at 0.25 of the limit the same heart
at more force error; the out-of-plane steer alone +23 % at 0.69 N. The opposite tilt signs lose 10–25 % of the
heart against the law, as the prior's direction would make them. ``heart_steer_no_isc`` is the same aim with the
ISC's increment cancelled whole (``isc_keep=0``).

``heart_hold`` (RusCardiac-v0, residual mode): a fixed angulation toward the heart. Both tilts are driven at the
full tilt rate to ``tilt_deg`` (:data:`HEART_HOLD_DEG`, −15° in plane and −10° out of plane) and held there, the
ISC's increment cancelled as far as the ±1 action can (against an increment at its full step the in-plane tilt is
held, not moved back, so the paper's image steering still pulls it off the limit where the image asks); the depth
is the admittance law's. It is the best constant tilt of ``python -m eval.cardiac_headroom --subjects 0-39`` on
train subjects 0–39 (+17.3 % of visible heart against the law, at a force RMSE 0.65 against 0.68 N; the next,
−15°/−5°, +15.1 %; the corner −15°/−15°, +14.2 %).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import UnknownNameError

__all__ = ["HEART_HOLD_DEG", "SCRIPTED", "FanSweep", "HeartHold", "HeartSteer", "make_scripted", "scripted_names"]

HEART_HOLD_DEG = (-15.0, -10.0)
"""``heart_hold``'s (in-plane, out-of-plane) tilt, degrees: the best constant tilt on train subjects 0–39."""


def _unwrapped(env: Any) -> Any:
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "feature_names"):
        raise ValueError(
            f"a scripted policy reads the env's feature table; {type(base).__name__} has none; allowed: an env of "
            f"the suite with obs_mode 'features' or 'dict'"
        )
    return base


class _FeatureLaw:
    """A residual law of the ``features`` observation behind SB3's ``predict``: subclasses set ``name`` and
    ``needed`` (the features they read, in :attr:`_idx` after ``__init__``) and implement :meth:`actions` on a
    ``(n, n_features)`` batch."""

    name: str
    needed: tuple[str, ...]

    def __init__(self, env: gym.Env[Any, Any]):
        base = _unwrapped(env)
        mode = str(getattr(getattr(base, "action_mode", ""), "value", getattr(base, "action_mode", "")))
        if mode != "residual":
            raise ValueError(f"{self.name} acts on top of the paper's law; action_mode={mode!r}; allowed: "
                             "'residual'")
        names = list(base.feature_names)
        for n in self.needed:
            if n not in names:
                raise ValueError(f"{self.name} needs the feature {n!r}; {type(base).__name__} has {names}")
        self._idx = [names.index(n) for n in self.needed]
        self._n = len(names)
        self._base = base
        self.action_space = env.action_space
        self.observation_space = env.observation_space

    def _batch(self, features: Any) -> NDArray[np.float64]:
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != self._n:
            raise ValueError(f"features of shape {f.shape}; allowed: (n, {self._n})")
        return f

    def actions(self, features: NDArray[np.float64]) -> NDArray[np.float32]:
        raise NotImplementedError

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[NDArray[np.float32], Any]:
        x = observation["features"] if isinstance(observation, Mapping) else observation
        x = np.asarray(x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{self.name} got a non-finite observation; allowed: finite features")
        batched = x.ndim == 2
        out = self.actions(x if batched else x[None])
        return (out if batched else out[0]), state


class FanSweep(_FeatureLaw):
    """The ``fan_sweep`` law (module docstring) behind ``predict(obs, state, episode_start, deterministic)``."""

    name = "fan_sweep"
    needed = ("tilt_out", "tilt_rate_1", "force_error")

    def __init__(
        self,
        env: gym.Env[Any, Any],
        amp_deg: float = 14.0,
        rate: float = 0.5,
        depth_gain: float = 0.3,
        guard_n: float | None = 5.0,
        guard_rate: float = 1.0,
    ):
        super().__init__(env)
        base = self._base
        max_tilt_deg = float(np.rad2deg(base.max_tilt))
        if not 0.0 < amp_deg <= max_tilt_deg:
            raise ValueError(f"amp_deg={amp_deg!r}; allowed: 0 < amp_deg <= max_tilt_deg ({max_tilt_deg:g})")
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"rate={rate!r}; allowed: a fraction of the tilt-rate limit in (0, 1]")
        if not (np.isfinite(depth_gain) and depth_gain >= 0.0):
            raise ValueError(f"depth_gain={depth_gain!r}; allowed: a finite gain >= 0")
        f_target = float(base.f_target)
        if guard_n is not None and not (np.isfinite(guard_n) and guard_n > f_target):
            raise ValueError(f"guard_n={guard_n!r}; allowed: None (no guard) or a force in N above f_target "
                             f"({f_target:g} N)")
        if not 0.0 < guard_rate <= 1.0:
            raise ValueError(f"guard_rate={guard_rate!r}; allowed: a fraction of the tilt-rate limit in (0, 1]")
        self._i_tilt, self._i_rate, self._i_err = self._idx
        self.limit = amp_deg / max_tilt_deg  # in the feature's units (tilt / max_tilt)
        self.rate, self.depth_gain = float(rate), float(depth_gain)
        # the guard's threshold in the feature's units, (f − f_target) / f_target; +inf: no guard
        self.guard_err = np.inf if guard_n is None else (float(guard_n) - f_target) / f_target
        self.guard_rate = float(guard_rate)

    def actions(self, features: NDArray[np.float64]) -> NDArray[np.float32]:
        """The actions for a ``(n, n_features)`` batch of feature vectors."""
        f = self._batch(features)
        tilt, last, err = f[:, self._i_tilt], f[:, self._i_rate], f[:, self._i_err]
        up = np.where(last < 0.0, -1.0, 1.0)
        up = np.where(tilt >= self.limit, -1.0, np.where(tilt <= -self.limit, 1.0, up))
        # the force guard: above guard_n the face is rolling onto its edge (the chatter behind the 15 N abort);
        # tilt back toward upright until the force falls, then the sweep goes on through upright (tilt_rate_1)
        guard = err > self.guard_err
        toward_upright = np.where(tilt > 0.0, -1.0, 1.0)
        act = np.zeros((f.shape[0], 3))
        act[:, 1] = np.where(guard, toward_upright * self.guard_rate, up * self.rate)
        act[:, 2] = np.clip(-self.depth_gain * err, -1.0, 1.0)
        return act.astype(np.float32)


class HeartSteer(_FeatureLaw):
    """The ``heart_steer`` law (module docstring) behind ``predict(obs, state, episode_start, deterministic)``."""

    name = "heart_steer"
    needed = ("law_steer", "heart_prior_bearing_0", "heart_prior_bearing_1", "heart_prior_bearing_2")

    def __init__(self, env: gym.Env[Any, Any], rate: float = 0.125, isc_keep: float = 0.5):
        super().__init__(env)
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"rate={rate!r}; allowed: a fraction of the tilt-rate limit in (0, 1]")
        if not 0.0 <= isc_keep <= 1.0:
            raise ValueError(f"isc_keep={isc_keep!r}; allowed: the share of the ISC's increment kept, in [0, 1]")
        self._i_law, self._i_bx, self._i_by, self._i_bz = self._idx
        self.rate, self.isc_keep = float(rate), float(isc_keep)
        self._step_rad = float(self._base.max_tilt_step)  # one action unit of tilt (rad)

    def actions(self, features: NDArray[np.float64]) -> NDArray[np.float32]:
        """The actions for a ``(n, n_features)`` batch of feature vectors."""
        f = self._batch(features)
        bx, by, bz = f[:, self._i_bx], f[:, self._i_by], f[:, self._i_bz]
        # the tilt errors (in action units) that would point the beam (+z) at the prior
        e_in = np.arctan2(bx, bz) / self._step_rad
        e_out = -np.arctan2(by, bz) / self._step_rad
        act = np.zeros((f.shape[0], 3))
        act[:, 0] = np.clip(e_in, -self.rate, self.rate) - (1.0 - self.isc_keep) * f[:, self._i_law]
        act[:, 1] = np.clip(e_out, -self.rate, self.rate)
        return np.clip(act, -1.0, 1.0).astype(np.float32)


class HeartHold(_FeatureLaw):
    """The ``heart_hold`` law (module docstring) behind ``predict(obs, state, episode_start, deterministic)``."""

    name = "heart_hold"
    needed = ("law_steer", "tilt_inplane", "tilt_outplane")

    def __init__(self, env: gym.Env[Any, Any], tilt_deg: tuple[float, float] = HEART_HOLD_DEG, rate: float = 1.0):
        super().__init__(env)
        lim = float(np.rad2deg(self._base.max_tilt))
        t = tuple(float(x) for x in tilt_deg)
        if len(t) != 2 or not all(np.isfinite(t)) or max(abs(t[0]), abs(t[1])) > lim + 1e-9:
            raise ValueError(f"tilt_deg={tilt_deg!r}; allowed: (in-plane, out-of-plane) degrees within ±{lim:g}")
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"rate={rate!r}; allowed: a fraction of the tilt-rate limit in (0, 1]")
        self._i_law, self._i_in, self._i_out = self._idx
        self.tilt_deg, self.rate = t, float(rate)
        self._target = np.deg2rad(np.asarray(t))
        self._lim = float(self._base.max_tilt)
        self._step_rad = float(self._base.max_tilt_step)

    def actions(self, features: NDArray[np.float64]) -> NDArray[np.float32]:
        """The actions for a ``(n, n_features)`` batch of feature vectors."""
        f = self._batch(features)
        # the tilt errors in action units; the ISC's increment is cancelled as far as one action unit can
        e_in = (self._target[0] - f[:, self._i_in] * self._lim) / self._step_rad
        e_out = (self._target[1] - f[:, self._i_out] * self._lim) / self._step_rad
        act = np.zeros((f.shape[0], 3))
        act[:, 0] = np.clip(e_in, -self.rate, self.rate) - f[:, self._i_law]
        act[:, 1] = np.clip(e_out, -self.rate, self.rate)
        return np.clip(act, -1.0, 1.0).astype(np.float32)


SCRIPTED: Mapping[str, Mapping[str, Callable[..., Any]]] = {
    "RusForensic-v0": {"fan_sweep": FanSweep},
    "RusCardiac-v0": {"heart_steer": HeartSteer,
                      "heart_steer_no_isc": lambda env: HeartSteer(env, isc_keep=0.0),
                      "heart_hold": HeartHold},
}
"""Scripted policies by env id, then name."""


def _table(env_id: str) -> Mapping[str, Callable[..., Any]]:
    """The scripted policies of ``env_id``, by its bare id (a ``module:`` prefix is ignored)."""
    return SCRIPTED.get(env_id.rpartition(":")[2], {})


def scripted_names(env_id: str) -> list[str]:
    """The scripted policies of ``env_id`` (its bare id: a ``module:`` prefix is ignored)."""
    return sorted(_table(env_id))


def make_scripted(name: str, env: gym.Env[Any, Any], env_id: str | None = None) -> Any:
    """The scripted policy ``name`` for ``env`` (``env_id``: default the env's spec id)."""
    if env_id is None:
        spec = getattr(getattr(env, "unwrapped", env), "spec", None) or getattr(env, "spec", None)
        env_id = getattr(spec, "id", "") or ""
    table = _table(env_id)
    if name not in table:
        raise UnknownNameError(f"scripted policy of {env_id or type(env).__name__}", name, sorted(table))
    return table[name](env)
