"""The anatomical atlas of MORUSS (002_0b90136ebd219552.txt, §II-B-1): the mean subject's target
structures as point clouds, ``atlas A = {atlas O_i ⊂ R³ | i = 1 … N}``, each a rigid object in the atlas
frame, plus the look-up table of feasible base poses ``atlas b_i* = [x_i*, y_i*, θ_i*]`` that the
configuration-space analysis of the MORUSS work fills in (:meth:`Atlas.with_base_pose`).

The atlas frame is the body frame of the mean subject (:func:`~rus_gym.anatomy.params.mean_params`):
origin on the couch at the level of the sternal notch, x left, y head, z up. The point clouds are the
voxel centres of each structure in the subject's 3 mm coarse volume (thinned deterministically to at
most ``max_points``); the skin surface is the mean subject's surface mesh vertices.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.params import mean_params
from rus_gym.anatomy.subject import Subject, build_subject
from rus_gym.anatomy.tissues import tissue_table
from rus_gym.errors import check_choice

__all__ = [
    "ATLAS_STRUCTURES",
    "PHANTOM_ATLAS_STRUCTURES",
    "STRUCTURE_SIDE",
    "Atlas",
    "atlas",
    "atlas_of",
    "phantom_atlas",
    "structure_points",
]

FloatArray = NDArray[np.float64]

ATLAS_STRUCTURES: Final[dict[str, tuple[tuple[str, ...], tuple[str, ...]]]] = {
    # structure → (tissues, names of the painted shapes whose boxes bound it)
    "heart": (("myocardium", "blood", "pericardium"), ("pericardium", "myocardium")),
    "liver": (("liver",), ("liver", "liver_left_lobe")),
    "kidney_left": (("kidney",), ("kidney_left",)),
    "kidney_right": (("kidney",), ("kidney_right",)),
    "aorta": (("aorta",), ("aorta",)),
    "thyroid": (("thyroid",), ("thyroid", "thyroid_isthmus")),
    "lung_left": (("lung",), ("lung_left",)),
    "lung_right": (("lung",), ("lung_right",)),
    "femoral_vein_left": (("vein",), ("femoral_vein_left",)),
    "femoral_vein_right": (("vein",), ("femoral_vein_right",)),
    # the femur (head, neck, shaft) of one side: the shapes are named alike on both sides, so the box is cut
    # at the midline (x > 0 is the left, :data:`STRUCTURE_SIDE`)
    "femur_left": (("bone",), ("femur", "femoral_neck", "femoral_head")),
    "femur_right": (("bone",), ("femur", "femoral_neck", "femoral_head")),
}
"""Atlas target structures: the tissues they consist of and the shape names that bound them."""

STRUCTURE_SIDE: Final[dict[str, float]] = {"femur_left": 1.0, "femur_right": -1.0}
"""Structures whose bounding shapes exist on both sides: +1 keeps x > 0 (the body's left), −1 x < 0."""

_FEMUR_JOINTS: Final = {"femur_left": (11, 13), "femur_right": (12, 14)}  # COCO hip, knee
_FEMUR_RADIUS: Final = 0.045
"""Bone voxels of a femur lie within this distance (m) of its hip-to-knee joint axis (head 23 mm, the neck
reaching the greater trochanter); it keeps the pubis and ischium out of the femur."""


def structure_points(s: Subject, structure: str, max_points: int = 4000) -> FloatArray:
    """Voxel centres (N×3, body frame) of ``structure`` in the coarse volume of ``s``, thinned evenly."""
    check_choice("structure", structure, ATLAS_STRUCTURES)
    tissues, shapes = ATLAS_STRUCTURES[structure]
    tab = tissue_table()
    vol = s.coarse
    boxes = [s.regions[n] for n in shapes if n in s.regions]
    if not boxes:
        return np.zeros((0, 3))
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    side = STRUCTURE_SIDE.get(structure)
    if side is not None:
        if side > 0:
            lo[0] = max(lo[0], 0.0)
        else:
            hi[0] = min(hi[0], 0.0)
        if lo[0] >= hi[0]:
            return np.zeros((0, 3))
    i0 = np.clip(np.floor((lo - vol.origin) / vol.spacing).astype(int), 0, np.array(vol.shape) - 1)
    i1 = np.clip(np.ceil((hi - vol.origin) / vol.spacing).astype(int) + 1, 0, np.array(vol.shape))
    sub = vol.labels[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]]
    mask = np.isin(sub, [tab.label(t) for t in tissues])
    idx = np.argwhere(mask) + i0
    pts = vol.origin + idx * vol.spacing
    if structure in _FEMUR_JOINTS:
        a, b = (np.asarray(s.joints[j], dtype=np.float64) for j in _FEMUR_JOINTS[structure])
        if np.all(np.isfinite(a)) and np.all(np.isfinite(b)):
            ab = b - a
            t = np.clip((pts - a) @ ab / float(ab @ ab), 0.0, 1.0)
            pts = pts[np.linalg.norm(pts - a - t[:, None] * ab, axis=1) <= _FEMUR_RADIUS]
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).round().astype(int)]
    return pts


@dataclass(frozen=True)
class Atlas:
    """Point clouds of the mean subject's target structures and the base-pose look-up table."""

    organs: dict[str, FloatArray]
    surface: FloatArray
    keypoints: FloatArray
    base_pose_lut: dict[str, FloatArray] = field(default_factory=dict)

    def with_base_pose(self, structure: str, pose: ArrayLike) -> Atlas:
        """A copy with ``atlas b_i* = [x*, y*, θ*]`` (m, m, rad, atlas frame) stored for ``structure``."""
        check_choice("structure", structure, self.organs)
        b = np.asarray(pose, dtype=np.float64)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ValueError(f"pose must be 3 finite numbers [x, y, theta], got {b.tolist()}")
        return replace(self, base_pose_lut={**self.base_pose_lut, structure: b})

    def with_lut(self, lut: Mapping[str, ArrayLike]) -> Atlas:
        """A copy with every ``structure → [x*, y*, θ*]`` of ``lut`` stored (see :meth:`with_base_pose`)."""
        out = self
        for k, v in lut.items():
            out = out.with_base_pose(k, v)
        return out

    def save(self, path: str | Path) -> Path:
        """Write the atlas (organs, surface, keypoints, LUT) to one ``.npz``."""
        arrays = {f"organ:{k}": v for k, v in self.organs.items()}
        arrays.update({f"lut:{k}": v for k, v in self.base_pose_lut.items()})
        p = Path(path)
        np.savez_compressed(p, surface=self.surface, keypoints=self.keypoints, **arrays)  # type: ignore[arg-type]
        return p

    @classmethod
    def load(cls, path: str | Path) -> Atlas:
        """Read an atlas written by :meth:`save`."""
        with np.load(path) as z:
            organs = {k.split(":", 1)[1]: z[k] for k in z.files if k.startswith("organ:")}
            lut = {k.split(":", 1)[1]: z[k] for k in z.files if k.startswith("lut:")}
            return cls(organs=organs, surface=z["surface"], keypoints=z["keypoints"], base_pose_lut=lut)


def atlas_of(s: Subject, *, max_points: int = 4000) -> Atlas:
    """The atlas of subject or phantom ``s``: its structures that are present, skin vertices, keypoints."""
    organs = {k: structure_points(s, k, max_points) for k in ATLAS_STRUCTURES}
    return Atlas(
        organs={k: v for k, v in organs.items() if len(v)},
        surface=s.surface_vertices.copy(),
        keypoints=s.keypoints.copy(),
    )


def atlas(*, max_points: int = 4000, cache: str | Path | bool | None = None) -> Atlas:
    """The atlas of the mean subject (built once, then read from the subject cache)."""
    return atlas_of(build_subject(mean_params(), -2, cache=cache, name="atlas"), max_points=max_points)


PHANTOM_ATLAS_STRUCTURES: Final = ("liver", "heart", "femoral_vein_left")
"""The MORUSS lab phantom's inclusions (§III-B): liver, heart and the left femoral vein."""


def phantom_atlas(name: str = "moruss_body", *, max_points: int = 4000,
                  cache: str | Path | bool | None = None) -> Atlas:
    """The phantom-specific atlas of §III-B (the phantom's surface scan with its inclusions at their design
    positions): here the phantom's own skin and its :data:`PHANTOM_ATLAS_STRUCTURES`."""
    from rus_gym.anatomy.phantoms import phantom

    a = atlas_of(phantom(name, cache=cache), max_points=max_points)
    keep = {k: v for k, v in a.organs.items() if k in PHANTOM_ATLAS_STRUCTURES}
    return replace(a, organs=keep)
