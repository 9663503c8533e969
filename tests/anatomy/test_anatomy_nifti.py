from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest

from rus_gym.anatomy.nifti import load_label_mapping, load_nifti_subject, save_nifti
from rus_gym.anatomy.tissues import label
from rus_gym.anatomy.volume import LabelVolume
from rus_gym.errors import DegenerateInputError, UnknownNameError


def _phantom_map() -> np.ndarray:
    """A small 'body' in RAS voxel order (i → R, j → A, k → S): skin box, liver on the right, heart."""
    a = np.zeros((30, 20, 40), dtype=np.int16)
    a[3:27, 2:18, 2:38] = 2  # skin
    a[4:26, 3:17, 3:37] = 9  # generic body
    a[4:12, 5:12, 8:20] = 5  # liver at small i: the subject's right with the affine below
    a[15:22, 10:16, 24:30] = 7  # heart
    return a


def _write(tmp_path, data, affine, mapping):
    p = tmp_path / "seg.nii.gz"
    nib.save(nib.Nifti1Image(data, affine), str(p))
    m = tmp_path / "map.yaml"
    m.write_text(mapping, encoding="utf-8")
    return p, m


MAPPING = """
classes: {2: skin, 5: liver, 7: heart, 9: body}
tissues: totalsegmentator
"""


def test_import_maps_names_and_orients_to_the_body_frame(tmp_path):
    data = _phantom_map()
    # LPS-like affine: i runs to the subject's left (−R), j posterior (−A), k superior; 2 mm voxels
    A = np.diag([-2.0, -2.0, 2.0, 1.0])
    A[:3, 3] = (30.0, 20.0, -100.0)
    p, m = _write(tmp_path, data, A, MAPPING)
    s = load_nifti_subject(p, m, sternal_notch_ras_mm=(0.0, 0.0, -30.0))
    v = s.coarse
    np.testing.assert_allclose(v.spacing, 0.002)
    assert {int(x) for x in np.unique(v.labels)} == {
        0,
        label("skin"),
        label("soft_tissue"),
        label("liver"),
        label("myocardium"),
    }
    # i → body x unchanged direction (−R = left), j → −A = posterior → body z flipped, k → body y
    assert v.shape == (30, 40, 20)
    lut = np.zeros(10, np.uint8)
    lut[[2, 5, 7, 9]] = [label("skin"), label("liver"), label("myocardium"), label("soft_tissue")]
    np.testing.assert_array_equal(v.labels, lut[np.transpose(data, (0, 2, 1))[:, :, ::-1]])
    liver = v.origin + np.argwhere(v.labels == label("liver")) * v.spacing
    # voxel i 4..11 with i → subject's left: those are the right-most columns → body x < 0
    assert liver[:, 0].mean() < 0
    # couch at the most posterior skin voxel, notch at k = 65 (z_ras = −30 mm)
    skin = v.origin + np.argwhere(v.labels == label("skin")) * v.spacing
    assert skin[:, 2].min() == pytest.approx(0.001, abs=1e-9)
    assert v.origin[1] + 0 * v.spacing[1] == pytest.approx(-0.1 + 0.03, abs=1e-9)
    assert s.heightmap.z.max() == pytest.approx(0.032, abs=1e-9)
    assert np.isnan(s.keypoints).all() and s.volumes_for("body") == [v]


def test_round_trip_export_import(tmp_path):
    rng = np.random.default_rng(0)
    lab = np.zeros((12, 14, 10), np.uint8)
    lab[1:11, 1:13, 0:8] = label("skin")
    lab[2:10, 2:12, 1:7] = rng.choice([label("liver"), label("fat"), label("bone")], size=(8, 10, 6))
    vol = LabelVolume(
        labels=lab, spacing=np.array([0.001, 0.0015, 0.002]), origin=np.array([-0.0055, -0.01, 0.001])
    )
    p = save_nifti(vol, tmp_path / "v.nii", tmp_path / "v.json")
    back = load_nifti_subject(p, tmp_path / "v.json", sternal_notch_ras_mm=(0, 0, 0)).coarse
    np.testing.assert_array_equal(back.labels, vol.labels)
    np.testing.assert_allclose(back.spacing, vol.spacing)
    np.testing.assert_allclose(back.origin, vol.origin, atol=1e-12)
    assert json.loads((tmp_path / "v.json").read_text())["tissues"][str(label("liver"))] == "liver"


def test_wrong_dimensions_raise(tmp_path):
    p, m = _write(tmp_path, np.zeros((4, 4, 4, 2), np.int16), np.eye(4), MAPPING)
    with pytest.raises(ValueError, match="3-D"):
        load_nifti_subject(p, m)


def test_unknown_labels_raise_naming_them(tmp_path):
    data = _phantom_map()
    data[5, 5, 5] = 42
    p, m = _write(tmp_path, data, np.eye(4), MAPPING)
    with pytest.raises(ValueError, match=r"\[42\]"):
        load_nifti_subject(p, m)
    p2, m2 = _write(
        tmp_path,
        _phantom_map(),
        np.eye(4),
        "classes: {2: skin, 9: spleeen}\ntissues: totalsegmentator\ndefault: soft_tissue\n",
    )
    s = load_nifti_subject(p2, m2)  # unmapped classes fall back to the default
    assert label("soft_tissue") in s.coarse.labels


def test_unknown_tissue_name_in_mapping_raises():
    with pytest.raises(UnknownNameError, match="livr"):
        load_label_mapping({"tissues": {"1": "livr"}})


def test_map_without_skin_raises(tmp_path):
    data = _phantom_map()
    data[data == 2] = 9
    p, m = _write(tmp_path, data, np.eye(4), MAPPING)
    with pytest.raises(DegenerateInputError, match="no skin"):
        load_nifti_subject(p, m)


def test_oblique_affine_and_fractional_labels_raise(tmp_path):
    c, s_ = np.cos(0.3), np.sin(0.3)
    A = np.array([[c, -s_, 0, 0], [s_, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    p, m = _write(tmp_path, _phantom_map(), A, MAPPING)
    with pytest.raises(ValueError, match="oblique"):
        load_nifti_subject(p, m)
    p, m = _write(tmp_path, _phantom_map().astype(np.float32) + 0.5, np.eye(4), MAPPING)
    with pytest.raises(ValueError, match="integer"):
        load_nifti_subject(p, m)


def test_skin_can_be_grown_over_a_map_without_one(tmp_path):
    data = _phantom_map()
    data[data == 2] = 9
    p, m = _write(tmp_path, data, np.diag([2.0, 2.0, 2.0, 1.0]), MAPPING)
    s = load_nifti_subject(p, m, skin_thickness=0.002)
    v = s.coarse
    skin = v.labels == label("skin")
    assert skin.any()
    # exactly the outermost voxel layer of the body became skin (2 mm = one voxel)
    body = v.labels > 0
    from scipy import ndimage

    inner = ndimage.binary_erosion(body)
    np.testing.assert_array_equal(skin, body & ~inner)
    with pytest.raises(ValueError, match="skin_thickness"):
        load_nifti_subject(p, m, skin_thickness=-1.0)
