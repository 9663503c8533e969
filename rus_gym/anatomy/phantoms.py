"""The papers' bench phantoms, selectable by name, with the :class:`~rus_gym.anatomy.Subject` interface.

Each phantom lies on a table whose top is the plane z = 0 of its body frame (the couch of a human
subject); x runs across the phantom, y along it, z up, origin under its centre (human-shaped phantoms
keep the human body frame: origin at the level of the sternal notch). Dimensions follow the vendors' and
papers' descriptions where they give them and are written below where they do not.

``keypoints`` / ``joints`` are NaN where a COCO keypoint has no meaning: all 17 for the blocks and the
forearms; for the upper-body heart phantom only the face, shoulders and hips are defined (no arms or
legs); the whole-body MORUSS phantom has all 17. ``params`` is ``None``. Phantom ids are negative
(``PHANTOM_IDS``). Scan windows: every block phantom has a ``"phantom"`` window (the whole phantom at
0.5 mm); the human-shaped ones have the human windows they contain (``"cardiac"``, ``"liver"``,
``"femoral"``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.model import COCO_KEYPOINTS, FILL, SKIN, VESSEL, build_body, masks
from rus_gym.anatomy.params import mean_params
from rus_gym.anatomy.shapes import Scene
from rus_gym.anatomy.subject import (
    FINE_SPACING,
    Subject,
    VolumeSpec,
    assemble,
    human_windows,
)
from rus_gym.anatomy.volume import HeightMap
from rus_gym.errors import check_choice
from rus_gym.geometry import rotz

__all__ = ["PHANTOMS", "PHANTOM_IDS", "phantom"]

FloatArray = NDArray[np.float64]

PHANTOMS: Final[dict[str, str]] = {
    "cirs_thyroid_074": "CIRS 074-like neck: thyroid lobes and isthmus with a cyst and a lesion, trachea, "
    "carotids, jugular veins, strap muscles, in a gel neck form (Huang et al.)",
    "cirs_breast_073": "CIRS 073-like breast: skin, fat, glandular tissue with cysts and dense masses "
    "over a pectoral layer (Huang et al.)",
    "cirs_lumbar_034": "CIRS 034-like lumbar block, prone: skin, fat, muscle over lumbar vertebrae L1–L5 "
    "with discs, laminae, spinous and transverse processes, spinal cord (Huang et al.)",
    "tang_upper_body_heart": "Tang et al.'s upper-body model with a heart phantom: the mean subject's "
    "torso, head and shoulders with its thoracic organs and bones",
    "moruss_body": "MORUSS whole-body gel phantom with liver, heart and femoral-vein inclusions "
    "(Grube et al.)",
    "arus_forearm_simple": "ARUS simple phantom: rectangular gelatine block with a PVA muscle layer and "
    "two PLA bones",
    "arus_forearm_realistic": "ARUS realistic phantom: forearm-shaped gelatine with four PVA muscles "
    "(Table II) and PLA ulna and radius",
}
"""Phantom name → description."""

PHANTOM_IDS: Final[dict[str, int]] = {name: -(k + 1) for k, name in enumerate(PHANTOMS)}

GEL = masks(0)
IN_GEL = masks(4)
INCL = masks(4, 5)
PHANTOM_COARSE: Final = 0.002

_NAN_JOINTS = np.full((len(COCO_KEYPOINTS), 3), np.nan)


def _block_windows(
    hm: HeightMap, kp: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[dict[str, VolumeSpec], dict[str, tuple[str, ...]]]:
    return {"phantom": VolumeSpec("phantom", lo, hi, FINE_SPACING)}, {"phantom": ("phantom",)}


def _thyroid() -> Scene:
    sc = Scene()
    # neck form: half cylinder of 6 cm radius, 12 cm long, on the table; 1.5 mm skin-like membrane
    sc.superellipsoid("skin", SKIN, (0, 0, 0), (0.06, 0.06, 0.06), (2.0, 8.0, 2.0), surface=True, name="neck")
    sc.superellipsoid(
        "gelatine", masks(0, 1), (0, 0, 0), (0.0585, 0.0585, 0.0585), (2.0, 8.0, 2.0), name="gel"
    )
    for side in (1, -1):
        sc.ellipsoid(
            "muscle",
            INCL,
            (side * 0.014, 0, 0.050),
            (0.014, 0.058, 0.0035),
            rotz(side * 0.1),
            name="strap_muscle",
        )
    sc.capsule("air", INCL, (0, -0.06, 0.030), (0, 0.06, 0.030), 0.010, name="trachea")
    for side in (1, -1):
        sc.ellipsoid(
            "thyroid",
            INCL,
            (side * 0.021, 0.0, 0.034),
            (0.0105, 0.025, 0.0095),
            rotz(-side * 0.12),
            name="thyroid",
        )
        sc.capsule(
            "blood", INCL, (side * 0.034, -0.06, 0.029), (side * 0.034, 0.06, 0.029), 0.0036, name="carotid"
        )
        sc.capsule(
            "vein", INCL, (side * 0.045, -0.06, 0.034), (side * 0.045, 0.06, 0.034), 0.0052, name="jugular"
        )
    sc.ellipsoid("thyroid", INCL, (0, 0.0, 0.0425), (0.013, 0.007, 0.0032), name="thyroid_isthmus")
    sc.ellipsoid("cyst", masks(5), (-0.022, 0.006, 0.035), (0.0035, 0.0035, 0.0035), name="cyst")
    sc.ellipsoid("lesion", masks(5), (0.021, -0.008, 0.034), (0.0045, 0.0045, 0.004), name="lesion")
    return sc


def _breast() -> Scene:
    sc = Scene()
    semi = np.array([0.06, 0.075, 0.055])
    sc.ellipsoid("skin", SKIN, (0, 0, 0), tuple(semi), surface=True, name="breast_form")
    sc.ellipsoid("fat", masks(0, 1), (0, 0, 0), tuple(semi - 0.0015), name="fat")
    sc.ellipsoid("breast", masks(0, 1, 2), (0, 0, 0), tuple(semi - 0.008), name="gland")
    sc.superellipsoid(
        "muscle", masks(2, 5), (0, 0, 0.0), (0.07, 0.085, 0.008), (8.0, 8.0, 8.0), name="pectoral"
    )
    for k, (x, y, z, r) in enumerate(
        ((0.018, 0.02, 0.03, 0.005), (-0.02, -0.015, 0.025, 0.004), (0.0, -0.03, 0.036, 0.006))
    ):
        sc.ellipsoid("cyst", INCL, (x, y, z), (r, r, r), name=f"cyst_{k}")
    for k, (x, y, z, r) in enumerate(((-0.015, 0.025, 0.032, 0.0055), (0.022, -0.02, 0.02, 0.0045))):
        sc.ellipsoid("lesion", INCL, (x, y, z), (r, 1.2 * r, 0.9 * r), name=f"mass_{k}")
    return sc


def _lumbar() -> Scene:
    sc = Scene()
    e = (8.0, 8.0, 8.0)
    sc.superellipsoid("skin", SKIN, (0, 0, 0.055), (0.11, 0.15, 0.055), e, surface=True, name="block")
    sc.superellipsoid("fat", masks(0, 1), (0, 0, 0.055), (0.108, 0.148, 0.053), e, name="fat")
    sc.superellipsoid("muscle", masks(0, 1, 2), (0, 0, 0.047), (0.106, 0.146, 0.045), e, name="muscle")
    sc.superellipsoid("gelatine", masks(0, 1, 2, 3), (0, 0, 0.024), (0.104, 0.144, 0.022), e, name="gel")
    pitch = 0.036
    z_vb = 0.030
    sc.capsule(
        "cartilage", masks(2, 3, 4), (0, -2.6 * pitch, z_vb), (0, 2.6 * pitch, z_vb), 0.019, name="discs"
    )
    for k in range(5):  # L1 (head end, +y) … L5
        y = (2 - k) * pitch
        sc.superellipsoid(  # vertebral body: a round cylinder, the discs (cartilage) between
            "bone",
            masks(3, 4, 6),
            (0, y, z_vb),
            (0.02, 0.36 * pitch, 0.02),
            (2.0, 6.0, 2.0),
            name=f"L{k + 1}",
        )
        z_c = z_vb + 0.02 + 0.011
        for side in (1, -1):
            sc.capsule(
                "bone",
                masks(2, 3, 4),
                (side * 0.01, y, z_c - 0.008),
                (side * 0.007, y, z_c + 0.009),
                0.004,
                name="pedicle_lamina",
            )
            sc.capsule(
                "bone",
                masks(2, 3, 4),
                (side * 0.012, y, z_c - 0.002),
                (side * 0.045, y - 0.004, z_c - 0.004),
                0.0045,
                name="transverse_process",
            )
        sc.capsule(
            "bone", masks(2, 3, 4), (0, y, z_c + 0.008), (0, y - 0.01, 0.094), 0.005, name="spinous_process"
        )
    sc.capsule(
        "spinal_cord",
        masks(2, 3, 4),
        (0, -2.6 * pitch, z_vb + 0.031),
        (0, 2.6 * pitch, z_vb + 0.031),
        0.0055,
        name="spinal_cord",
    )
    return sc


_LIMBS = {
    "upper_arm",
    "forearm",
    "hand",
    "humerus",
    "humeral_head",
    "ulna",
    "radius",
    "thigh",
    "calf",
    "foot",
    "femur",
    "tibia",
    "femoral_head",
    "femoral_neck",
    "femoral_vein_left",
    "femoral_vein_right",
    "femoral_artery",
}


def _upper_body() -> tuple[Scene, FloatArray]:
    body = build_body(mean_params())
    sc = body.scene
    keep = [not (n in _LIMBS or n.startswith("extensor_")) for n in sc.names]
    out = sc.subset(keep)
    y_cut = float(body.joints[11, 1]) - 0.03  # just below the hip joints
    for row, name in zip(out.rows, out.names):
        if name == "trunk":
            row[16] = y_cut
    joints = body.joints.copy()
    joints[[7, 8, 9, 10, 13, 14, 15, 16]] = np.nan
    out.finalise()
    return out, joints


_MORUSS_INCLUSIONS = {
    "liver",
    "liver_left_lobe",
    "myocardium",
    "left_ventricle",
    "right_ventricle",
    "left_atrium",
    "right_atrium",
    "femoral_vein_left",
    "femoral_vein_right",
}


def _moruss() -> tuple[Scene, FloatArray]:
    body = build_body(mean_params())
    sc = body.scene
    fill = {"fat", "muscle", "soft_tissue"}
    from rus_gym.anatomy.tissues import tissue_table

    tab = tissue_table()
    keep = []
    for row, name in zip(sc.rows, sc.names):
        tissue = tab.name(int(row[1]))
        is_layer = int(row[2]) in (SKIN, masks(0, 1), masks(0, 1, 2), FILL) and tissue in {"skin", *fill}
        keep.append(is_layer or name in _MORUSS_INCLUSIONS)
    out = sc.subset(keep)
    for k, row in enumerate(out.rows):
        if tab.name(int(row[1])) in fill and out.names[k] not in _MORUSS_INCLUSIONS:
            out.relabel(k, "gelatine")
        elif out.names[k] in _MORUSS_INCLUSIONS:
            out.rows[k][2] = masks(4, 5) if out.names[k] != "myocardium" else masks(4)
            if out.names[k].startswith("femoral_vein"):
                out.rows[k][2] = VESSEL
    out.finalise()
    return out, body.joints.copy()


def _arus_simple() -> Scene:
    sc = Scene()
    e = (10.0, 10.0, 10.0)
    sc.superellipsoid("gelatine", GEL, (0, 0, 0.03), (0.05, 0.12, 0.03), e, surface=True, name="block")
    sc.superellipsoid("pva", IN_GEL, (0, 0, 0.045), (0.04, 0.10, 0.006), (8.0, 8.0, 8.0), name="muscle_layer")
    for side in (1, -1):
        sc.capsule(
            "pla",
            IN_GEL,
            (side * 0.018, -0.10, 0.022),
            (side * 0.018, 0.10, 0.022),
            0.006,
            name="ulna" if side > 0 else "radius",
        )
    return sc


def _arus_realistic() -> Scene:
    sc = Scene()
    w, L, d = 0.068, 0.24, 0.052
    sc.superellipsoid(
        "gelatine",
        GEL,
        (0, 0, 0.5 * d),
        (0.5 * w, 0.5 * L, 0.5 * d),
        (2.0, 6.0, 2.0),
        surface=True,
        name="forearm",
    )
    zb = 0.5 * d - 0.06 * d
    rb = 0.0062
    for name, x in (("ulna", 0.22 * w), ("radius", -0.22 * w)):
        sc.capsule("pla", IN_GEL, (x, -0.45 * L, zb), (x, 0.45 * L, zb), rb, name=name)
    top = d - 0.004
    for tissue, xf, sx in (
        ("extensor_carpi_ulnaris", 0.30, 0.085),
        ("extensor_digiti_minimi", 0.11, 0.055),
        ("extensor_digitorum", -0.07, 0.095),
        ("extensor_carpi_radialis_brevis", -0.27, 0.08),
    ):
        x = xf * w
        ztop = 0.5 * d + (top - 0.5 * d) * float(np.sqrt(max(0.0, 1 - (x / (0.5 * w - 0.004)) ** 2)))
        zc = 0.5 * (ztop + zb + rb)
        sc.ellipsoid(
            tissue,
            IN_GEL,
            (x, 0.0, zc),
            (sx * w, 0.34 * L, max(0.0015, 0.5 * (ztop - zb - rb) - 0.001)),
            name=tissue,
        )
    return sc


_MEMORY: dict[tuple[str, str], Subject] = {}


def phantom(name: str, *, cache: str | Path | bool | None = None) -> Subject:
    """The bench phantom ``name`` (one of :data:`PHANTOMS`) as a Subject (see the module docstring).

    Kept in memory per process (phantoms are few and small) and on disk like subjects.
    """
    check_choice("phantom", name, PHANTOMS)
    key = (name, str(cache))
    if key not in _MEMORY:
        _MEMORY[key] = _build_phantom(name, cache)
    return _MEMORY[key]


def _build_phantom(name: str, cache: str | Path | bool | None) -> Subject:
    builders: dict[str, Callable[[], Scene]] = {
        "cirs_thyroid_074": _thyroid,
        "cirs_breast_073": _breast,
        "cirs_lumbar_034": _lumbar,
        "arus_forearm_simple": _arus_simple,
        "arus_forearm_realistic": _arus_realistic,
    }
    if name in builders:
        sc = builders[name]()
        sc.finalise()
        return assemble(
            kind=f"phantom:{name}",
            payload={},
            scene=sc,
            joints=_NAN_JOINTS.copy(),
            window_fn=_block_windows,
            subject_id=PHANTOM_IDS[name],
            name=name,
            params=None,
            cache=cache,
            coarse_spacing=PHANTOM_COARSE,
        )
    if name == "tang_upper_body_heart":
        sc, joints = _upper_body()
        which: tuple[str, ...] = ("cardiac", "liver", "thyroid")
    else:
        sc, joints = _moruss()
        which = ("cardiac", "liver", "femoral")

    def window_fn(
        hm: HeightMap, kp: FloatArray, lo: FloatArray, hi: FloatArray
    ) -> tuple[dict[str, VolumeSpec], dict[str, tuple[str, ...]]]:
        return human_windows(sc, hm, kp, lo, hi, which=which)

    return assemble(
        kind=f"phantom:{name}",
        payload={},
        scene=sc,
        joints=joints,
        window_fn=window_fn,
        subject_id=PHANTOM_IDS[name],
        name=name,
        params=None,
        cache=cache,
    )
