import json

import numpy as np
import pytest

from eval.paper.__main__ import main
from eval.paper._common import Row, markdown_table, write_results
from eval.paper.tang2024 import (
    PAPER_KEYPOINT_DEVIATION_MM,
    camera_rows,
    fit_rows,
)
from rus_gym.errors import UnknownNameError
from rus_gym.geometry import rotation_about, transform


def test_row_relations():
    assert Row("a", 1.0, 2.0, "<=", "mm").holds
    assert not Row("a", 3.0, 2.0, "<=", "mm").holds
    assert Row("a", 3.0, 2.0, ">=", "mm").holds
    assert Row("a", 2.5, 2.0, "~", "mm").holds and not Row("a", 3.5, 2.0, "~", "mm").holds
    assert not Row("a", 1.0, None, "<=", "mm").holds
    assert not Row("a", float("nan"), 1.0, "<=", "mm").holds
    with pytest.raises(UnknownNameError):
        Row("a", 1.0, 1.0, "<", "mm")


def test_camera_rows_from_known_spread():
    rng = np.random.default_rng(0)
    base = np.array([[0.17, 0, 0.9], [-0.17, 0, 0.9], [0.1, -0.5, 0.9], [-0.1, -0.5, 0.9]])
    kp = base + rng.normal(0, 0.0005, (20, 4, 3))
    kp[7, 2] += [0.004, 0.0, 0.0]  # one outlier on keypoint C
    T0 = transform(rotation_about([1, 0, 0], np.pi), [0.0, -0.25, 1.57])
    sign = [1 if i % 2 else -1 for i in range(20)]
    poses = np.stack([T0 @ transform(rotation_about([0, 0, 1], 0.01 * s), [0.001 * s, 0, 0]) for s in sign])
    rows = camera_rows(kp, poses)
    assert len(rows) == 10
    c = next(r for r in rows if "keypoint C" in r.metric)
    assert c.ours == pytest.approx(4.0, abs=0.6) and not c.holds
    a = next(r for r in rows if "keypoint A" in r.metric)
    assert a.ours < 2.36 and a.holds and a.paper == PAPER_KEYPOINT_DEVIATION_MM[0]
    x = next(r for r in rows if r.metric.endswith("camera x"))
    assert x.ours == pytest.approx(1.0, rel=1e-6) and x.unit == "mm"
    rz = next(r for r in rows if r.metric.endswith("camera rz"))
    assert rz.ours == pytest.approx(np.rad2deg(0.01), rel=1e-6)  # rx ~ 180° wraps; rz spread measured
    rx = next(r for r in rows if r.metric.endswith("camera rx"))
    assert rx.ours < 1e-6  # no spurious 360° spread at the ±180° wrap


def test_fit_rows_units():
    rows = fit_rows(np.array([1e-7, 2e-7]), np.array([3e-4, 4e-4]), np.array([1e-3, 1.5e-3]))
    assert [r.unit for r in rows] == ["mm^2", "mm", "mm"]
    assert rows[0].ours == pytest.approx(0.2) and rows[0].holds
    assert rows[1].ours == pytest.approx(0.4) and rows[1].holds
    assert rows[2].ours == pytest.approx(1.5) and not rows[2].holds


def test_write_results_contract(tmp_path):
    rows = [Row("m1", 1.0, 2.0, "<=", "mm"), Row("m2", 5.0, None, "~", "deg")]
    p = write_results(tmp_path / "out", "tang2024", rows, notes="hello", extra={"setup": {"a": 1}})
    doc = json.loads(p.read_text())
    assert set(doc) == {"paper", "commit", "rows", "setup"} and doc["paper"] == "tang2024"
    assert isinstance(doc["commit"], str) and doc["commit"]
    assert doc["rows"][0] == {"metric": "m1", "ours": 1.0, "paper": 2.0, "relation": "<=", "unit": "mm",
                              "holds": True}
    assert doc["rows"][1]["paper"] is None and doc["rows"][1]["holds"] is False
    md = (tmp_path / "out" / "results.md").read_text()
    assert "| m1 | 1 | <= | 2 | mm | yes |" in md and "hello" in md
    assert not list((tmp_path / "out").glob(".*.tmp"))
    assert "| m2 | 5 | ~ | – | deg | no |" in markdown_table("x", rows)


def test_main_rejects_unknown_paper(tmp_path, capsys):
    assert main(["tang2042", "--out", str(tmp_path)]) == 2
    assert "tang2024" in capsys.readouterr().err


@pytest.mark.slow
def test_tang2024_end_to_end(tmp_path):
    """The real experiment on a virtual subject with 2 trials (~30 s): rows present, finite, contract kept."""
    assert main(["tang2024", "--out", str(tmp_path), "--trials", "2"]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["paper"] == "tang2024" and len(doc["rows"]) == 13
    assert all(r["ours"] is not None and r["ours"] >= 0 for r in doc["rows"])
    assert doc["diagnostics"]["converged_fraction"] == 1.0
