"""RusMuscle-v0 — ARUS (003_5c615332ef8e7054.txt): a torque-controlled Panda scans the forearm muscles with
hybrid PI force control, segments every frame, reconstructs the muscles and bones, and re-scans by visual servoing.

## Description
A Franka Panda under Cartesian impedance control (section II-E: ``τ_d = τ_task + τ_nullspace + τ_coriolis``,
:class:`rus_gym.world.CartesianImpedanceController`, evaluated in compiled code at every 1/1020 s physics step of
the world, :mod:`rus_gym.world.torque` — the real Franka runs it at 1 kHz) carries the 12 MHz, 38 mm linear probe
(6 cm depth, TGC; :func:`rus_gym.ultrasound.linear_probe`) along ARUS's trajectory (II-D,
:mod:`rus_gym.envs.plans.arus`: one RGB-D capture, RANSAC table plane, fiducial ROI, mesh, poses 0.5 mm apart normal
to the surface) over

* the left forearm of a virtual subject: the targets are the ulna and radius (one class) and the four extensors
  of Table II (extensor carpi ulnaris, digiti minimi, digitorum, carpi radialis brevis);
* or the paper's phantoms: ``"arus_simple"`` (gelatine block, one PVA muscle layer, two PLA bones) and
  ``"arus_realistic"`` (forearm-shaped gelatine, four PVA extensors, PLA ulna and radius; Table II's classes).

The hybrid law (Eq. 6–8, :class:`rus_gym.control.hybrid_force.PIForceController`, ``f_dz = 3 N``) moves the
reference pose along the probe's z by ``p_adj = k_p f_ez + k_i ∫ f_ez dt`` once per control period — ARUS reads
the force from the joint torques at 30 Hz at most (IV-B, Eq. 10), so the force loop runs at the 30 Hz control rate
— and is off out of contact; the safety rules of II-E pause the scan above 6 N (the probe holds its place along
the path and backs off at ``retract_speed``, 5 mm/s, past the PI law's clamp if it must, until the force is below
4.8 N; then the PI law resumes from there) and abort it above 15 N. The agent acts on
the probe's tilt and depth on top of the law (``action_mode="residual"``) or instead of it (``"absolute"``).

Every frame is segmented once (``segmentation``: the documented label-noise model by default, or the shipped
fast U-Net of :mod:`rus_gym.segmentation`) and, when accepted, converted to points (Eq. 3) — the reconstruction.
Visual servoing (II-G, :mod:`rus_gym.control.visual_servoing`): ``"local"`` judges each frame against the union
of its neighbours (Eq. 9) and the [1, 5] N force tolerance, drops the rejected ones from the reconstruction and
re-scans their poses after the trajectory; ``"global"`` finds the gaps of the reconstructed muscle and bone
clouds after the trajectory, projects them to the skin and scans them; ``"both"`` does the local re-scan, then
the global one. Between re-scan segments the probe slides along the skin at ``transit_speed`` without
recording.

## Action Space
``Box(-1, 1, (3,), float32)``, scaled inside the env:

| index | meaning | min | max | unit |
|---|---|---|---|---|
| 0 | tilt increment about probe y (in the image plane) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 1 | tilt increment about probe x (the array, out of plane) | −max_tilt_step_deg | +max_tilt_step_deg | deg |
| 2 | depth offset along the beam (positive presses) | −max_depth_mm | +max_depth_mm | mm |

Accumulated tilts are limited to ±``max_tilt_deg``. In residual mode the PI law's adjustment ``p_adj`` (Eq. 6) is
added to index 2; ARUS has no tilt law (the probe stays normal to the planned surface).

## Observation Space
``"image"``: ``Box(0, 255, (1, 128, 128), uint8)``, the B-mode frame; ``"features"``: :data:`FEATURES` — force and
its error, the wrench, tilts and depth, progress and phase, the PI law's adjustment for the step, and per
foreground class (5 slots; the simple phantom fills 2) the segmentation's mean confidence and its area share of
the frame; ``"dict"``: both. The features hold no ground truth.

## Rewards
``r = Σ_k r_k``, each in ``info["reward_<k>"]``:

* ``segmentation = w_segmentation · D`` — ``D`` the frame's segmentation quality: the mean Dice, over the target
  classes in the true class image or in the segmentation, of the segmentation against the truth (the simulator's
  label image mapped to the classes; a frame without either scores 0). Tissue the frame cannot show (uncoupled
  columns, shadow) is in the truth and not in a segmentation, so coupling and an unshadowed view raise it;
* ``coverage = w_coverage · n_new / n_ref`` — target voxels (1 mm, body frame) that this recorded frame segments
  correctly for the first time, per ``n_ref`` (one layer across the face, 1 cm deep, per voxel of advance);
* ``force = −w_force · min(((f − f_dz) / 2 N)², 1)`` — the force error against the [1, 5] N tolerance;
* ``action = −w_action · ‖a‖²/3``.

## Starting State
The probe on the trajectory's first pose, the reference pushed ``f_dz (1/K_cart + 1/k_tissue)`` into the skin (the
indentation the impedance spring and the tissue share at 3 N), settled for 3 control periods; the PI integral at 0.

## Episode End
Termination: force above ``force_abort`` (15 N, the paper's abort), contact lost for longer than
``contact_loss_s``, or a safety pause the force cannot leave within ``pause_timeout_s`` (5 s; ``"pause_timeout"``:
the paper's pause is momentary and names no way out). Truncation: the end of the last scan phase (the trajectory,
then the re-scans of the visual servo). The last step's ``info`` holds the episode's results (``final_*``): the
reconstruction's distance to the true surfaces (RMSE, mean, sd, all classes and per class), target coverage, force
RMSE / mean / sd / MRE, position tracking RMSE, execution time, frames re-queued, gap points and re-scan length;
:meth:`MuscleEnv.reconstruction_errors` gives every point's distance with its frame.

## Arguments
``subjects`` (a split, ids, or ``"arus_simple"`` / ``"arus_realistic"`` — alone or in a list with ids; the
phantoms' canonical names ``arus_forearm_simple`` / ``arus_forearm_realistic`` too), ``obs_mode``, ``action_mode``,
``visual_servoing`` (``"none" | "local" | "global" | "both"``), ``segmentation`` (``"label_noise" | "unet"``),
``scan_speed`` (m/s, 0.005; the paper's robot took 295 s for its phantom), ``transit_speed`` (m/s, 0.015),
``f_desired`` (N, 3), ``k_p`` (m/N, 2e-4), ``k_i`` (m/(N·s), 1e-3), ``max_tilt_step_deg`` (1), ``max_tilt_deg``
(15), ``max_depth_mm`` (4; also the PI law's clamp), weights ``w_segmentation, w_coverage, w_force, w_action``,
``render_mode``, ``force_abort``, ``contact_loss_s``, ``pause_timeout_s`` (s, 5), ``retract_speed`` (m/s, 0.005; the
pause's back-off), ``task_cache_size``.

Segmentation ``"label_noise"`` (the default, for training speed; :func:`label_noise_segmentation`): the true class
image where the frame is visible (coupled, not shadowed, echo above the noise floor), each class's region eroded
(unless that would take more than half of it: thin bone echoes stay) or dilated by one pixel or left as is
(probability 1/3 each per frame), classes under 4 pixels dropped, and the
confidence the 5 × 5 box-smoothed one-hot of the result. ``"unet"``: the shipped fast U-Net
(:func:`rus_gym.segmentation.load_segmenter`; shipped for ``forearm`` so far) once per step on one torch thread
(120 steps/s in one process on this 2-core machine, against 378 with the noise model, in the same run).

Speed (``python -m rus_gym.bench --only env.RusMuscle-v0``, image observations, noise model): about 515 steps per
CPU second of one process (330–520 steps/s wall on the shared 2-core machine, where RusCardiac-v0 measured 275–450
in the same runs). Per step: the ultrasound frame about a third, the Panda's 34 physics steps at 1020 Hz with the
compiled impedance law about a sixth, the noise model, its statistics and Eq. 3 one compiled pass each.

## Version History
* v0: initial release.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numba
import numpy as np
from numpy.typing import NDArray

from rus_gym.envs.base import RANDOM_BASELINE, ActionMode, Baseline, Metric, ObsMode, RewardBook, RusEnv, Signal
from rus_gym.envs.features import Feature, FeatureTable
from rus_gym.envs.render import Label, Trace, composite_frame
from rus_gym.envs.scan import PathFollower, ProbeCommand, place_probe
from rus_gym.envs.sensing import ProbeReading
from rus_gym.errors import check_choice

__all__ = ["FEATURES", "PHANTOM_SUBJECTS", "SEGMENTATIONS", "VISUAL_SERVOING", "MuscleEnv",
           "label_noise_labels", "label_noise_segmentation"]

VISUAL_SERVOING = ("none", "local", "global", "both")
"""Table I's four configurations."""
SEGMENTATIONS = ("label_noise", "unet")
PHANTOM_SUBJECTS: dict[str, str] = {
    "arus_simple": "arus_forearm_simple",
    "arus_realistic": "arus_forearm_realistic",
    "arus_forearm_simple": "arus_forearm_simple",
    "arus_forearm_realistic": "arus_forearm_realistic",
}
"""Names ``subjects=`` accepts for the ARUS phantoms → their :data:`rus_gym.anatomy.PHANTOMS` name."""
_SEG_TASK = {"arus_forearm_simple": "arus_simple", "arus_forearm_realistic": "arus_realistic"}
N_CLASS_SLOTS = 5
"""Foreground classes in the features (the forearm and the realistic phantom have 5, the simple phantom 2)."""
VOXEL = 0.001
"""Edge of the coverage and reconstruction grids' voxels (m)."""
PHASES = ("scan", "local", "global")
LATERAL_LIMIT = 0.012
"""Largest lateral shift of a global re-scan segment off the trajectory (m; our choice)."""


def _feature(name: str, lo: float, hi: float, fn: Any, doc: str, size: int = 1) -> Feature:
    return Feature(name, lo, hi, fn, doc, size=size)


FEATURES = FeatureTable([
    _feature("force", 0.0, 2.0, lambda e: e._reading.force / 10.0, "contact force along the beam / 10 N"),
    _feature("force_error", -2.0, 2.0, lambda e: (e._reading.force - e.f_desired) / 5.0, "(f − f_dz) / 5 N"),
    _feature("force_x", -10.0, 10.0, lambda e: e._reading.wrench[0] / 10.0, "F/T force x, N/10"),
    _feature("force_y", -10.0, 10.0, lambda e: e._reading.wrench[1] / 10.0, "F/T force y, N/10"),
    _feature("force_z", -10.0, 10.0, lambda e: e._reading.wrench[2] / 10.0, "F/T force z, N/10"),
    _feature("torque_x", -10.0, 10.0, lambda e: e._reading.wrench[3], "F/T torque x, N·m"),
    _feature("torque_y", -10.0, 10.0, lambda e: e._reading.wrench[4], "F/T torque y, N·m"),
    _feature("torque_z", -10.0, 10.0, lambda e: e._reading.wrench[5], "F/T torque z, N·m"),
    _feature("tilt_in", -1.0, 1.0, lambda e: e._cmd.tilt_in / e.max_tilt, "tilt about probe y / max_tilt"),
    _feature("tilt_out", -1.0, 1.0, lambda e: e._cmd.tilt_out / e.max_tilt, "tilt about probe x / max_tilt"),
    _feature("depth_offset", -2.0, 2.0, lambda e: e._cmd.depth / e.max_depth, "depth offset / max_depth"),
    _feature("progress", 0.0, 1.0, lambda e: e._follower.progress(), "fraction of the current phase's path"),
    _feature("phase", 0.0, 1.0, lambda e: PHASES.index(e._phase) / 2.0, "scan 0, local re-scan 0.5, global 1"),
    _feature("law_depth", -1.0, 1.0, lambda e: e._law_depth / e.max_depth,
             "the PI law's adjustment p_adj (Eq. 6) for this step, action units"),
    _feature("seg_confidence", 0.0, 1.0, lambda e: e._seg_conf,
             "per class, the mean top-class probability over its segmented pixels",
             size=N_CLASS_SLOTS),
    _feature("seg_area", 0.0, 1.0, lambda e: e._seg_area, "segmented area per class / frame area",
             size=N_CLASS_SLOTS),
])
"""The ``features`` observation, declared once."""
FEATURE_NAMES = FEATURES.names


def label_noise_segmentation(classes: NDArray[np.uint8], visible: NDArray[np.bool_], n_classes: int,
                             rng: np.random.Generator) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
    """The documented noise model standing in for a segmenter (module docstring, "Arguments"): the true class
    image ``classes`` where ``visible``; each class eroded (its pixels with a 4-neighbour of another class lost to
    the background, unless that would take more than half of it), dilated (the 4-neighbours of its pixels taken
    from the background or an eroded class) or kept, 1/3 each per frame; classes left with under 4 pixels
    dropped. Returns ``(labels uint8 (H, W), prob float32 (C, H, W))``, the probabilities the 5 × 5 box-smoothed
    one-hot of the labels (the image's edge reflected)."""
    import cv2

    out = label_noise_labels(classes, visible, n_classes, rng)
    onehot = np.eye(n_classes, dtype=np.float32)[out]
    prob = cv2.blur(onehot, (5, 5)).reshape(*out.shape, n_classes)
    return out, np.ascontiguousarray(prob.transpose(2, 0, 1))


def label_noise_labels(classes: NDArray[np.uint8], visible: NDArray[np.bool_], n_classes: int,
                       rng: np.random.Generator) -> NDArray[np.uint8]:
    """The labels of :func:`label_noise_segmentation` alone (one compiled pass; the same draws of ``rng``)."""
    draw = rng.integers(0, 3, n_classes)
    draw[0] = 0
    return _label_noise(np.ascontiguousarray(classes, dtype=np.uint8), np.ascontiguousarray(visible, dtype=np.bool_),
                        draw.astype(np.int64))


@numba.njit(cache=True)
def _label_noise(classes: NDArray[np.uint8], visible: NDArray[np.bool_], draw: NDArray[np.int64]) -> NDArray[np.uint8]:
    """:func:`label_noise_labels` for the per-class draws ``draw`` (0 keep, 1 erode, 2 dilate); neighbours beyond
    the image's edge are the edge pixel itself."""
    H, W = classes.shape
    C = draw.shape[0]
    pred = np.empty((H, W), np.uint8)
    for r in range(H):
        for c in range(W):
            pred[r, c] = classes[r, c] if visible[r, c] else 0
    erode = draw == 1
    dilate = draw == 2
    out = pred.copy()
    if erode.any():
        before = np.zeros(C, np.int64)
        after = np.zeros(C, np.int64)
        for r in range(H):
            for c in range(W):
                k = pred[r, c]
                before[k] += 1
                if erode[k] and (pred[max(r - 1, 0), c] != k or pred[min(r + 1, H - 1), c] != k
                                 or pred[r, max(c - 1, 0)] != k or pred[r, min(c + 1, W - 1)] != k):
                    out[r, c] = 0
                after[out[r, c]] += 1
        keep = erode & (2 * after < before)
        if keep.any():
            erode = erode & ~keep
            for r in range(H):
                for c in range(W):
                    if keep[pred[r, c]]:
                        out[r, c] = pred[r, c]
    if dilate.any():
        for r in range(H):
            for c in range(W):
                o = out[r, c]
                if o != 0 and not erode[o]:
                    continue
                for nb in (pred[max(r - 1, 0), c], pred[min(r + 1, H - 1), c], pred[r, max(c - 1, 0)],
                           pred[r, min(c + 1, W - 1)]):
                    if dilate[nb] and nb != o:
                        out[r, c] = nb
                        break
    counts = np.zeros(C, np.int64)
    for r in range(H):
        for c in range(W):
            counts[out[r, c]] += 1
    small = (counts < 4) & (counts > 0)
    small[0] = False
    if small.any():
        for r in range(H):
            for c in range(W):
                if small[out[r, c]]:
                    out[r, c] = 0
    return out


@numba.njit(cache=True)
def _reflect101(i: int, n: int) -> int:
    if i < 0:
        return -i
    if i >= n:
        return 2 * n - 2 - i
    return i


@numba.njit(cache=True)
def _frame_stats(lab: NDArray[np.uint8], truth: NDArray[np.uint8], C: int
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Per class: pixel count, the sum over its pixels of the top probability of the 5 × 5 box-smoothed one-hot
    (:func:`label_noise_segmentation`'s probabilities, edge reflected as cv2's default), and the C × C confusion
    counts (segmented × true class) — one pass over the frame."""
    H, W = lab.shape
    counts = np.zeros(C, np.int64)
    sums = np.zeros(C, np.int64)
    confusion = np.zeros((C, C), np.int64)
    # per class k: 5-wide row counts hs[k], then 5-row sums of those, the top over k — loops along the row
    # (contiguous, vectorised), the reflected edge columns and rows by index
    hs = np.empty((C, H, W), np.int16)
    for k in range(C):
        for r in range(H):
            row = lab[r]
            h = hs[k, r]
            for c in range(2, W - 2):
                h[c] = ((row[c - 2] == k) + (row[c - 1] == k) + (row[c] == k) + (row[c + 1] == k)
                        + (row[c + 2] == k))
            for c in range(W):
                if 2 <= c < W - 2:
                    continue
                t = 0
                for dc in range(-2, 3):
                    t += row[_reflect101(c + dc, W)] == k
                h[c] = t
    top = np.zeros(W, np.int16)
    for r in range(H):
        r0, r1, r3, r4 = _reflect101(r - 2, H), _reflect101(r - 1, H), _reflect101(r + 1, H), _reflect101(r + 2, H)
        top[:] = 0
        for k in range(C):
            a0, a1, a2, a3, a4 = hs[k, r0], hs[k, r1], hs[k, r], hs[k, r3], hs[k, r4]
            for c in range(W):
                v = a0[c] + a1[c] + a2[c] + a3[c] + a4[c]
                top[c] = max(top[c], v)
        for c in range(W):
            k = lab[r, c]
            counts[k] += 1
            sums[k] += top[c]
            confusion[k, truth[r, c]] += 1
    return counts.astype(np.float64), sums / 25.0, confusion


@numba.njit(cache=True)
def _frame_voxels(lab: NDArray[np.uint8], truth: NDArray[np.uint8], invalid: NDArray[np.bool_], T: NDArray[np.float64],
                  px: float, origin: NDArray[np.float64], shape: NDArray[np.int64], target_class: NDArray[np.uint8],
                  filled: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.uint8], NDArray[np.int64],
                                                      NDArray[np.uint8], int]:
    """Eq. 3 for one recorded frame in one pass over its segmented pixels (row-major): each pixel ``(r, c)`` at
    ``T·(c·px, r·px, 0)`` (``T`` the body pose of the image frame) and its 1 mm voxel. Returns the outline pixels'
    points and classes (:func:`rus_gym.pipeline.muscle_metrics.class_outlines` with ``invalid``), the flat voxel
    and class of every pixel inside the grid, and the number of target voxels segmented correctly for the first
    time (set in ``filled``)."""
    H, W = lab.shape
    n = 0
    for r in range(H):
        for c in range(W):
            if lab[r, c] > 0:
                n += 1
    pts = np.empty((n, 3))
    cls_pts = np.empty(n, np.uint8)
    flat = np.empty(n, np.int64)
    cls_ok = np.empty(n, np.uint8)
    n_pts = 0
    n_ok = 0
    n_new = 0
    sx, sy, sz = shape[0], shape[1], shape[2]
    for r in range(H):
        for c in range(W):
            k = lab[r, c]
            if k == 0:
                continue
            u, v = c * px, r * px
            p0 = (T[0, 0] * u + T[0, 1] * v) + T[0, 3]
            p1 = (T[1, 0] * u + T[1, 1] * v) + T[1, 3]
            p2 = (T[2, 0] * u + T[2, 1] * v) + T[2, 3]
            i0 = np.int64(np.floor((p0 - origin[0]) / VOXEL + 0.5))
            i1 = np.int64(np.floor((p1 - origin[1]) / VOXEL + 0.5))
            i2 = np.int64(np.floor((p2 - origin[2]) / VOXEL + 0.5))
            if 0 <= i0 < sx and 0 <= i1 < sy and 0 <= i2 < sz:
                f = (i0 * sy + i1) * sz + i2
                flat[n_ok] = f
                cls_ok[n_ok] = k
                n_ok += 1
                if truth[r, c] == k and target_class[f] == k and not filled[f]:
                    filled[f] = True
                    n_new += 1
            ru, rd, cl, cr = max(r - 1, 0), min(r + 1, H - 1), max(c - 1, 0), min(c + 1, W - 1)
            if lab[ru, c] == k and lab[rd, c] == k and lab[r, cl] == k and lab[r, cr] == k:
                continue
            if (invalid[r, c] or (r > 0 and invalid[r - 1, c]) or (r < H - 1 and invalid[r + 1, c])
                    or (c > 0 and invalid[r, c - 1]) or (c < W - 1 and invalid[r, c + 1])):
                continue
            pts[n_pts, 0], pts[n_pts, 1], pts[n_pts, 2] = p0, p1, p2
            cls_pts[n_pts] = k
            n_pts += 1
    return pts[:n_pts], cls_pts[:n_pts], flat[:n_ok], cls_ok[:n_ok], n_new


@dataclass
class MuscleTask:
    """Built once per subject: scene, simulator, the trajectory, the classes, the grids and the true surfaces."""

    subject_id: int
    seg_task: str
    classes: tuple[str, ...]
    class_lut: NDArray[np.uint8]
    scene: Any
    sim: Any
    path: NDArray[np.float64]
    path_body: NDArray[np.float64]
    cum: NDArray[np.float64]
    x_axis_body: NDArray[np.float64]
    grid_origin: NDArray[np.float64]
    grid_shape: tuple[int, int, int]
    target_class: NDArray[np.uint8]
    """Flat 1 mm grid of the true class at each voxel (0: none)."""
    surface_trees: list[Any]
    """Per foreground class, a cKDTree of its true surface points (body frame), or None if absent."""
    T_probe_image: NDArray[np.float64]
    pixel: float
    invalid_fov: NDArray[np.bool_]
    col_line: NDArray[np.int64]
    segmenter: Any = None


_SEGMENTERS: dict[str, Any] = {}


class MuscleEnv(RusEnv):
    """RusMuscle-v0; see the module docstring."""

    signals: ClassVar[tuple[Signal, ...]] = (
        Signal("image_quality", "", "higher", "the frame's segmentation quality: mean Dice against the truth"),
        Signal("coverage", "", "higher", "share of the target voxels segmented correctly so far"),
        Signal("force", "N", None, "contact force along the beam"),
        Signal("force_error", "N", None, "force − f_dz"),
        Signal("force_in_tolerance", "", "higher", "1 when the force is in [1, 5] N"),
        Signal("position_error", "m", "lower", "distance of the probe face centre from the planned pose"),
        Signal("tilt_in", "rad", None, "tilt about probe y"),
        Signal("tilt_out", "rad", None, "tilt about probe x"),
        Signal("depth_offset", "m", None, "depth offset along the beam"),
        Signal("progress", "", None, "fraction of the current phase's path"),
        Signal("phase", "", None, "0 trajectory, 1 local re-scan, 2 global re-scan"),
        Signal("recording", "", None, "1 when the frame is recorded (not a transit between re-scan segments)"),
        Signal("requeued", "", None, "frames re-queued by the local servo so far"),
        Signal("safety_pause", "", "lower", "1 while the 6 N safety pause holds the scan"),
        Signal("in_contact", "", None, "probe in contact with the skin"),
    )
    key_metrics: ClassVar[tuple[Metric, ...]] = (
        Metric("mean_final_reconstruction_rmse", "reconstruction RMSE", "m", "lower",
               "distance of the reconstructed class surfaces to the true ones (ARUS Fig. 13: 1.22 mm)"),
        Metric("mean_final_coverage", "target coverage", "", "higher", "share of the target voxels reconstructed"),
        Metric("force_rmse", "force RMSE", "N", "lower", "against f_dz = 3 N (Fig. 12: 0.36 N)"),
        Metric("mean_final_position_rmse", "position RMSE", "m", "lower", "tracking (Fig. 11: 5.67 mm)"),
        Metric("mean_final_execution_time", "execution time", "s", "lower", "Table I: 295 s without VS"),
    )
    baselines: ClassVar[tuple[Baseline, ...]] = (
        Baseline("hybrid_pi", "the PI hybrid force law, no visual servoing (Table I, row 1)", ("law_depth",),
                 env_kwargs={"visual_servoing": "none"}),
        Baseline("hybrid_pi_local_vs", "the PI law with local visual servoing (Table I, row 2)", ("law_depth",),
                 env_kwargs={"visual_servoing": "local"}),
        Baseline("hybrid_pi_global_vs", "the PI law with global visual servoing (Table I, row 3)", ("law_depth",),
                 env_kwargs={"visual_servoing": "global"}),
        Baseline("hybrid_pi_both", "the PI law with local and global visual servoing (Table I, row 4)",
                 ("law_depth",), env_kwargs={"visual_servoing": "both"}),
        RANDOM_BASELINE,
    )
    law_components: ClassVar[Mapping[str, int]] = {"law_depth": 2}
    features: ClassVar[FeatureTable] = FEATURES

    def __init__(
        self,
        *,
        subjects: str | int | Sequence[int | str] = "train",
        obs_mode: str | ObsMode = ObsMode.DICT,
        action_mode: str | ActionMode = ActionMode.RESIDUAL,
        visual_servoing: str = "none",
        segmentation: str = "label_noise",
        scan_speed: float = 0.005,
        transit_speed: float = 0.015,
        f_desired: float = 3.0,
        k_p: float = 2e-4,
        k_i: float = 1e-3,
        max_tilt_step_deg: float = 1.0,
        max_tilt_deg: float = 15.0,
        max_depth_mm: float = 4.0,
        w_segmentation: float = 1.0,
        w_coverage: float = 1.0,
        w_force: float = 0.25,
        w_action: float = 0.01,
        render_mode: str | None = None,
        force_abort: float = 15.0,
        contact_loss_s: float = 0.5,
        pause_timeout_s: float = 5.0,
        retract_speed: float = 0.005,
        task_cache_size: int = 8,
    ):
        super().__init__(subjects=_canonical_subjects(subjects), obs_mode=obs_mode, action_mode=action_mode,
                         render_mode=render_mode, force_abort=force_abort, contact_loss_s=contact_loss_s,
                         task_cache_size=task_cache_size)
        from rus_gym.anatomy import PHANTOM_IDS

        arus = {PHANTOM_IDS[n] for n in _SEG_TASK}
        for sid in self.subject_ids:
            if sid < 0 and sid not in arus:
                name = {v: k for k, v in PHANTOM_IDS.items()}.get(sid, sid)
                raise ValueError(f"subjects: phantom {name!r} is not an ARUS phantom; allowed: subject ids, splits, "
                                 f"{sorted(PHANTOM_SUBJECTS)}")
        self.visual_servoing = check_choice("visual_servoing", visual_servoing, VISUAL_SERVOING)
        self.segmentation = check_choice("segmentation", segmentation, SEGMENTATIONS)
        self._positive(scan_speed=scan_speed, transit_speed=transit_speed, f_desired=f_desired,
                       pause_timeout_s=pause_timeout_s, retract_speed=retract_speed)
        self.pause_timeout_s, self.retract_speed = float(pause_timeout_s), float(retract_speed)
        for name, v in (("k_p", k_p), ("k_i", k_i)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name}={v!r}; allowed: a finite gain >= 0")
        self.w = self._weights(w_segmentation=w_segmentation, w_coverage=w_coverage, w_force=w_force,
                               w_action=w_action)
        self.scan_speed, self.transit_speed = float(scan_speed), float(transit_speed)
        self.f_desired, self.k_p, self.k_i = float(f_desired), float(k_p), float(k_i)
        self._setup_probe_scan(max_tilt_step_deg, max_tilt_deg, max_depth_mm, FEATURES.space())

    # ------------------------------------------------------------------------------------------------------
    def _build_task(self, subject_id: int) -> MuscleTask:
        from scipy.spatial import cKDTree

        from rus_gym.anatomy import PHANTOM_IDS, make_subject, phantom
        from rus_gym.anatomy.imported import subject_seed
        from rus_gym.envs.plans.arus import cached_trajectory
        from rus_gym.pipeline.muscle_metrics import label_surface_points
        from rus_gym.segmentation.data import get_task
        from rus_gym.ultrasound import Simulator, linear_probe
        from rus_gym.world import build_scene

        if subject_id < 0:
            name = {v: k for k, v in PHANTOM_IDS.items()}[subject_id]
            subject = phantom(name)  # (make_subject(id) would give the same, cached)
            window, seg_task = "phantom", _SEG_TASK[name]
        else:
            subject = make_subject(subject_id)
            window, seg_task = "forearm", "forearm"
        task = get_task(seg_task)
        scene = build_scene(subject.heightmap, robot="panda", probe="linear", camera="eye_in_hand",
                            keypoints=subject.keypoints, respiration_amplitude=0.0)
        path = cached_trajectory(subject_id, scene)
        probe = linear_probe(out_size=128)
        vol = subject.windows[window]
        sim = Simulator(subject.volumes_for(window), probe, seed=subject_seed(subject_id))
        Tbw = scene.T_body_world
        pb = path[:, :3, 3] @ Tbw[:3, :3].T + Tbw[:3, 3]
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path[:, :3, 3], axis=0), axis=1))])
        x_axis = Tbw[:3, :3] @ path[:, :3, 0].mean(axis=0)
        x_axis[2] = 0.0
        x_axis /= np.linalg.norm(x_axis)
        lut = task.lut
        # the 1 mm coverage grid (body frame) around the path, down to the probe's depth (+ lateral re-scans)
        half = probe.width / 2 + LATERAL_LIMIT + 0.005
        lo = pb.min(axis=0) - np.array([half, half, probe.depth])
        hi = pb.max(axis=0) + np.array([half, half, 0.005])
        shape = tuple(int(np.ceil((h - l) / VOXEL)) + 1 for l, h in zip(lo, hi))
        ax = [lo[d] + VOXEL * np.arange(shape[d]) for d in range(3)]
        centres = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)
        target_class = lut[vol.sample(centres)]
        # true class surfaces from the fine volume, inside the same box
        i0 = np.clip(np.floor((lo - vol.origin) / vol.spacing).astype(int), 0, np.array(vol.shape) - 1)
        i1 = np.clip(np.ceil((hi - vol.origin) / vol.spacing).astype(int) + 1, 1, np.array(vol.shape))
        sub = lut[vol.labels[i0[0]:i1[0], i0[1]:i1[1], i0[2]:i1[2]]]
        org = vol.origin + i0 * vol.spacing
        trees: list[Any] = []
        for c in range(1, task.n_classes):
            pts = label_surface_points(sub == c, org, vol.spacing)
            trees.append(cKDTree(pts) if len(pts) else None)
        x0, z0, px = probe.image_extent()
        T_pi = np.eye(4)
        T_pi[:3, :3] = np.stack([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]], axis=1)
        T_pi[:3, 3] = [x0 + 0.5 * px, 0.0, z0 + 0.5 * px]
        # which scanline images each pixel column (−1: outside the field of view), for the coupling mask
        cols = np.arange(probe.out_size, dtype=np.float64)
        xs, _ = probe.pixel_to_probe(np.zeros_like(cols), cols)
        line, _ = probe.beam_coordinates(xs, np.full_like(xs, probe.depth / 2))
        col_line = np.where(line >= 0, np.rint(line), -1).astype(np.int64)
        segmenter = None
        if self.segmentation == "unet":
            from rus_gym.segmentation import load_segmenter

            if seg_task not in _SEGMENTERS:
                _SEGMENTERS[seg_task] = load_segmenter(seg_task, "fast")
            segmenter = _SEGMENTERS[seg_task]
        return MuscleTask(subject_id, seg_task, task.classes, lut, scene, sim, path, pb, cum, x_axis, lo,
                          shape, target_class, trees, T_pi, px, ~probe.fov_mask(), col_line,  # type: ignore[arg-type]
                          segmenter)

    def _reset_task(self, options: dict[str, Any]) -> dict[str, Any]:
        from rus_gym.control.hybrid_force import PIForceController
        from rus_gym.control.safety import PAUSE_FORCE_N, SafetyMonitor
        from rus_gym.control.visual_servoing import LocalVisualServo

        task: MuscleTask = self.task
        task.sim.rng = np.random.default_rng(int(self.np_random.integers(2**63 - 1)))
        self._seg_rng = np.random.default_rng(int(self.np_random.integers(2**63 - 1)))
        self._n_classes = len(task.classes)
        self._pi = PIForceController(self.f_desired, self.k_p, self.k_i, max_offset=self.max_depth)
        self._safety = SafetyMonitor(abort_force=max(self.termination.force_abort, 1.01 * PAUSE_FORCE_N),
                                     max_pause_s=self.pause_timeout_s)
        self._local = (LocalVisualServo(self._n_classes, task.pixel)
                       if self.visual_servoing in ("local", "both") else None)
        self._cmd = ProbeCommand(self.max_tilt_step, self.max_tilt, self.max_depth)
        k_cart = float(task.scene._impedance.K[0, 0]) if task.scene._impedance is not None else np.inf
        self._d0 = self.f_desired * (1.0 / k_cart + 1.0 / task.scene.tissue_stiffness)
        self._law_depth = 0.0
        self._start_phase("scan", [task.path], [np.ones(len(task.path), bool)], task.cum)
        self._n_target = max(int(np.count_nonzero(task.target_class)), 1)
        self._filled = np.zeros(task.target_class.shape, bool)
        self._n_filled = 0
        self._frame_index = 0
        self._frame_s: dict[int, float] = {}
        self._pending: dict[int, tuple[NDArray[Any], ...]] = {}
        self._surface_points: list[tuple[NDArray[np.float64], NDArray[np.uint8], int]] = []  # pts, class, frame
        self._occupied = np.zeros((self._n_classes - 1, int(np.prod(task.grid_shape))), bool)
        self._forces: list[float] = []
        self._pos_err: list[float] = []
        self._heat: list[tuple[NDArray[np.float64], NDArray[np.float64], float]] = []
        self._history: list[tuple[float, float]] = []
        self._n_requeued = 0
        self._n_gap_points = 0
        self._rescan_length = 0.0
        self._steps = 0
        self._pause = False
        self._new = 0
        place_probe(task.scene, self._cmd.pose(self._follower.pose(), self._d0))
        self._sense(record=True)
        return self._info()

    # --- phases of the scan ------------------------------------------------------------------------------
    def _start_phase(self, phase: str, pieces: list[NDArray[np.float64]], records: list[NDArray[np.bool_]],
                     s_main: NDArray[np.float64] | None = None) -> None:
        """Begin a scan phase over the concatenated ``pieces`` (N_k×4×4) with their per-pose record flags;
        ``s_main``: each pose's arc length on the main trajectory (re-queued frames are located by it)."""
        path = np.concatenate(pieces)
        self._phase = phase
        self._record = np.concatenate(records)
        self._s_main = s_main if s_main is not None else np.full(len(path), np.nan)
        self._follower = PathFollower([path], self.scan_speed, self.dt)
        self._follower.begin([0])

    def _pose_index(self) -> int:
        f = self._follower
        return min(int(np.searchsorted(f.cum, f.s, side="right")) - 1, len(f.cum) - 1)

    def _next_phase(self) -> bool:
        """After a phase: start the next one of the visual servo (True), or report the scan done (False)."""
        vs = self.visual_servoing
        if self._phase == "scan" and self._local is not None:
            self._judged(self._local.flush())
            if self._local_rescan():
                return True
        if self._phase in ("scan", "local") and vs in ("global", "both"):
            if self._local is not None:
                self._judged(self._local.flush())
            if self._global_rescan():
                return True
        return False

    def _local_rescan(self) -> bool:
        from rus_gym.control.visual_servoing import rescan_intervals

        task: MuscleTask = self.task
        assert self._local is not None
        s = np.array([self._frame_s[i] for i in self._local.queue if i in self._frame_s and
                      np.isfinite(self._frame_s[i])])
        iv = rescan_intervals(s, length=float(task.cum[-1]))
        if len(iv) == 0:
            return False
        # back along the trajectory from its end to the first interval, recording inside the intervals
        i_lo = int(np.searchsorted(task.cum, iv[0, 0]))
        idx = np.arange(len(task.path) - 1, max(i_lo, 0) - 1, -1)
        if len(idx) < 2:
            return False
        s_idx = task.cum[idx]
        rec = np.zeros(len(idx), bool)
        for a, b in iv:
            rec |= (s_idx >= a) & (s_idx <= b)
        self._rescan_length += float(task.cum[-1] - task.cum[idx[-1]])
        self._start_phase("local", [task.path[idx]], [rec], s_idx)
        return True

    def _global_rescan(self) -> bool:
        from rus_gym.control.visual_servoing import gap_targets, project_to_surface, reconstruction_gaps
        from rus_gym.envs.plans.arus import surface_poses

        task: MuscleTask = self.task
        sc = task.scene
        gaps = []
        for c in range(self._n_classes - 1):
            occ = np.flatnonzero(self._occupied[c])
            if occ.size < 20:
                continue
            pts = np.stack(np.unravel_index(occ, task.grid_shape), axis=1) * VOXEL + task.grid_origin
            gaps.append(reconstruction_gaps(pts, voxel=VOXEL))
        g = np.concatenate(gaps) if gaps else np.zeros((0, 3))
        self._n_gap_points = len(g)
        surf, _ = project_to_surface(g, sc.skin_surface)
        targets = gap_targets(surf, task.path_body, lateral_limit=LATERAL_LIMIT)
        if len(targets) == 0:
            return False
        # visit the targets from the probe's current place along the trajectory, nearest end first
        here = sc.T_body_world @ sc.T_world_probe()
        cur = here[:2, 3]
        s_now = float(task.cum[np.argmin(np.linalg.norm(task.path_body[:, :2] - cur, axis=1))])
        backwards = s_now > 0.5 * task.cum[-1]
        order = np.argsort(-targets[:, 1]) if backwards else np.argsort(targets[:, 0])

        def on_line(s: float, lateral: float) -> NDArray[np.float64]:
            """The body x, y at arc length ``s`` shifted ``lateral`` to the left of the direction of travel."""
            i = int(np.clip(np.searchsorted(task.cum, s), 0, len(task.cum) - 2))
            t = task.path_body[i + 1, :2] - task.path_body[i, :2]
            t = t / max(float(np.linalg.norm(t)), 1e-12)
            return task.path_body[i, :2] + lateral * np.array([-t[1], t[0]])

        pieces, records = [], []
        for k in order:
            s0, s1, lat = targets[k]
            if backwards:
                s0, s1 = s1, s0
            a, b = on_line(s0, lat), on_line(s1, lat)
            for xy, rec in ((np.stack([cur, a]), False), (np.stack([a, b]), True)):
                if np.linalg.norm(xy[1] - xy[0]) < 2e-3:
                    continue
                P = surface_poses(sc.skin_surface, xy, task.x_axis_body, sc.T_world_body)
                pieces.append(P)
                records.append(np.full(len(P), rec))
                self._rescan_length += float(np.linalg.norm(xy[1] - xy[0]))
            cur = b
        if not pieces:
            return False
        self._start_phase("global", pieces, records)
        return True

    # --- sensing, segmentation, reconstruction ---------------------------------------------------------
    def _segment(self, frame: Any) -> tuple[NDArray[np.uint8], NDArray[np.float32] | None, NDArray[np.uint8]]:
        """(segmentation, probabilities, truth) of a frame, as class-index images; the noise model's probabilities
        are not formed (:func:`_frame_stats` takes their top value from the labels), None."""
        task: MuscleTask = self.task
        truth = np.take(task.class_lut, frame.labels)  # (np.take: 5× the fancy index on uint8 labels)
        if task.segmenter is None:
            return label_noise_labels(truth, frame.visible, self._n_classes, self._seg_rng), None, truth
        import torch

        # one intra-op thread, as the step's BLAS (an env step is one core's work; more threads only contend)
        n = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            lab64, prob = task.segmenter.predict(frame.bmode)
        finally:
            torch.set_num_threads(n)
        return lab64.astype(np.uint8), prob, truth

    def _sense(self, record: bool) -> None:
        task: MuscleTask = self.task
        sc = task.scene
        self._reading = reading = ProbeReading.read(sc, task.sim.probe.n_lines)
        T_body_probe = sc.T_body_world @ sc.T_world_probe()
        self._frame = fr = task.sim.render(T_body_probe, reading.coupling, force=reading.force, t=sc.time)
        lab, prob, truth = self._segment(fr)
        C = self._n_classes
        counts: NDArray[np.float64]
        sums: NDArray[np.float64]
        conf_m: NDArray[np.int64]
        if prob is None:
            counts, sums, conf_m = _frame_stats(lab, truth, C)
        else:
            flat_lab = lab.ravel()
            counts = np.bincount(flat_lab, minlength=C)[:C].astype(np.float64)
            # confidence: the top class probability, averaged over the pixels segmented as each class
            sums = np.bincount(flat_lab, weights=prob.reshape(C, -1).max(axis=0), minlength=C)[:C].astype(np.float64)
            conf_m = np.bincount(flat_lab.astype(np.int64) * C + truth.ravel(),
                                 minlength=C * C)[: C * C].reshape(C, C).astype(np.int64)
        conf = np.zeros(N_CLASS_SLOTS)
        area = np.zeros(N_CLASS_SLOTS)
        on = counts[1:] > 0
        conf[: C - 1] = np.where(on, sums[1:] / np.maximum(counts[1:], 1.0), 0.0)
        area[: C - 1] = counts[1:] / lab.size
        self._seg_conf, self._seg_area = conf, area
        mean_conf = float(conf[: C - 1][on].mean()) if on.any() else 0.0
        # Dice per class from one confusion count (rus_gym.pipeline.muscle_metrics.dice_per_class)
        denom = conf_m.sum(axis=1)[1:] + conf_m.sum(axis=0)[1:]
        present = denom > 0
        self._dice = float(np.mean(2.0 * np.diag(conf_m)[1:][present] / denom[present])) if present.any() else 0.0
        self._new = 0
        self._recording = record
        if record:
            self._reconstruct(lab, truth, T_body_probe, reading.force, mean_conf)
        if self._pause:  # the safety pause backs off at retract_speed, past the law's clamp if it must
            self._law_depth -= self.retract_speed * self.dt
            self._pi.hold(self._law_depth)
        else:
            self._law_depth = self._pi.step(reading.force, self.dt, reading.in_contact)

    def _reconstruct(self, lab: NDArray[np.uint8], truth: NDArray[np.uint8], T_body_probe: NDArray[np.float64],
                     force: float, confidence: float) -> None:
        """A recorded frame: the target voxels it segments correctly for the first time (coverage), and Eq. 3 for
        its class outlines (surface points) and regions (occupancy), kept until the local servo accepts the frame
        (at once without it)."""
        task: MuscleTask = self.task
        k = self._frame_index
        self._frame_index += 1
        self._frame_s[k] = float(self._s_main[self._pose_index()])
        T = T_body_probe @ task.T_probe_image
        invalid = task.invalid_fov | (self._frame.coupling[np.maximum(task.col_line, 0)] < 0.5)[None, :]
        pts, cls_pts, flat, cls_ok, n_new = _frame_voxels(lab, truth, invalid, T, task.pixel, task.grid_origin,
                                                          np.array(task.grid_shape, np.int64), task.target_class,
                                                          self._filled)
        self._n_filled += n_new
        self._new = n_new
        self._pending[k] = (pts, cls_pts, flat, cls_ok)
        if self._local is None:
            self._accept(k)
            return
        requeue = self._phase == "scan" and np.isfinite(self._frame_s[k])
        self._judged(self._local.push(k, lab, force, confidence, requeue=requeue))

    def _judged(self, check: Any) -> None:
        if check is None:
            return
        if check.accepted:
            self._accept(check.index)
        else:
            self._pending.pop(check.index, None)
            if self._local is not None:
                self._n_requeued = len(self._local.queue)

    def _accept(self, k: int) -> None:
        item = self._pending.pop(k, None)
        if item is None:
            return
        pts, cls, flat, cls_occ = item
        if len(pts):
            self._surface_points.append((pts, cls, k))
        self._occupied[cls_occ.astype(np.int64) - 1, flat] = True

    def _class_points(self) -> list[NDArray[np.float64]]:
        """The accepted frames' outline points (body frame) per foreground class."""
        pts, cls, _ = self._stacked_points()
        return [pts[cls == c + 1] for c in range(self._n_classes - 1)]

    def _stacked_points(self) -> tuple[NDArray[np.float64], NDArray[np.uint8], NDArray[np.int64]]:
        """The accepted frames' outline points (body frame), their classes and their frames' indices, stacked."""
        if not self._surface_points:
            return np.zeros((0, 3)), np.zeros(0, np.uint8), np.zeros(0, np.int64)
        return (np.concatenate([p for p, _, _ in self._surface_points]),
                np.concatenate([c for _, c, _ in self._surface_points]),
                np.concatenate([np.full(len(p), k, np.int64) for p, _, k in self._surface_points]))

    def _coverage_fraction(self) -> float:
        return float(self._n_filled / self._n_target)

    # --- the step --------------------------------------------------------------------------------------
    def _step_task(self, action: NDArray[np.float64], book: RewardBook) -> dict[str, Any]:
        from rus_gym.control.safety import SafetyState

        task: MuscleTask = self.task
        residual = self.action_mode is ActionMode.RESIDUAL
        self._cmd.apply(action, 0.0, -self._law_depth, residual)
        path_end = False
        if not self._pause:
            i = self._pose_index()
            self._follower.speed = self.scan_speed if self._record[i] else self.transit_speed
            self._follower.advance()
            if self._follower.path_done() and not self._next_phase():
                path_end = True
        T_plan = self._follower.pose()
        p_plan = T_plan[:3, 3].copy()
        sc = task.scene
        self._loop.run(sc, self._cmd.pose(T_plan, self._d0))  # the impedance set-point for the period
        self._steps += 1
        record = bool(self._record[self._pose_index()])
        self._sense(record=record)
        state = self._safety.update(self._reading.force, self.dt)
        self._pause = state is SafetyState.PAUSE
        f = self._reading.force
        e = f - self.f_desired
        self._forces.append(f)
        pe = float(np.linalg.norm(sc.T_world_probe()[:3, 3] - p_plan))
        self._pos_err.append(pe)
        if record:
            Tb = sc.T_body_world @ sc.T_world_probe()
            self._heat.append((Tb[:3, 3].copy(), Tb[:3, 0].copy(), f))
        n_ref = max(self.scan_speed * self.dt / VOXEL, 1.0) * task.sim.probe.width / VOXEL * 10.0
        w = self.w
        book.add("segmentation", w["segmentation"] * self._dice)
        book.add("coverage", w["coverage"] * self._new / n_ref)
        book.add("force", -w["force"] * min((e / 2.0) ** 2, 1.0))
        book.add("action", -w["action"] * float(action @ action) / 3.0)
        self._history.append((f, self._dice))
        info = self._info()
        info["path_end"] = path_end
        if state is SafetyState.ABORT and self._safety.abort_reason == "pause_timeout":
            info["abort_reason"] = "pause_timeout"
        return info

    def _info(self) -> dict[str, Any]:
        from rus_gym.control.visual_servoing import VS_FORCE_TOLERANCE

        f = self._reading.force
        lo, hi = VS_FORCE_TOLERANCE
        return {
            "image_quality": self._dice,
            "coverage": self._coverage_fraction(),
            "force": f,
            "force_error": f - self.f_desired,
            "force_in_tolerance": float(lo <= f <= hi),
            "position_error": self._pos_err[-1] if self._pos_err else 0.0,
            "tilt_in": self._cmd.tilt_in,
            "tilt_out": self._cmd.tilt_out,
            "depth_offset": self._cmd.depth,
            "progress": self._follower.progress(),
            "phase": float(PHASES.index(self._phase)),
            "recording": float(self._recording),
            "requeued": float(self._n_requeued),
            "safety_pause": float(self._pause),
            "in_contact": self._reading.in_contact,
            "probe_position": self.task.scene.T_world_probe()[:3, 3].copy(),
        }

    def _end_info(self) -> dict[str, Any]:
        from rus_gym.pipeline.muscle_metrics import force_stats

        task: MuscleTask = self.task
        if self._local is not None:
            self._judged(self._local.flush())
        out: dict[str, Any] = {"final_coverage": self._coverage_fraction()}
        err = self.reconstruction_errors()
        scored = np.isfinite(err["distance"])
        for c, name in enumerate(task.classes[1:]):
            dc = err["distance"][err["class"] == c + 1]
            out[f"final_reconstruction_rmse_{name}"] = (float(np.sqrt(np.mean(np.square(dc))))
                                                       if len(dc) and task.surface_trees[c] is not None
                                                       else float("nan"))
        if scored.any():
            d = err["distance"][scored]
            out["final_reconstruction_rmse"] = float(np.sqrt(np.mean(d**2)))
            out["final_reconstruction_mean"] = float(d.mean())
            out["final_reconstruction_sd"] = float(d.std())
            out["final_reconstruction_points"] = float(len(d))
        else:
            out.update({"final_reconstruction_rmse": float("nan"), "final_reconstruction_mean": float("nan"),
                        "final_reconstruction_sd": float("nan"), "final_reconstruction_points": 0.0})
        fs = force_stats(self._forces, self.f_desired)
        out.update({f"final_force_{k}": v for k, v in fs.items()})
        out["final_position_rmse"] = float(np.sqrt(np.mean(np.square(self._pos_err)))) if self._pos_err else 0.0
        out["final_execution_time"] = self._steps * self.dt
        out["final_requeued"] = float(self._n_requeued)
        out["final_gap_points"] = float(self._n_gap_points)
        out["final_rescan_length"] = self._rescan_length
        return out

    def _observe(self) -> Any:
        return self._compose_observation(self._frame.bmode, lambda: FEATURES.vector(self))

    # --- results -----------------------------------------------------------------------------------------
    def reconstruction(self) -> dict[str, NDArray[np.float64]]:
        """The accepted frames' class surface points so far (body frame, M×3 per class name)."""
        if self.task is None:
            raise RuntimeError("reconstruction() called before reset()")
        return dict(zip(self.task.classes[1:], self._class_points()))

    def reconstruction_errors(self) -> dict[str, NDArray[Any]]:
        """Every accepted surface point's distance to its class's true surface, with where it came from — what
        ``final_reconstruction_rmse`` averages, per point: ``distance`` (m; NaN for a class without a true
        surface), ``class`` (index into the task's classes, 1…), ``frame`` (the recorded frame's index) and
        ``arc`` (its pose's arc length along the main trajectory, m; NaN for frames of the re-scan phases)."""
        if self.task is None:
            raise RuntimeError("reconstruction_errors() called before reset()")
        task: MuscleTask = self.task
        pts, cls, frame = self._stacked_points()
        dist = np.full(len(pts), np.nan)
        for c in np.unique(cls):
            tree = task.surface_trees[int(c) - 1]
            if tree is not None:
                m = cls == c
                dist[m] = tree.query(pts[m])[0]
        arc = np.array([self._frame_s[int(k)] for k in frame], np.float64)
        return {"distance": dist, "class": cls, "frame": frame, "arc": arc}

    def save_force_heat_map(self, out: str | Path) -> Path:
        """Fig. 12 (right) of the episode so far as a PNG (:func:`rus_gym.pipeline.muscle_metrics.force_heat_map`)."""
        from rus_gym.pipeline.muscle_metrics import force_heat_map

        if self.task is None or not self._heat:
            raise RuntimeError("save_force_heat_map() needs a reset and at least one recorded step")
        pos = np.stack([h[0] for h in self._heat])
        dirs = np.stack([h[1] for h in self._heat])
        forces = np.array([h[2] for h in self._heat])
        return force_heat_map(pos, dirs, forces, self.task.sim.probe.width, out,
                              title=f"subject {self.subject_id}: applied force")

    def body_surface_points(self, step: int = 4) -> NDArray[np.float64]:
        """World points (N×3) of the skin around the trajectory (for reports' 3D path plots)."""
        if self.task is None:
            raise RuntimeError("body_surface_points() called before reset()")
        return self._surface_points_around(self.task.path[:, :3, 3], 0.04, step)

    def _render_frame(self) -> NDArray[np.uint8]:
        hist = np.array(self._history).reshape(-1, 2)
        scene_img = self.task.scene.render_rgb(320, 240, path=self.task.path[:, :3, 3])
        traces = [Trace(hist[:, 0], 0.0, 8.0, 90, 84, (200, 40, 40)),
                  Trace(hist[:, 1], 0.0, 1.0, 90, 84, (40, 90, 200))]
        labels = [Label(f"F {self._reading.force:4.1f} N", 4, (200, 40, 40)),
                  Label(f"Dice {self._dice:4.2f}", 90, (40, 90, 200)),
                  Label(f"{self._phase} cover {100 * self._coverage_fraction():4.1f} %", 180, (0, 0, 0))]
        return composite_frame(self._frame.bmode, scene_img, traces, labels)


def _canonical_subjects(subjects: Any) -> Any:
    """``subjects`` with the short phantom names (``"arus_simple"``, ``"arus_realistic"``) replaced by their
    :data:`rus_gym.anatomy.PHANTOMS` names, which :func:`rus_gym.envs.base.resolve_subjects` knows."""
    if isinstance(subjects, str):
        return PHANTOM_SUBJECTS.get(subjects, subjects)
    if isinstance(subjects, Sequence):
        return [PHANTOM_SUBJECTS.get(s, s) if isinstance(s, str) else s for s in subjects]
    return subjects
