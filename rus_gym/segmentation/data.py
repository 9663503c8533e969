"""Simulated training data for the ARUS segmentation (003_5c615332ef8e7054.txt, II-F and Tables II–III).

The paper trained on "manually-labeled augmented images" (200 of the simple phantom, 50 of the realistic one).
Here every frame is rendered by :class:`rus_gym.ultrasound.Simulator` with the ARUS probe
(:func:`~rus_gym.ultrasound.linear_probe`: 12 MHz, 38 mm, 6 cm depth, 128 × 128 output) and its label image
(``frame.labels``) is the annotation, mapped to the task's classes by :meth:`SegmentationTask.label_map`.

Tasks (:data:`SEGMENTATION_TASKS`; class 0 is always the background):

* ``forearm`` — the virtual subjects' left forearm (``subject.windows["forearm"]``): bone (ulna and radius)
  and the four extensors of Table II;
* ``arus_simple`` — ``phantom("arus_forearm_simple")``: bone (PLA) and the muscle layer (PVA), as in III-A;
* ``arus_realistic`` — ``phantom("arus_forearm_realistic")``: the five classes of Table II (PLA ulna and
  radius, four PVA extensors).

Poses (our choice; the paper's augmentation is not described): the probe's array lies across the forearm
(transverse view, as in the paper's Fig. 7), its face centre at a uniform position along the forearm from a
little before the muscles' proximal end to near the wrist: the whole of RusMuscle-v0's trajectory (−0.32 L …
+0.43 L), whose distal third has no extensor bellies, so that a net also learns frames without them (data
version 1 stopped at +0.28 L, and its net segmented extensors in the trajectory's wrist frames); a lateral offset,
tilts about the array and elevation axes
(N(0, 7°), clipped to ±15°), a rotation about the beam (±10°), and a contact force U(1, 6) N that indents
the face by ``F / 1500 N/m`` (the scene's whole-face tissue stiffness, ``rus_gym.world.build``) and
compresses the near field in the simulator. Coupling comes from the per-element gaps to the skin
(:func:`~rus_gym.ultrasound.element_gaps`), so tilted or lifted frames have dark, uncoupled columns.

Ground truth: pixels on uncoupled scanlines carry no echo, so the training target sets them to background
(``label_map(labels, coupling)``); ``label_map(labels)`` without coupling maps the full label image.

Splits: subjects from :data:`rus_gym.anatomy.SPLITS` (train / val / test ids). A phantom is one object, as in
the paper; its splits differ in the speckle realisation (simulator seeds) and in the pose draws.

Datasets are cached as ``.npz`` under ``<rus_gym cache>/segmentation/`` keyed on the task, split, sizes, seed
and the task's ``data_version``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.tissues import FOREARM_EXTENSORS
from rus_gym.errors import CorruptFileError, check_choice

__all__ = [
    "DATA_VERSION",
    "SEGMENTATION_TASKS",
    "FrameSet",
    "SegmentationTask",
    "get_task",
    "load_dataset",
    "render_frames",
]

DATA_VERSION: Final = 1
"""The first version of a task's frame draws (:attr:`SegmentationTask.data_version` is each task's own)."""
TISSUE_STIFFNESS: Final = 1500.0
"""N/m, the scene's default whole-face normal stiffness (``rus_gym.world.build``): indent = F / k."""
FORCE_RANGE: Final = (1.0, 6.0)
"""Contact force draw (N): around ARUS's f_dz = 3 N, below the 6 N pause."""
TILT_SD_DEG: Final = 7.0
TILT_MAX_DEG: Final = 15.0
YAW_MAX_DEG: Final = 10.0

EXTENSORS: Final = FOREARM_EXTENSORS


@dataclass(frozen=True)
class SegmentationTask:
    """A segmentation task: its classes and which tissues (``rus_gym/anatomy/tissues.csv``) each one holds.

    Attributes:
        name: task name (a key of :data:`SEGMENTATION_TASKS`).
        classes: class names, index 0 = ``"background"``.
        tissues: for each class after the background, the tissue names mapped to it.
        phantom: the phantom name for a phantom task, ``""`` for the subjects' forearm.
        description: one line.
        data_version: version of the task's frames (part of the draws' seed and of the dataset's cache name):
            ``forearm`` is at 3 (2: poses to the wrist; 3: the simulator echoes the fascia between muscles),
            the phantoms at :data:`DATA_VERSION`.
    """

    name: str
    classes: tuple[str, ...]
    tissues: tuple[tuple[str, ...], ...]
    phantom: str = ""
    description: str = ""
    data_version: int = DATA_VERSION
    _lut: NDArray[np.uint8] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        from rus_gym.anatomy.tissues import label

        if len(self.tissues) != len(self.classes) - 1 or self.classes[0] != "background":
            raise ValueError(f"task {self.name!r}: classes must be background + one per tissue group")
        lut = np.zeros(256, np.uint8)
        for k, group in enumerate(self.tissues, start=1):
            for t in group:
                lut[label(t)] = k
        object.__setattr__(self, "_lut", lut)

    @property
    def n_classes(self) -> int:
        return len(self.classes)

    @property
    def lut(self) -> NDArray[np.uint8]:
        """Tissue label → class index, ``(256,)`` uint8."""
        return self._lut.copy()

    def label_map(self, labels: NDArray[np.integer[Any]], coupling: NDArray[np.floating[Any]] | None = None,
                  ) -> NDArray[np.uint8]:
        """Class indices of a simulator label image ``(…, H, W)`` (the ground truth).

        ``coupling``: the frame's per-scanline coupling ``(n_lines,)`` (or ``(B, n_lines)``); columns imaged by
        an uncoupled line (coupling < 0.5) become background, since they carry no echo. Needs the ARUS probe's
        128-pixel geometry when given.
        """
        lab = np.asarray(labels)
        if lab.ndim < 2 or not np.issubdtype(lab.dtype, np.integer):
            raise ValueError(f"labels must be an integer image (…, H, W), got dtype {lab.dtype} shape {lab.shape}")
        if lab.min(initial=0) < 0 or lab.max(initial=0) > 255:
            raise ValueError(f"labels must be tissue labels in [0, 255], got range [{lab.min()}, {lab.max()}]")
        out = self._lut[lab]
        if coupling is None:
            return out
        c = np.asarray(coupling, dtype=np.float64)
        col_line = _column_lines(lab.shape[-1])
        if c.shape[-1] != _N_LINES or c.ndim != lab.ndim - 1:
            raise ValueError(f"coupling must have shape (…, {_N_LINES}) matching labels {lab.shape}, got {c.shape}")
        cols_on = np.where(col_line >= 0, np.take(c, np.maximum(col_line, 0), axis=-1), 0.0) >= 0.5
        return np.where(cols_on[..., None, :], out, 0).astype(np.uint8)


_N_LINES: Final = 128


def _column_lines(width: int) -> NDArray[np.int64]:
    """For each image column, the scanline of the ARUS linear probe imaging it (−1 outside the array)."""
    from rus_gym.ultrasound import linear_probe

    probe = linear_probe(out_size=width)
    x, _ = probe.pixel_to_probe(np.zeros(width), np.arange(width, dtype=np.float64))
    pos = probe.line_positions
    pitch = float(pos[1] - pos[0])
    k = np.rint((np.asarray(x) - pos[0]) / pitch).astype(np.int64)
    return np.where((k >= 0) & (k < probe.n_lines) & (np.abs(x) <= probe.width / 2), k, -1)


SEGMENTATION_TASKS: Final[dict[str, SegmentationTask]] = {
    "forearm": SegmentationTask(
        "forearm", ("background", "bone", *EXTENSORS), (("bone", "pla"), *((e,) for e in EXTENSORS)),
        description="virtual subjects' left forearm: ulna and radius, the four extensors (ARUS Tables II–III)",
        data_version=3,
    ),
    "arus_simple": SegmentationTask(
        "arus_simple", ("background", "bone", "muscle"), (("pla", "bone"), ("pva", "muscle")),
        phantom="arus_forearm_simple",
        description="ARUS simple gelatine phantom: PLA bones, PVA muscle layer (III-A)",
    ),
    "arus_realistic": SegmentationTask(
        "arus_realistic", ("background", "bone", *EXTENSORS), (("pla", "bone"), *((e,) for e in EXTENSORS)),
        phantom="arus_forearm_realistic",
        description="ARUS realistic forearm phantom: PLA ulna and radius, four PVA extensors (Table II)",
    ),
}
"""Task name → :class:`SegmentationTask`."""

# Default sizes: (number of subjects, frames per subject) for the forearm; frames per speckle seed x seeds for
# a phantom.
DEFAULT_SIZES: Final[dict[str, tuple[int, int]]] = {"train": (64, 24), "val": (8, 16), "test": (16, 16)}
_PHANTOM_SEED_BASE: Final = {"train": 0, "val": 10_000, "test": 20_000}


def get_task(task: str | SegmentationTask) -> SegmentationTask:
    if isinstance(task, SegmentationTask):
        return task
    return SEGMENTATION_TASKS[check_choice("task", task, SEGMENTATION_TASKS)]


@dataclass
class FrameSet:
    """Frames and their class maps: ``bmode`` ``(N, 128, 128)`` uint8, ``target`` ``(N, 128, 128)`` uint8,
    ``source`` ``(N,)`` int64 (subject id, or the phantom's speckle seed)."""

    bmode: NDArray[np.uint8]
    target: NDArray[np.uint8]
    source: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.bmode.shape[0])

    def save(self, path: str | Path) -> Path:
        from rus_gym.files import write_atomic

        return write_atomic(path, lambda p: np.savez_compressed(p, bmode=self.bmode, target=self.target,
                                                                source=self.source))

    @classmethod
    def load(cls, path: str | Path) -> FrameSet:
        try:
            with np.load(path) as z:
                fs = cls(z["bmode"], z["target"], z["source"])
        except (OSError, ValueError, KeyError, EOFError) as e:
            raise CorruptFileError(f"segmentation dataset {path} is unreadable ({e}); delete it to regenerate") from e
        if fs.bmode.shape != fs.target.shape or fs.bmode.shape[0] != fs.source.shape[0]:
            raise CorruptFileError(f"segmentation dataset {path}: inconsistent shapes; delete it to regenerate")
        return fs

    @staticmethod
    def concat(parts: Sequence[FrameSet]) -> FrameSet:
        return FrameSet(np.concatenate([p.bmode for p in parts]), np.concatenate([p.target for p in parts]),
                        np.concatenate([p.source for p in parts]))


def _probe_pose(centre: NDArray[np.float64], axis: NDArray[np.float64], along: float, lateral: float,
                tilts: NDArray[np.float64], heightmap: Any, indent: float) -> NDArray[np.float64]:
    """Transverse probe pose: array across the forearm (x), beam down (z), face centre ``indent`` below the
    skin at ``centre + along·axis + lateral·across``, then rotated by ``tilts`` = (about x, about y, about z)
    in the probe frame."""
    from rus_gym.anatomy.shapes import frame_from_axis
    from rus_gym.geometry import rotx, roty, rotz

    Rf = frame_from_axis(axis)
    x = Rf[:, 0]
    z = -Rf[:, 2]
    y = np.cross(z, x)
    p = centre + along * Rf[:, 1] + lateral * x
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z]) @ rotz(tilts[2]) @ roty(tilts[1]) @ rotx(tilts[0])
    T[:3, 3] = p
    T[2, 3] = float(heightmap.height_at(p[0], p[1])) - indent
    return T


def _draw_tilts(rng: np.random.Generator) -> NDArray[np.float64]:
    t = np.clip(rng.normal(0.0, np.deg2rad(TILT_SD_DEG), 2), -np.deg2rad(TILT_MAX_DEG), np.deg2rad(TILT_MAX_DEG))
    return np.array([t[0], t[1], rng.uniform(-1, 1) * np.deg2rad(YAW_MAX_DEG)])


def render_frames(task: str | SegmentationTask, source: int, n_frames: int, seed: int) -> FrameSet:
    """Render ``n_frames`` random transverse frames of one subject (``source`` = subject id, forearm task) or of
    the task's phantom (``source`` = the simulator's speckle seed), with their class maps."""
    from rus_gym.anatomy import make_subject, phantom
    from rus_gym.anatomy.imported import subject_seed
    from rus_gym.ultrasound import Simulator, coupling_from_gaps, element_gaps, linear_probe

    tk = get_task(task)
    probe = linear_probe(out_size=128)
    rng = np.random.default_rng([seed, source & 0xFFFFFFFF, tk.data_version])
    if tk.phantom:
        subj = phantom(tk.phantom)
        vols = subj.volumes_for("phantom")
        centre = np.zeros(3)
        axis = np.array([0.0, 1.0, 0.0])
        half_len = 0.11 if tk.name == "arus_simple" else 0.095
        along_lo, along_hi = -half_len, half_len
        lateral_max = 0.015 if tk.name == "arus_simple" else 0.018
        sim_seed = int(source)
    else:
        subj = make_subject(int(source))
        vols = subj.volumes_for("forearm")
        centre = np.asarray(subj.landmarks["left_forearm_centre"], dtype=np.float64)
        axis = np.asarray(subj.landmarks["left_forearm_axis"], dtype=np.float64)
        L = float(subj.params.forearm_length) if subj.params is not None else 0.25
        w = float(subj.params.forearm_width) if subj.params is not None else 0.068
        # the extensors span −0.44 L … +0.24 L about the forearm centre (rus_gym.anatomy.model); ARUS's trajectory
        # over the forearm (rus_gym.envs.plans.arus) runs −0.32 L … +0.43 L: the frames cover both
        along_lo, along_hi = -0.47 * L, 0.46 * L
        lateral_max = 0.28 * w  # reaches the lateral extensors (centres at ±0.27–0.30 w)
        sim_seed = subject_seed(int(source))
    sim = Simulator(vols, probe, seed=sim_seed)
    sim.rng = np.random.default_rng(rng.integers(2**63 - 1))
    bm = np.zeros((n_frames, 128, 128), np.uint8)
    tg = np.zeros((n_frames, 128, 128), np.uint8)
    for i in range(n_frames):
        force = float(rng.uniform(*FORCE_RANGE))
        T = _probe_pose(centre, axis, float(rng.uniform(along_lo, along_hi)),
                        float(rng.uniform(-lateral_max, lateral_max)), _draw_tilts(rng), subj.heightmap,
                        force / TISSUE_STIFFNESS)
        coupling = coupling_from_gaps(element_gaps(subj.heightmap, T, probe))
        fr = sim.render(T, coupling=coupling, force=force)
        bm[i] = fr.bmode
        tg[i] = tk.label_map(fr.labels, fr.coupling)
    return FrameSet(bm, tg, np.full(n_frames, int(source), np.int64))


def dataset_path(task: str, split: str, n_sources: int, per_source: int, seed: int) -> Path:
    from rus_gym.anatomy.cache import cache_dir

    version = get_task(task).data_version
    return cache_dir() / "segmentation" / f"{task}_{split}_{n_sources}x{per_source}_s{seed}_v{version}.npz"


def split_sources(task: str | SegmentationTask, split: str, n_sources: int) -> list[int]:
    """The first ``n_sources`` subjects of ``split`` (forearm) or the split's speckle seeds (phantoms)."""
    from rus_gym.anatomy import SPLITS

    tk = get_task(task)
    check_choice("split", split, ("train", "val", "test"))
    if tk.phantom:
        return [_PHANTOM_SEED_BASE[split] + k for k in range(n_sources)]
    ids = list(SPLITS[split])
    if n_sources > len(ids):
        raise ValueError(f"n_sources={n_sources} exceeds the {len(ids)} subjects of split {split!r}")
    return ids[:n_sources]


def load_dataset(task: str | SegmentationTask, split: str, n_sources: int | None = None,
                 per_source: int | None = None, seed: int = 0, *, cache: bool = True,
                 sources: Sequence[int] | None = None, verbose: bool = False) -> FrameSet:
    """Frames of ``split`` (``train``, ``val`` or ``test``) for ``task``, rendered once and cached as .npz.

    ``n_sources`` × ``per_source``: subjects × frames each (forearm) or speckle seeds × frames each (phantom);
    defaults :data:`DEFAULT_SIZES`. ``sources`` replaces the split's sources by explicit subject ids / seeds.
    """
    tk = get_task(task)
    check_choice("split", split, DEFAULT_SIZES)
    n_def, p_def = DEFAULT_SIZES[split]
    per = int(per_source or p_def)
    if sources is None:
        srcs = split_sources(tk, split, int(n_sources or n_def))
        path: Path | None = dataset_path(tk.name, split, len(srcs), per, seed)
    else:
        srcs = [int(s) for s in sources]
        path = None
    if cache and path is not None and path.exists():
        return FrameSet.load(path)
    parts = []
    for k, s in enumerate(srcs):
        if verbose:
            print(f"  rendering {tk.name} {split} source {s} ({k + 1}/{len(srcs)})", flush=True)
        parts.append(render_frames(tk, s, per, seed))
    fs = FrameSet.concat(parts)
    if cache and path is not None:
        fs.save(path)
    return fs
