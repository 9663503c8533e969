"""The parts of a scan that every environment shares: following planned probe poses, commanding the probe's
tilt and depth, and the multi-rate control loop over MuJoCo.

* :class:`PathFollower` — advance along planned paths (each ``N×4×4`` ``T_world_probe`` at equal arc length)
  at a constant speed, over several paths in a given (e.g. boustrophedon) order; the pose at the current arc
  length (linear in position, slerp in rotation) and the progress over all of the episode's paths.
* :class:`ProbeCommand` — the agent's and the law's increments of in-plane tilt, out-of-plane tilt and depth,
  with their limits, in residual (added to the paper's law) or absolute (instead of it) mode, and the probe
  pose they command from a planned pose (Tang Eq. 13/16 in the probe frame).
* :class:`MultiRateLoop` — one control period: the robot target moves at 30 Hz and is interpolated in joint
  space over the period (as an industrial controller's servo loop does), force is sampled at ~200 Hz for the
  force law, MuJoCo steps at 510 Hz underneath (Tang section 3; DESIGN.md "Rates"). A torque robot (the Panda of
  ARUS) takes the pose as its Cartesian impedance set-point for the period, MuJoCo and the law at 1020 Hz.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rus_gym.geometry import interpolate_transform, quat_from_rotation_unchecked, rotx, roty

if TYPE_CHECKING:
    from rus_gym.world.scene import Scene

__all__ = ["CONTROL_HZ", "FORCE_CHUNKS", "FORCE_HZ", "IMAGE_HZ", "MultiRateLoop", "PathFollower", "ProbeCommand",
           "bearing", "clip_scalar", "path_length", "place_probe"]

CONTROL_HZ = 30.0
"""Robot target update rate (Tang section 3); one env step is one control period."""
FORCE_HZ = 200.0
"""Force read-out rate of the paper's force loop."""
IMAGE_HZ = 50.0
"""Ultrasound frame rate; of the one or two frames of a control period only the latest is rendered."""
FORCE_CHUNKS = (3, 3, 3, 3, 3, 2)
"""17 physics substeps of a 30 Hz period in 6 force samples (≈ 180 Hz; the paper reads force at 200 Hz)."""

FloatArray = NDArray[np.float64]


def clip_scalar(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` of a scalar without numpy's call overhead, with numpy's rules for NaN
    (kept) and ties (``x`` is kept, so ``-0.0`` clipped at ``0.0`` stays ``-0.0``)."""
    if x != x:
        return float(x)
    m = x if x >= lo else lo
    return float(m if m <= hi else hi)


def bearing(T_world_probe: FloatArray, point: FloatArray, scale: float = 0.2) -> FloatArray:
    """``point`` (world) seen from the probe: the unit vector to it in the probe frame and its distance /
    ``scale`` (m), as one (4,) array — how the envs' features point a policy at an estimated target."""
    d = T_world_probe[:3, :3].T @ (point - T_world_probe[:3, 3])
    dist = float(np.linalg.norm(d))
    return np.concatenate([d / max(dist, 1e-9), [dist / scale]])


def path_length(path: FloatArray) -> float:
    """Arc length of a pose path (N×4×4), m."""
    return float(np.sum(np.linalg.norm(np.diff(path[:, :3, 3], axis=0), axis=1)))


def _checked_path(P: FloatArray, k: int) -> FloatArray:
    """Path ``k`` as float64 N×4×4 rigid poses, or ValueError naming the path and the first bad pose."""
    a = np.asarray(P, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (4, 4) or len(a) < 1:
        raise ValueError(f"paths[{k}] has shape {a.shape}; allowed: N×4×4 probe poses, N >= 1")
    R = a[:, :3, :3]
    err = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    bad = ~np.isfinite(a).all(axis=(1, 2)) | (err > 1e-6) | (np.linalg.det(R) < 0)
    bad |= np.abs(a[:, 3] - (0.0, 0.0, 0.0, 1.0)).max(axis=1) > 1e-6
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"paths[{k}][{i}] is not a rigid transform (finite, orthonormal rotation with det +1, "
                         f"last row 0 0 0 1): {a[i].tolist()}")
    return a


class PathFollower:
    """Advance along planned probe paths at ``speed`` (m/s) per control period ``dt``.

    ``paths``: each an ``N×4×4`` array of poses at equal arc length. :meth:`begin` starts an episode over
    the paths in ``order``; :meth:`advance` moves the arc length on; :meth:`path_done` says whether the
    current path is finished and :meth:`next_path` moves to the next one of the order.
    """

    def __init__(self, paths: Sequence[FloatArray], speed: float, dt: float):
        if not paths:
            raise ValueError("paths=[] is empty; allowed: at least one planned path")
        self.paths = [_checked_path(P, k) for k, P in enumerate(paths)]
        self.lengths = [path_length(P) for P in self.paths]
        self.speed = float(speed)
        self.dt = float(dt)
        self.order: list[int] = [0]
        self.order_pos = 0
        self.index = 0
        self.s = 0.0

    def begin(self, order: Sequence[int]) -> None:
        """Start the episode's paths in ``order`` (indices into ``paths``) at the start of the first."""
        self.order = [int(k) for k in order]
        self.order_pos = 0
        self.start_path(self.order[0])

    def start_path(self, k: int) -> None:
        self.index = k
        self.path = self.paths[k]
        self._quats: dict[int, FloatArray] = {}
        steps = np.linalg.norm(np.diff(self.path[:, :3, 3], axis=0), axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(steps)])
        self.s = 0.0

    def advance(self) -> None:
        """Move the arc length on by one control period."""
        self.s += self.speed * self.dt

    def path_done(self) -> bool:
        return bool(self.s >= self.cum[-1])

    def next_path(self) -> bool:
        """Move to the next path of the order (True), or report that the order is done (False)."""
        self.order_pos += 1
        if self.order_pos < len(self.order):
            self.start_path(self.order[self.order_pos])
            return True
        return False

    def pose(self) -> FloatArray:
        """Planned pose at the current arc length (linear in position, slerp in rotation)."""
        P = self.path
        cum = self.cum
        s = clip_scalar(self.s, 0.0, cum[-1])
        i = min(max(int(np.searchsorted(cum, s, side="right")) - 1, 0), len(cum) - 2)
        seg = cum[i + 1] - cum[i]
        u = 0.0 if seg <= 0 else (s - cum[i]) / seg
        return interpolate_transform(P[i], P[i + 1], u, q0=self._quat(i), q1=self._quat(i + 1))

    def _quat(self, i: int) -> FloatArray:
        """Quaternion of pose ``i`` of the current path, computed once per path (consecutive steps and segments
        share them; the plan's rotations were validated when it was made)."""
        q = self._quats.get(i)
        if q is None:
            q = self._quats[i] = quat_from_rotation_unchecked(np.ascontiguousarray(self.path[i][:3, :3]))
        return q

    def progress(self) -> float:
        """Fraction of the episode's path length (all its paths) scanned so far, in [0, 1]."""
        lengths = self.lengths
        total = float(sum(lengths[k] for k in self.order))
        done = sum(lengths[k] for k in self.order[: self.order_pos])
        return clip_scalar((done + min(self.s, self.cum[-1])) / max(total, 1e-9), 0.0, 1.0)


class ProbeCommand:
    """The probe's accumulated in-plane tilt (about probe y), out-of-plane tilt (about probe x) and depth
    offset along the beam (positive presses), from the agent's action in ``[−1, 1]³`` and the paper's law.

    Per step: ``tilt_in += law_steer·[residual] + a₀·max_tilt_step`` and ``tilt_out += a₁·max_tilt_step``,
    each limited to ±``max_tilt``; ``depth = −law_dz·[residual] + a₂·max_depth`` (the law's Δz > 0 retracts).
    :attr:`tilt_rate` holds the last step's change of the two tilts (rad), so that an observation can tell a
    probe fanning out from one fanning back at the same angle.
    """

    def __init__(self, max_tilt_step: float, max_tilt: float, max_depth: float):
        self.max_tilt_step = float(max_tilt_step)
        self.max_tilt = float(max_tilt)
        self.max_depth = float(max_depth)
        self.reset()

    def reset(self) -> None:
        self.tilt_in = 0.0
        self.tilt_out = 0.0
        self.depth = 0.0
        self.tilt_rate = np.zeros(2)

    def apply(self, action: FloatArray, law_steer: float, law_dz: float, residual: bool) -> None:
        before = (self.tilt_in, self.tilt_out)
        steer = (law_steer if residual else 0.0) + action[0] * self.max_tilt_step
        self.tilt_in = clip_scalar(self.tilt_in + steer, -self.max_tilt, self.max_tilt)
        self.tilt_out = clip_scalar(self.tilt_out + action[1] * self.max_tilt_step, -self.max_tilt, self.max_tilt)
        self.depth = (-law_dz if residual else 0.0) + action[2] * self.max_depth
        self.tilt_rate = np.array([self.tilt_in - before[0], self.tilt_out - before[1]])

    def return_upright(self, depth: float) -> None:
        """A step without the agent: each tilt moves back towards zero by at most ``max_tilt_step`` and the depth
        offset is ``depth`` (e.g. on a lift planned for the upright probe)."""
        before = (self.tilt_in, self.tilt_out)
        self.tilt_in -= clip_scalar(self.tilt_in, -self.max_tilt_step, self.max_tilt_step)
        self.tilt_out -= clip_scalar(self.tilt_out, -self.max_tilt_step, self.max_tilt_step)
        self.depth = float(depth)
        self.tilt_rate = np.array([self.tilt_in - before[0], self.tilt_out - before[1]])

    def pose(self, T_planned: FloatArray, indentation: float) -> FloatArray:
        """Eq. 13/16 in the probe frame: ``T_planned`` tilted in and out of plane about the face centre, then
        pushed along the (tilted) beam by ``indentation`` plus the depth offset. Modifies and returns it."""
        T = T_planned
        R = T[:3, :3] @ roty(self.tilt_in) @ rotx(self.tilt_out)
        T[:3, :3] = R
        T[:3, 3] = T[:3, 3] + R[:, 2] * (indentation + self.depth)
        return T


class MultiRateLoop:
    """One control period of ``scene``.

    Position-servoed robots: IK to the commanded probe pose, the joint target interpolated over the period in
    ``chunks`` of physics substeps, and the contact force read after each chunk. Torque robots
    (``scene.torque_controlled``, the Panda): the commanded pose is the Cartesian impedance set-point for the whole
    period (the 30 Hz target of ARUS's controller, held while the law runs at every 1 kHz step; no IK and no joint
    target — a joint target would switch the impedance law off), the force read after each chunk. ``chunks`` sum
    to 17 (510 Hz); a scene with a multiple of that many substeps (34 at 1020 Hz) gets each chunk scaled."""

    def __init__(self, chunks: Sequence[int] = FORCE_CHUNKS):
        if not chunks or any(int(n) < 1 for n in chunks):
            raise ValueError(f"chunks={chunks!r}; allowed: a non-empty list of substep counts >= 1")
        self.chunks = tuple(int(n) for n in chunks)
        self._scaled: dict[int, tuple[int, ...]] = {}

    def chunks_for(self, n_substeps: int | None) -> tuple[int, ...]:
        """The chunks for a scene of ``n_substeps`` per period: as given when they sum to it (or it is unknown),
        scaled by an integer factor, or else ``n_substeps`` spread over as many chunks as evenly as possible."""
        total = sum(self.chunks)
        if n_substeps is None or n_substeps == total:
            return self.chunks
        out = self._scaled.get(n_substeps)
        if out is None:
            if n_substeps % total == 0:
                out = tuple(n * (n_substeps // total) for n in self.chunks)
            else:
                k = min(len(self.chunks), n_substeps)
                out = tuple(n_substeps // k + (1 if i < n_substeps % k else 0) for i in range(k))
            self._scaled[n_substeps] = out
        return out

    def run(self, scene: Scene, T_world_probe: FloatArray,
            on_force: Callable[[float, float], object] | None = None, ik_seed: FloatArray | None = None) -> None:
        """Move ``scene`` towards ``T_world_probe`` over one period; ``on_force(force_N, dt_s)`` gets each
        force sample and the time it covers (its return value is ignored).

        ``ik_seed`` (position-servoed robots): the joint configuration the period's IK starts from, e.g. a planned
        configuration on the IK branch the path follows. It only seeds the solve: the servos' targets are still
        interpolated from the last period's joint target, so the arm moves smoothly to the new solution (a seed
        that also became the interpolation's start would snap the command back to the plan at every period)."""
        chunks = self.chunks_for(getattr(scene, "n_substeps", None))
        if getattr(scene, "torque_controlled", False):
            scene.set_probe_target(T_world_probe)
            if on_force is None:  # one call: the compiled torque loop runs the whole period
                scene.step_control_period()
                return
            for n in chunks:
                scene.step_control_period(n_substeps=n)
                on_force(scene.contact_force_normal(), n * scene.model.opt.timestep)
            return
        q_from = scene.q_target
        if ik_seed is not None:
            scene.set_joint_target(ik_seed)
        q_to = scene.set_probe_target(T_world_probe).q
        n_chunks = len(chunks)
        for c, n in enumerate(chunks):
            scene.servo_between(q_from, q_to, (c + 1) / n_chunks)
            scene.step_control_period(n_substeps=n)
            if on_force is not None:
                on_force(scene.contact_force_normal(), n * scene.model.opt.timestep)


def place_probe(scene: Scene, T_world_probe: FloatArray, settle_periods: int = 3) -> None:
    """Start a path: the robot at rest with the probe on ``T_world_probe`` (IK from the home pose, physics reset
    there), then ``settle_periods`` control periods to let the contact settle (not agent time)."""
    scene.reset()
    res = scene.set_probe_target(T_world_probe, max_iter=200, ik=True)
    scene.reset(q=res.q)
    scene.set_probe_target(T_world_probe)
    for _ in range(settle_periods):
        scene.step_control_period()
