from __future__ import annotations

import numpy as np
import pytest

from rus_gym.anatomy.__main__ import main
from rus_gym.anatomy.atlas import ATLAS_STRUCTURES, Atlas, atlas


def test_cli_show_writes_a_png(tmp_path):
    out = tmp_path / "fig.png"
    assert main(["show", "3", "--out", str(out), "--dpi", "40"]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 5000


def test_cli_show_phantom_and_errors(tmp_path, capsys):
    out = tmp_path / "p.png"
    assert main(["show", "arus_forearm_realistic", "--out", str(out), "--dpi", "40"]) == 0
    assert out.exists()
    assert main(["show", "no_such_phantom", "--out", str(out)]) == 2
    assert "not known" in capsys.readouterr().err
    assert main(["params", "5"]) == 0
    assert "height_mm" in capsys.readouterr().out


def test_atlas_point_clouds_and_lut(tmp_path):
    a = atlas()
    assert set(a.organs) == set(ATLAS_STRUCTURES)
    for name, pts in a.organs.items():
        assert pts.ndim == 2 and pts.shape[1] == 3 and len(pts) > 20, name
    assert a.organs["liver"][:, 0].mean() < 0 < a.organs["heart"][:, 0].mean()
    assert a.organs["kidney_left"][:, 0].min() > 0 > a.organs["kidney_right"][:, 0].max()
    assert np.isfinite(a.keypoints).all() and a.base_pose_lut == {}
    b = a.with_base_pose("liver", [0.4, -0.3, 1.2])
    assert a.base_pose_lut == {} and np.allclose(b.base_pose_lut["liver"], [0.4, -0.3, 1.2])
    with pytest.raises(ValueError, match="pose"):
        a.with_base_pose("liver", [1.0, 2.0])
    p = b.save(tmp_path / "atlas.npz")
    c = Atlas.load(p)
    assert np.array_equal(c.organs["heart"], b.organs["heart"])
    assert np.allclose(c.base_pose_lut["liver"], [0.4, -0.3, 1.2])
