"""RusSweep3D-v0 — Huang et al.'s skin-inspired 3-D sweep (001_42faa4cbf2bf5233.txt) of a subject's forearm or
one of the paper's phantoms.

## Description
A UR5 carries the 38 mm linear probe (L9-4/38, imaging depth 40 mm as in III-A) with Huang's two edge force
sensors along one straight sweep over the subject's left forearm, or over a bench phantom of the paper
(``subjects="cirs_thyroid_074"``, ``"cirs_breast_073"``, ``"cirs_lumbar_034"``; also the ARUS forearm
phantoms). At reset the paper's planning stage runs on a simulated Kinect capture (scan range by R > G > B,
the single-sweep rule, poses from triangle normals; :mod:`rus_gym.envs.plans.huang`), cached per subject.
The target (:data:`TARGETS`): the forearm muscles; the thyroid lobes and isthmus with the cyst and the lesion
inside them; the breast's glandular tissue with its cysts and masses; the lumbar vertebrae (bone: the
laminae, spinous and transverse processes within the 40 mm depth).
During the episode the probe advances along the sweep at ``scan_speed`` and Huang's
two-sensor rule (section II-E, :func:`rus_gym.control.two_sensor.two_sensor_adjustment`, integrated as in
Fig. 8) keeps both edge forces in the band around ``f_target``; the agent acts on the probe's tilt and depth on
top of the rule (``action_mode="residual"``) or instead of it (``"absolute"``). Every frame is recorded with
its pose (tracked B-scans, :meth:`SweepEnv.tracked_frames`) for 3-D reconstruction
(:mod:`rus_gym.pipeline.reconstruct`); the reward counts the target's voxels newly imaged.

## Action Space
``Box(-1, 1, (3,), float32)``, scaled inside the env:

| index | meaning | min | max | unit |
|---|---|---|---|---|
| 0 | tilt increment about the axis normal to V_p and V_e (probe y) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 1 | tilt increment about V_e (probe x, along the array) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 2 | depth offset along V_p (positive presses) | −max_depth_mm | +max_depth_mm | mm |

Accumulated tilts are limited to ±``max_tilt_deg``. In residual mode the rule's rotation increment is added to
index 0 and its integrated translation to index 2.

## Observation Space
``"image"``: ``Box(0, 255, (1, image_size, image_size), uint8)`` (128 by default: the simulator's square frame,
0.31 mm pixels over the 40 mm field — the speed RL needs; :meth:`SweepEnv.tracked_frames` with
``frame="sonix"`` gives the paper's 488 × 356 Sonix frame, resampled from it);
``"features"``: :data:`FEATURES` (the two edge forces, the
wrench, the tilt state and depth, progress, the rule's commands for the step, the per-column coupling of the
frame in 16 bins, and the target coverage so far); ``"dict"``: both.

## Rewards
``r = Σ_k r_k``, each in ``info["reward_<k>"]``:

* ``coverage = w_coverage · n_new / n_ref`` — target voxels (1 mm, body frame) newly imaged by this frame,
  coupled and unshadowed (ground-truth labels), per ``n_ref`` = one layer of voxels across the face and 1 cm
  deep (what a fully coupled frame adds per voxel of advance over a 1 cm deep target);
* ``coupling = w_coupling · c̄`` — the frame's mean scanline coupling (``info["coupling"]``): Huang's aim, a face
  that couples over its whole width; the image quality of the target itself is ``info["image_quality"]``, the
  share of the frame showing the target visibly;
* ``force = −w_force · k/2`` — ``k`` of the two edge sensors outside Huang's working range [1, 8] N;
* ``action = −w_action · ‖a‖²/3``.

## Starting State
The probe on the sweep's first pose, pressed by the indentation of 5 N on the whole face
(:data:`INITIAL_FORCE`).

## Episode End
Termination: the total contact force (which bounds each edge force) above ``force_abort`` (15 N), or contact
lost for longer than ``contact_loss_s``. Truncation: the end of the sweep. The last step's ``info`` carries
``final_coverage`` and the metrics of the episode's reconstructed volume (:meth:`SweepEnv.volume_metrics`,
computed once, at the end):

* ``final_empty_fraction`` — empty voxels inside the target under the swept field of view (Huang's Fig. 12):
  the tracked frames reconstructed by pixel nearest-neighbour (no hole filling, so a gap stays a gap) into the
  1 mm coverage grid, the pixels of uncoupled scanlines (coupling < 0.5: black on a scanner) carrying no data;
* ``final_dice`` — Dice of the thresholded target against its labels: the reconstruction thresholded midway
  between the reference's mean grey inside and outside the target, within the swept field of view;
* ``final_intensity_rmse`` — RMS grey difference (0–255) from a noise-free reference sweep over the target's
  voxels both filled: the same poses and labels with every pixel at its tissue's expected grey (a line in
  depth per tissue and visibility, fitted once per subject to frames rendered along the planned sweep with
  every element coupled) — the speckle, noise and the face's partial coupling are what differ;
* ``n_frames`` — the tracked frames (one per control step and the reset frame).

## Arguments
``subjects`` (ids, a split, or phantom names), ``obs_mode``, ``action_mode``, ``image_size`` (128),
``scan_speed`` (m/s, 0.005), ``f_target`` (N, 1.5), ``f_band``
(N, 0.5: the band [1, 2] N at the low end of Huang's [1, 8] N — on a forearm narrower than the 38 mm face
the edge sensors carry a tenth of the whole-face force each, so higher targets press the face past the 15 N
abort), ``max_tilt_step_deg`` (1), ``max_tilt_deg`` (10), ``max_depth_mm`` (4), weights ``w_coverage,
w_coupling, w_force, w_action``, ``render_mode``, ``force_abort``, ``contact_loss_s``, ``task_cache_size``.

## Version History
* v0: initial release; the paper's phantoms, the 40 mm depth, the Sonix frame and the volume metrics added.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.tissues import SKELETAL_MUSCLES
from rus_gym.envs._coverage import mark_voxels
from rus_gym.envs.base import RANDOM_BASELINE, ActionMode, Baseline, Metric, ObsMode, RewardBook, RusEnv, Signal
from rus_gym.envs.features import Feature, FeatureTable
from rus_gym.envs.render import Label, Trace, composite_frame
from rus_gym.envs.scan import PathFollower, ProbeCommand, clip_scalar, place_probe
from rus_gym.envs.sensing import ProbeReading

N_COLUMN_BINS = 16
FORCE_RANGE = (1.0, 8.0)
"""Huang II-E: both edge forces should fall in [1 N, 8 N]."""
INITIAL_FORCE = 5.0
"""Whole-face force of the starting indentation (N): the planned pose pressed by ``F / k_tissue``."""
VOXEL = 0.001
"""Edge of the coverage grid's voxels (m)."""
TARGET_TISSUES = SKELETAL_MUSCLES
"""The forearm muscles (the target of the sweep)."""
TARGETS: dict[str, tuple[str, ...]] = {
    "forearm": TARGET_TISSUES,
    "cirs_thyroid_074": ("thyroid", "cyst", "lesion"),
    "cirs_breast_073": ("breast", "cyst", "lesion"),
    "cirs_lumbar_034": ("bone",),
    "arus_forearm_simple": ("pva",),
    "arus_forearm_realistic": TARGET_TISSUES[1:],
}
"""Scanned object → target tissues (the thyroid phantom's cyst and lesion lie in its lobes, the breast's cysts and
masses in its glandular tissue)."""
PROBE_DEPTH = 0.04
"""Imaging depth (m), III-A."""
COUPLED = 0.5
"""A scanline with coupling below this carries no data in the volume metrics (black on a scanner)."""
N_REFERENCE_FRAMES = 24
"""Frames along the planned sweep rendered once per subject to fit the noise-free reference's grey levels."""

FEATURES = FeatureTable([
    Feature("edge_force", 0.0, 1.0, lambda e: e._reading.edges / 9.8, "edge forces (left, right) / 9.8 N", size=2),
    Feature("force_x", -10.0, 10.0, lambda e: e._reading.wrench[0] / 10.0, "F/T force x, N/10"),
    Feature("force_y", -10.0, 10.0, lambda e: e._reading.wrench[1] / 10.0, "F/T force y, N/10"),
    Feature("force_z", -10.0, 10.0, lambda e: e._reading.wrench[2] / 10.0, "F/T force z, N/10"),
    Feature("torque_x", -10.0, 10.0, lambda e: e._reading.wrench[3], "F/T torque x, N·m"),
    Feature("torque_y", -10.0, 10.0, lambda e: e._reading.wrench[4], "F/T torque y, N·m"),
    Feature("torque_z", -10.0, 10.0, lambda e: e._reading.wrench[5], "F/T torque z, N·m"),
    Feature("tilt_normal", -1.0, 1.0, lambda e: e._cmd.tilt_in / e.max_tilt, "tilt about probe y / max_tilt"),
    Feature("tilt_array", -1.0, 1.0, lambda e: e._cmd.tilt_out / e.max_tilt, "tilt about V_e / max_tilt"),
    Feature("depth_offset", -1.0, 1.0, lambda e: e._cmd.depth / e.max_depth, "depth offset / max_depth"),
    Feature("progress", 0.0, 1.0, lambda e: e._follower.progress(), "fraction of the sweep scanned"),
    Feature("law_steer", -1.0, 1.0, lambda e: e._law_theta / e.max_tilt_step,
            "the two-sensor rule's rotation for this step, action units"),
    Feature("law_depth", -1.0, 1.0, lambda e: e._law_depth / e.max_depth,
            "the two-sensor rule's integrated translation, action units"),
    Feature("coupling", 0.0, 1.0, lambda e: e._column_coupling, "per-column coupling of the frame", size=N_COLUMN_BINS),
    Feature("coverage", 0.0, 1.0, lambda e: e._coverage_fraction(), "share of the target's voxels imaged so far"),
])
"""The ``features`` observation, declared once."""
FEATURE_NAMES = FEATURES.names


@dataclass
class SweepTask:
    """Built once per subject: scene, simulator, the planned sweep, the target's voxels."""

    subject_id: int
    scene: Any
    sim: Any
    path: NDArray[np.float64]
    target_lut: NDArray[np.bool_]
    grid_origin: NDArray[np.float64]
    grid_shape: tuple[int, int, int]
    target_voxels: NDArray[np.bool_]
    """Voxels of the coverage grid holding target tissue (ground truth)."""
    T_probe_image: NDArray[np.float64]
    pixel: float
    name: str = "forearm"
    """The scanned object: ``"forearm"`` or the phantom's name."""
    col_line: NDArray[np.int64] | None = None
    """Scanline of each image column (−1 outside the field of view)."""
    fov: NDArray[np.bool_] | None = None
    reference: NDArray[np.float32] | None = None
    """``(256, 2, 2)``: per label and visibility (0/1) the noise-free grey ``a + b·row`` as ``(a, b)``."""


class SweepEnv(RusEnv):
    """RusSweep3D-v0; see the module docstring."""

    signals: ClassVar[tuple[Signal, ...]] = (
        Signal("coverage", "", "higher", "share of the target's voxels imaged so far"),
        Signal("new_target_voxels", "", "higher", "target voxels this frame added"),
        Signal("image_quality", "", "higher", "share of the frame showing the target visibly"),
        Signal("coupling", "", "higher", "the frame's mean scanline coupling"),
        Signal("force", "N", None, "total contact force"),
        Signal("force_error", "N", None, "mean edge force − f_target"),
        Signal("force_left", "N", None, "left edge sensor"),
        Signal("force_right", "N", None, "right edge sensor"),
        Signal("forces_in_range", "", "higher", "1 when both edge forces are in [1, 8] N"),
        Signal("tilt_normal", "rad", None, "tilt about probe y"),
        Signal("tilt_array", "rad", None, "tilt about V_e"),
        Signal("depth_offset", "m", None, "depth offset along V_p"),
        Signal("progress", "", None, "fraction of the sweep scanned"),
        Signal("in_contact", "", None, "probe in contact with the skin"),
    )
    key_metrics: ClassVar[tuple[Metric, ...]] = (
        Metric("mean_final_empty_fraction", "empty voxels in target", "", "lower",
               "share of the target's voxels under the swept field of view left empty by the reconstruction "
               "(Huang Fig. 12)"),
        Metric("mean_final_coverage", "target coverage", "", "higher",
               "share of the target's voxels imaged (visible) by the end of the sweep"),
        Metric("mean_final_dice", "target Dice", "", "higher",
               "Dice of the thresholded reconstruction against the target's labels"),
        Metric("mean_final_intensity_rmse", "intensity RMSE", "", "lower",
               "grey-value RMSE (0-255) of the reconstruction against a noise-free reference sweep"),
        Metric("mean_n_frames", "frames", "", "higher",
               "tracked frames of the sweep (fewer: it ended early)"),
        Metric("mean_forces_in_range", "both forces in [1, 8] N", "", "higher", "share of steps (Huang II-E)"),
        Metric("mean_image_quality", "visible target in view", "", "higher",
               "share of the frame showing the target visibly (coupled, unshadowed target tissue)"),
        Metric("mean_coupling", "coupling", "", "higher", "mean scanline coupling"),
    )
    baselines: ClassVar[tuple[Baseline, ...]] = (
        Baseline("two_sensor", "the paper's rule (II-E): both edge forces into the band", ("law_steer", "law_depth")),
        Baseline("rigid", "the planned poses without force feedback (the paper's comparison run)", ()),
        RANDOM_BASELINE,
    )
    law_components: ClassVar[Mapping[str, int]] = {"law_steer": 0, "law_depth": 2}
    features: ClassVar[FeatureTable] = FEATURES

    def __init__(
        self,
        *,
        subjects: str | int | Sequence[int] = "train",
        obs_mode: str | ObsMode = ObsMode.DICT,
        action_mode: str | ActionMode = ActionMode.RESIDUAL,
        image_size: int = 128,
        scan_speed: float = 0.005,
        f_target: float = 1.5,
        f_band: float = 0.5,
        max_tilt_step_deg: float = 1.0,
        max_tilt_deg: float = 10.0,
        max_depth_mm: float = 4.0,
        w_coverage: float = 1.0,
        w_coupling: float = 0.25,
        w_force: float = 0.25,
        w_action: float = 0.01,
        render_mode: str | None = None,
        force_abort: float = 15.0,
        contact_loss_s: float = 0.5,
        task_cache_size: int = 8,
    ):
        super().__init__(subjects=subjects, obs_mode=obs_mode, action_mode=action_mode, render_mode=render_mode,
                         force_abort=force_abort, contact_loss_s=contact_loss_s, task_cache_size=task_cache_size)
        self._positive(scan_speed=scan_speed, f_target=f_target, f_band=f_band)
        self.w = self._weights(w_coverage=w_coverage, w_coupling=w_coupling, w_force=w_force, w_action=w_action)
        self.scan_speed, self.f_target, self.f_band = float(scan_speed), float(f_target), float(f_band)
        if isinstance(image_size, bool) or int(image_size) != image_size or not 32 <= int(image_size) <= 1024:
            raise ValueError(f"image_size={image_size!r}; allowed: an integer in [32, 1024] (pixels)")
        self.image_size = int(image_size)
        self._setup_probe_scan(max_tilt_step_deg, max_tilt_deg, max_depth_mm, FEATURES.space(), self.image_size)

    # ------------------------------------------------------------------------------------------------------
    def _build_task(self, subject_id: int) -> SweepTask:
        from rus_gym.anatomy import make_subject
        from rus_gym.anatomy.imported import subject_seed
        from rus_gym.anatomy.tissues import label
        from rus_gym.envs.plans.huang import cached_sweep
        from rus_gym.errors import UnknownNameError
        from rus_gym.ultrasound import Simulator, linear_probe
        from rus_gym.ultrasound.metrics import target_lut
        from rus_gym.world import build_scene

        subject = make_subject(subject_id)
        if "forearm" in subject.windows:
            name, window = "forearm", "forearm"
        elif "phantom" in subject.windows:
            name, window = subject.name, "phantom"
            if name not in TARGETS:
                raise UnknownNameError("phantom", name, [k for k in TARGETS if k != "forearm"])
        else:
            raise UnknownNameError("subject's scan window", ", ".join(subject.windows) or "(none)",
                                   ["forearm", "phantom"])
        scene = build_scene(subject.heightmap, robot="ur5", probe="linear", camera="bracket",
                            keypoints=subject.keypoints, tissue_damping_ratio=0.1)
        vol = subject.windows[window]
        path = cached_sweep(subject_id, scene, vol)
        probe = linear_probe(out_size=self.image_size, depth=PROBE_DEPTH)
        sim = Simulator(subject.volumes_for(window), probe, seed=subject_seed(subject_id))
        lut = target_lut([label(n) for n in TARGETS[name]])
        # coverage grid: 1 mm voxels (body frame) around the sweep, down to the probe's depth
        pb = path[:, :3, 3] @ scene.T_body_world[:3, :3].T + scene.T_body_world[:3, 3]
        half = probe.width / 2 + 0.005
        lo = pb.min(axis=0) - np.array([half, half, probe.depth])
        hi = pb.max(axis=0) + np.array([half, half, 0.005])
        shape = tuple(int(np.ceil((h - l) / VOXEL)) + 1 for l, h in zip(lo, hi))
        ax = [lo[d] + VOXEL * np.arange(shape[d]) for d in range(3)]
        centres = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)
        target = lut[vol.sample(centres)].reshape(shape)
        x0, z0, px = probe.image_extent()
        # image frame (u along the columns = probe x, v along the rows = probe z) in the probe frame
        T_pi = np.eye(4)
        T_pi[:3, :3] = np.stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], axis=1)
        T_pi[:3, 3] = [x0 + 0.5 * px, 0.0, z0 + 0.5 * px]
        n = probe.out_size
        xc, _ = probe.pixel_to_probe(np.zeros(n), np.arange(n, dtype=np.float64))
        line, _ = probe.beam_coordinates(xc, np.full(n, 0.5 * probe.depth))
        col_line = np.where(line >= 0, np.rint(line), -1).astype(np.int64)
        task = SweepTask(subject_id, scene, sim, path, lut, lo, shape, target, T_pi, px,  # type: ignore[arg-type]
                         name=name, col_line=col_line, fov=sim.fov.copy())
        task.reference = _reference_levels(task, INITIAL_FORCE / scene.tissue_stiffness).astype(np.float32)
        return task

    def _reset_task(self, options: dict[str, Any]) -> dict[str, Any]:
        task: SweepTask = self.task
        task.sim.rng = np.random.default_rng(int(self.np_random.integers(2**63 - 1)))
        self._follower = PathFollower([task.path], self.scan_speed, self.dt)
        self._follower.begin([0])
        self._cmd = ProbeCommand(self.max_tilt_step, self.max_tilt, self.max_depth)
        self._law_depth = 0.0
        self._law_theta = 0.0
        self._d0 = INITIAL_FORCE / task.scene.tissue_stiffness
        self._filled = np.zeros(task.grid_shape, bool)
        self._n_filled = 0
        self._n_target = max(int(task.target_voxels.sum()), 1)
        self._frames: list[NDArray[np.uint8]] = []
        self._labels: list[NDArray[np.uint8]] = []
        self._visible: list[NDArray[np.bool_]] = []
        self._coupled: list[NDArray[np.bool_]] = []
        self._poses: list[NDArray[np.float64]] = []
        self._volume_metrics: dict[str, float] | None = None
        self._history: list[tuple[float, float, float]] = []
        place_probe(task.scene, self._cmd.pose(self._follower.pose(), self._d0))
        self._sense()
        return self._info()

    def _sense(self) -> None:
        from rus_gym.control.two_sensor import two_sensor_adjustment

        task: SweepTask = self.task
        sc = task.scene
        self._reading = reading = ProbeReading.read(sc, task.sim.probe.n_lines, edges=True)
        T_world_probe = sc.T_world_probe()
        T_body_probe = sc.T_body_world @ T_world_probe
        self._frame = fr = task.sim.render(T_body_probe, reading.coupling, force=reading.force, t=sc.time)
        self._frames.append(fr.bmode.copy())
        self._labels.append(fr.labels.copy())
        self._visible.append(fr.visible.copy())
        self._coupled.append(reading.coupling >= COUPLED)
        self._poses.append(T_world_probe @ task.T_probe_image)
        cols = reading.coupling.reshape(N_COLUMN_BINS, -1).mean(axis=1)
        self._column_coupling = cols
        self._new = self._mark_coverage(T_body_probe)
        fl, fr_ = float(reading.edges[0]), float(reading.edges[1])  # type: ignore[index]
        cmd = two_sensor_adjustment(fl, fr_, self.f_target, self.f_band)
        # Fig. 8: the integrator I(s) accumulates d; θ > 0 presses the left sensor: a rotation by +θ about the
        # probe's y, the tilt index 0 acts on
        self._law_depth = clip_scalar(self._law_depth + cmd.d, -self.max_depth, self.max_depth)
        self._law_theta = clip_scalar(cmd.theta, -self.max_tilt_step, self.max_tilt_step)

    def _mark_coverage(self, T_body_probe: NDArray[np.float64]) -> int:
        """Mark the voxels this frame images (coupled, unshadowed, target tissue); returns how many are new."""
        task: SweepTask = self.task
        fr = self._frame
        seen = fr.visible & task.target_lut[fr.labels]
        self._quality = float(np.count_nonzero(seen)) / seen.size
        T = T_body_probe @ task.T_probe_image
        n_new = mark_voxels(seen, T, task.pixel, np.asarray(task.grid_origin, np.float64), VOXEL,
                            task.target_voxels, self._filled)
        self._n_filled += n_new
        return n_new

    def _coverage_fraction(self) -> float:
        return float(self._n_filled / self._n_target)

    def _step_task(self, action: NDArray[np.float64], book: RewardBook) -> dict[str, Any]:
        task: SweepTask = self.task
        residual = self.action_mode is ActionMode.RESIDUAL
        self._cmd.apply(action, self._law_theta, -self._law_depth, residual)
        self._follower.advance()
        self._loop.run(task.scene, self._cmd.pose(self._follower.pose(), self._d0))
        path_end = self._follower.path_done()
        self._sense()
        edges = self._reading.edges
        assert edges is not None
        out = int(np.sum((edges < FORCE_RANGE[0]) | (edges > FORCE_RANGE[1])))
        n_ref = max(self.scan_speed * self.dt / VOXEL, 1.0) * task.sim.probe.width / VOXEL * 10.0
        w = self.w
        book.add("coverage", w["coverage"] * self._new / n_ref)
        book.add("coupling", w["coupling"] * float(self._reading.coupling.mean()))
        book.add("force", -w["force"] * out / 2.0)
        book.add("action", -w["action"] * float(action @ action) / 3.0)
        self._history.append((float(edges[0]), float(edges[1]), self._cmd.tilt_in))
        info = self._info()
        info["path_end"] = path_end
        return info

    def _end_info(self) -> dict[str, Any]:
        return {"final_coverage": self._coverage_fraction(), **self.volume_metrics()}

    def volume_metrics(self) -> dict[str, float]:
        """The episode's reconstructed volume against the ground truth (see "Episode End"), computed once per
        episode (the first call after the sweep ends or whenever asked; cached until the next reset)."""
        if self.task is None:
            raise RuntimeError("volume_metrics() called before reset()")
        if self._volume_metrics is None or self._volume_metrics["n_frames"] != len(self._frames):
            self._volume_metrics = _volume_metrics(self)
        return dict(self._volume_metrics)

    def _info(self) -> dict[str, Any]:
        edges = self._reading.edges
        assert edges is not None
        in_range = bool(np.all((edges >= FORCE_RANGE[0]) & (edges <= FORCE_RANGE[1])))
        return {
            "coverage": self._coverage_fraction(),
            "new_target_voxels": float(self._new),
            "image_quality": self._quality,
            "coupling": float(self._reading.coupling.mean()),
            "force": self._reading.force,
            # the force law's error: the mean edge force against the target (as Tang's force_error is)
            "force_error": float(edges.mean()) - self.f_target,
            "force_left": float(edges[0]),
            "force_right": float(edges[1]),
            "forces_in_range": float(in_range),
            "tilt_normal": self._cmd.tilt_in,
            "tilt_array": self._cmd.tilt_out,
            "depth_offset": self._cmd.depth,
            "progress": self._follower.progress(),
            "in_contact": self._reading.in_contact,
            "probe_position": self.task.scene.T_world_probe()[:3, 3].copy(),
        }

    def _observe(self) -> Any:
        return self._compose_observation(self._frame.bmode, lambda: FEATURES.vector(self))

    def tracked_frames(self, frame: str = "observation", reference: str = "world", spacing: float | None = None,
                       mask_uncoupled: bool = True) -> Any:
        """The episode's B-scans with the poses of their image planes, for
        :func:`rus_gym.pipeline.reconstruct.reconstruct` (Huang IV).

        ``frame``: ``"observation"`` (the simulator's ``image_size``² frames, uint8 grey as float) or ``"sonix"``
        (the paper's 488 × 356 frame, :func:`rus_gym.pipeline.huang.sonix_resample`, NaN off the field of view
        and, with ``mask_uncoupled``, on uncoupled scanlines). ``reference``: ``"world"`` or ``"body"`` (the
        subject's frame, that of its labels). ``spacing`` (m): keep the first frame and then each one whose
        image origin has travelled past the next multiple of ``spacing`` along the sweep (the paper's
        point-by-point frames) instead of every control step's."""
        from rus_gym.errors import check_choice
        from rus_gym.pipeline.huang import SONIX_SPACING, sonix_resample, sonix_T_probe_image
        from rus_gym.pipeline.reconstruct import TrackedFrames

        check_choice("frame", frame, ("observation", "sonix"))
        check_choice("reference", reference, ("world", "body"))
        if self.task is None:
            raise RuntimeError("tracked_frames() called before reset()")
        task: SweepTask = self.task
        T = np.stack(self._poses)
        idx = np.arange(len(T))
        if spacing is not None:
            self._positive(spacing=spacing)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1))])
            idx = np.unique(np.minimum(np.searchsorted(s, np.arange(0.0, s[-1] + 1e-12, spacing)), len(s) - 1))
            T = T[idx]
        if reference == "body":
            T = task.scene.T_body_world @ T
        px = task.pixel
        images = np.stack([self._frames[i] for i in idx])
        if frame == "observation":
            return TrackedFrames(images.astype(np.float32), T, (px, px))
        x0, z0, _ = task.sim.probe.image_extent()
        T_sonix = T @ np.linalg.inv(task.T_probe_image) @ sonix_T_probe_image()
        assert task.fov is not None
        valid = self._data_mask()[idx] if mask_uncoupled else task.fov
        return TrackedFrames(sonix_resample(images, x0, z0, px, valid), T_sonix, SONIX_SPACING)

    def _data_mask(self, start: int = 0, stop: int | None = None) -> NDArray[np.bool_]:
        """``N×H×W``: pixels of frames ``start:stop`` with data (in the field of view, on coupled scanlines)."""
        task: SweepTask = self.task
        assert task.col_line is not None and task.fov is not None
        coupled = np.stack(self._coupled[start:stop])  # N × n_lines
        cols = np.where(task.col_line >= 0, coupled[:, np.maximum(task.col_line, 0)], False)  # N × W
        return cols[:, None, :] & task.fov[None]

    def body_surface_points(self, step: int = 4) -> NDArray[np.float64]:
        """World points (N×3) of the subject's skin around the scan path(s) (for reports' 3D path plots)."""
        if self.task is None:
            raise RuntimeError("body_surface_points() called before reset()")
        return self._surface_points_around(self.task.path[:, :3, 3], 0.04, step)

    def _render_frame(self) -> NDArray[np.uint8]:
        hist = np.array(self._history).reshape(-1, 3)
        scene_img = self.task.scene.render_rgb(320, 240, path=self.task.path[:, :3, 3])
        traces = [Trace(hist[:, 0], 0.0, 10.0, 90, 84, (200, 40, 40)),
                  Trace(hist[:, 1], 0.0, 10.0, 90, 84, (40, 160, 40)),
                  Trace(hist[:, 2], -self.max_tilt, self.max_tilt, 90, 84, (40, 90, 200))]
        edges = self._reading.edges
        assert edges is not None
        labels = [Label(f"L {edges[0]:4.1f} N", 4, (200, 40, 40)), Label(f"R {edges[1]:4.1f} N", 90, (40, 160, 40)),
                  Label(f"cover {100 * self._coverage_fraction():4.1f} %", 180, (0, 0, 0))]
        return composite_frame(self._frame.bmode, scene_img, traces, labels)


def _reference_levels(task: SweepTask, indentation: float) -> NDArray[np.float64]:
    """The noise-free reference's grey levels (see "Episode End"): frames rendered along the planned sweep with
    every element coupled; per label and visibility a least-squares line ``grey = a + b·row`` (a constant
    where a group has fewer than 50 pixels spread over rows, the class's mean where it has none)."""
    sim, sc = task.sim, task.scene
    n_lab = 256
    n_rows = sim.probe.out_size
    sums = np.zeros((5, n_lab * 2))
    ones = np.ones(sim.probe.n_lines)
    state = sim.rng
    sim.rng = np.random.default_rng(0)
    rows = np.broadcast_to(np.arange(n_rows, dtype=np.float64)[:, None], (n_rows, n_rows))
    for k in np.linspace(0, len(task.path) - 1, N_REFERENCE_FRAMES).astype(int):
        T = task.path[k].copy()
        T[:3, 3] += T[:3, 2] * indentation
        fr = sim.render(sc.T_body_world @ T, ones, force=INITIAL_FORCE)
        fov = sim.fov
        g = (fr.labels.astype(np.int64) * 2 + fr.visible)[fov]
        r, y = rows[fov], fr.bmode[fov].astype(np.float64)
        for m, w in enumerate((np.ones_like(r), r, r * r, y, r * y)):
            sums[m] += np.bincount(g, weights=w, minlength=n_lab * 2)
    sim.rng = state
    n, sr, srr, sy, sry = sums
    out = np.zeros((n_lab * 2, 2))
    den = n * srr - sr * sr
    line = (n >= 50) & (den > 1e-9 * np.maximum(n, 1) ** 2 * n_rows**2)
    out[line, 1] = (n * sry - sr * sy)[line] / den[line]
    out[line, 0] = (sy[line] - out[line, 1] * sr[line]) / n[line]
    const = ~line & (n > 0)
    out[const, 0] = sy[const] / n[const]
    for vis in (0, 1):  # groups never rendered: the class's mean grey
        idx = np.arange(vis, n_lab * 2, 2)
        empty = idx[n[idx] == 0]
        out[empty, 0] = sy[idx].sum() / max(n[idx].sum(), 1.0)
    return out.reshape(n_lab, 2, 2)


def _volume_metrics(env: SweepEnv) -> dict[str, float]:
    """Reconstruct the episode's frames and their noise-free reference (pixel nearest-neighbour, body frame, the
    1 mm coverage grid, no hole filling; :func:`rus_gym.envs._sweep3d_kernels.bin_episode`) and compare them with
    the target's labels (see "Episode End")."""
    from rus_gym.envs._sweep3d_kernels import bin_episode
    from rus_gym.pipeline.reconstruct import dice, empty_fraction, intensity_rmse, pnn_volume

    task: SweepTask = env.task
    assert task.reference is not None and task.fov is not None and task.col_line is not None
    shape = task.grid_shape
    acc, racc = np.zeros(shape), np.zeros(shape)
    cnt, rcnt = np.zeros(shape, np.int32), np.zeros(shape, np.int32)
    T_all = np.ascontiguousarray(task.scene.T_body_world @ np.stack(env._poses))
    bin_episode(np.stack(env._frames), np.stack(env._labels), np.stack(env._visible), np.stack(env._coupled),
                task.col_line, task.fov, task.reference, T_all, task.pixel, np.asarray(task.grid_origin, float),
                VOXEL, acc, cnt, racc, rcnt)
    vol = pnn_volume(acc, cnt, fill_passes=0)
    ref_vol = pnn_volume(racc, rcnt, fill_passes=0)
    swept = rcnt > 0
    target = task.target_voxels & swept
    inside = ref_vol[target]
    outside = ref_vol[swept & ~task.target_voxels]
    if inside.size and outside.size:
        t_in, t_out = float(inside.mean()), float(outside.mean())
        thr = 0.5 * (t_in + t_out)
        with np.errstate(invalid="ignore"):
            pred = (vol >= thr) if t_in >= t_out else (vol <= thr)
        d = dice(pred & swept, target)
    else:
        d = float("nan")
    return {
        "final_empty_fraction": empty_fraction(vol, target),
        "final_dice": d,
        "final_intensity_rmse": intensity_rmse(vol, ref_vol, target),
        "n_frames": float(len(env._frames)),
        "target_voxels_swept": float(target.sum()),
    }
