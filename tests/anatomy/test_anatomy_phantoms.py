from __future__ import annotations

import numpy as np
import pytest

from rus_gym.anatomy import PHANTOM_IDS, PHANTOMS, phantom
from rus_gym.anatomy.tissues import label
from rus_gym.errors import UnknownNameError

EXPECTED = {
    "cirs_thyroid_074": {"thyroid", "air", "blood", "vein", "cyst", "lesion", "gelatine", "skin", "muscle"},
    "cirs_breast_073": {"skin", "fat", "breast", "cyst", "lesion", "muscle"},
    "cirs_lumbar_034": {"skin", "fat", "muscle", "bone", "cartilage", "spinal_cord", "gelatine"},
    "arus_forearm_simple": {"gelatine", "pva", "pla"},
    "arus_forearm_realistic": {
        "gelatine",
        "pla",
        "extensor_carpi_ulnaris",
        "extensor_digiti_minimi",
        "extensor_digitorum",
        "extensor_carpi_radialis_brevis",
    },
    "tang_upper_body_heart": {"skin", "lung", "myocardium", "blood", "bone", "liver"},
    "moruss_body": {"skin", "gelatine", "liver", "myocardium", "blood", "vein"},
}


def test_every_phantom_has_an_expectation():
    assert set(EXPECTED) == set(PHANTOMS)


@pytest.mark.parametrize(
    "name",
    [
        "cirs_thyroid_074",
        "cirs_breast_073",
        "cirs_lumbar_034",
        "arus_forearm_simple",
        "arus_forearm_realistic",
    ],
)
def test_block_phantoms(name):
    s = phantom(name, cache=False)
    assert s.id == PHANTOM_IDS[name] < 0 and s.params is None
    assert np.isnan(s.keypoints).all() and s.keypoints.shape == (17, 3)
    fine = s.volumes_for("phantom")[0]
    assert fine.spacing.max() <= 0.0005
    present = {int(v) for v in np.unique(fine.labels)}
    assert {label(t) for t in EXPECTED[name]} <= present
    assert present <= {label(t) for t in EXPECTED[name]} | {0}
    # it lies on the table: the lowest layer of the block touches z = 0 under its centre
    c = 0.5 * (fine.extent[0] + fine.extent[1])
    assert s.label_at([c[0], c[1], 0.0006]) != 0
    assert s.heightmap.z.max() > 0.02


def test_arus_realistic_muscles_sit_above_the_bones():
    s = phantom("arus_forearm_realistic", cache=False)
    v = s.windows["phantom"]
    bone_top = (v.origin + np.argwhere(v.labels == label("pla")) * v.spacing)[:, 2].max()
    for t in EXPECTED["arus_forearm_realistic"] - {"gelatine", "pla"}:
        z = (v.origin + np.argwhere(v.labels == label(t)) * v.spacing)[:, 2]
        assert z.min() > bone_top and z.max() < s.heightmap.z.max()


@pytest.mark.parametrize("name", ["tang_upper_body_heart", "moruss_body"])
def test_human_shaped_phantoms(name):
    s = phantom(name, cache=False)
    present = {int(v) for v in np.unique(s.coarse.labels)}
    assert {label(t) for t in EXPECTED[name]} <= present
    kp = s.keypoints
    assert np.isfinite(kp[[5, 6, 11, 12]]).all()  # Tang's A, B, C, D
    if name == "tang_upper_body_heart":
        assert np.isnan(kp[[7, 8, 9, 10, 13, 14, 15, 16]]).all()
        assert label("bone") in present and s.heightmap.size_xy[1] < 1.0  # no legs
        assert "cardiac" in s.window_names
    else:
        assert np.isfinite(kp).all()
        assert label("bone") not in present and label("lung") not in present  # gel with inclusions only
        assert {"cardiac", "liver", "femoral"} <= set(s.window_names)


def test_unknown_phantom_suggests_names():
    with pytest.raises(UnknownNameError, match="cirs_thyroid_074"):
        phantom("cirs_thyroid_74")
