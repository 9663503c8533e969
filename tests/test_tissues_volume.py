"""The shared tissue table and the LabelVolume / HeightMap contract."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.anatomy.tissues import label, tissue_table
from rus_gym.anatomy.volume import HeightMap, LabelVolume
from rus_gym.errors import UnknownNameError


def test_table_has_sources_and_physical_values():
    tt = tissue_table()
    for t in tt.tissues.values():
        assert t.source.strip(), t.name
        assert 300 <= t.speed_of_sound <= 4200 and t.density > 0 and t.attenuation_db_cm_mhz >= 0
    # impedance is derived: Z = rho c, in MRayl soft tissue ~1.3–1.8, bone ~ 6–7
    assert 1.3e6 < tt.by_name["fat"].impedance < tt.by_name["muscle"].impedance < 1.8e6
    assert tt.impedance[label("bone")] > 6e6
    assert tt.impedance[label("air")] < 1e3
    assert tt.impedance[label("liver")] == pytest.approx(1585 * 1079)


def test_unknown_tissue_suggests():
    with pytest.raises(UnknownNameError, match="did you mean 'liver'"):
        label("livre")


def test_label_volume_sampling_and_bounds():
    lab = np.zeros((4, 5, 6), np.uint8)
    lab[2, 3, 4] = 10
    vol = LabelVolume(lab, spacing=np.array([0.001, 0.002, 0.003]), origin=np.array([0.1, 0.2, 0.3]))
    p = vol.origin + np.array([2, 3, 4]) * vol.spacing
    assert vol.sample(p[None])[0] == 10
    assert vol.sample(np.array([[5.0, 5.0, 5.0]]), outside=7)[0] == 7
    assert vol.contains(np.array([vol.extent[1]]))[0]
    with pytest.raises(ValueError, match="uint8"):
        LabelVolume(lab.astype(np.int16), np.ones(3), np.zeros(3))
    with pytest.raises(ValueError, match="spacing"):
        LabelVolume(lab, np.array([0.001, 0.0, 0.001]), np.zeros(3))


def test_heightmap_bilinear_and_normals():
    x = np.linspace(-0.2, 0.2, 41)
    y = np.linspace(-0.3, 0.3, 61)
    X, Y = np.meshgrid(x, y)
    z = 0.1 + 0.5 * X  # a plane of slope 0.5 in x
    hm = HeightMap(z, x0=-0.2, y0=-0.3, dx=0.01, dy=0.01)
    assert hm.height_at(0.015, 0.0) == pytest.approx(0.1075)
    n = hm.normal_at(np.array([0.0]), np.array([0.0]))[0]
    np.testing.assert_allclose(n, np.array([-0.5, 0.0, 1.0]) / np.sqrt(1.25), atol=1e-9)
    assert hm.height_at(1.0, 0.0) == 0.0
    with pytest.raises(ValueError, match="2-D"):
        HeightMap(np.zeros(5), 0, 0, 0.01, 0.01)
