import json

import numpy as np
import pytest

from eval.paper.__main__ import main
from eval.paper._common import Row, markdown_table, write_results
from eval.paper.tang2024 import (
    ISC_FIGURE,
    PAPER_ISC,
    PAPER_KEYPOINT_DEVIATION_MM,
    IscTrace,
    camera_rows,
    fit_rows,
    isc_figure_png,
    isc_marker,
    isc_rows,
)
from rus_gym.errors import DegenerateInputError, UnknownNameError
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
    assert main(["tang2024", "--out", str(tmp_path), "--trials", "2", "--experiments", "camera"]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["paper"] == "tang2024" and len(doc["rows"]) == 13
    assert all(r["ours"] is not None and r["ours"] >= 0 for r in doc["rows"])
    assert doc["diagnostics"]["converged_fraction"] == 1.0


def _trace(policy, phi_deg, mu0, path_index=None, terminated=False):
    n = len(phi_deg)
    return IscTrace(
        policy=policy,
        progress=np.linspace(0.0, 1.0, n),
        steering_angle=np.deg2rad(np.asarray(phi_deg, dtype=float)),
        mu0=np.asarray(mu0, dtype=float),
        path_index=np.asarray(path_index if path_index is not None else [0] * n),
        force=np.full(n, 5.0),
        terminated=terminated,
    )


def test_isc_rows_from_known_traces():
    on = _trace("isc_admittance", [0.0, 1.0, 0.0, 1.0, 0.0], [0.30, 0.30, 0.30, 0.30, 0.30], [0, 0, 1, 1, 1])
    off = _trace("admittance", [0.0, 4.0, 8.0, -2.0, 0.0], [0.30, 0.28, 0.25, 0.29, 0.30], [0, 0, 1, 1, 1])
    assert isc_marker(on, off) == 2
    rows = isc_rows(on, off)
    assert len(rows) == 5 and all("2 paths, 5 frames" in r.metric for r in rows)
    assert all("|" not in r.metric for r in rows)  # a pipe would split the markdown table's cell
    mean_mu, mu_mark, mean_phi, dphi_mark, smooth = rows
    assert mean_mu.ours == pytest.approx(0.016) and mean_mu.holds and mean_mu.relation == ">="
    assert mu_mark.ours == pytest.approx(0.05) and mu_mark.paper == PAPER_ISC["mu0_at_marker"] and mu_mark.holds
    assert mean_phi.ours == pytest.approx(0.4 - 2.8) and mean_phi.holds and mean_phi.unit == "deg"
    assert dphi_mark.ours == pytest.approx(8.0) and dphi_mark.paper == 39.5 and not dphi_mark.holds
    assert smooth.ours == pytest.approx(1.0 - 5.0) and smooth.holds


def test_isc_rows_compare_common_steps_only():
    on = _trace("isc_admittance", [0.0, 1.0, 2.0], [0.3, 0.3, 0.3])
    off = _trace("admittance", [0.0, 1.0, 2.0, 30.0], [0.3, 0.3, 0.3, 0.0], terminated=False)
    off = IscTrace(**{**off.__dict__, "progress": np.array([0.0, 0.5, 1.0, 1.0])})
    rows = isc_rows(on, off)
    assert rows[3].ours == 0.0 and "3 frames" in rows[0].metric
    shifted = IscTrace(**{**off.__dict__, "progress": off.progress + 0.1})
    with pytest.raises(DegenerateInputError):
        isc_rows(on, shifted)
    with pytest.raises(DegenerateInputError):
        isc_rows(_trace("isc_admittance", [0.0], [0.3]), off)


def test_isc_figure_is_png():
    on = _trace("isc_admittance", [0.0, 1.0, 0.0, 1.0], [0.3] * 4, [0, 0, 1, 1])
    off = _trace("admittance", [0.0, 4.0, 8.0, -2.0], [0.2] * 4, [0, 0, 1, 1])
    assert isc_figure_png(on, off)[:8] == b"\x89PNG\r\n\x1a\n"


def _md_cells(md):
    rows = {}
    for line in md.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 6 and cells[0] != "metric":
            rows[cells[0]] = cells
    return rows


def test_tang2024_isc_short_scan(tmp_path):
    """The real ISC on/off experiment on one path, 150 steps: rows' schema, markdown = json, plot linked."""
    out = tmp_path / "out"
    argv = ["tang2024", "--out", str(out), "--experiments", "isc", "--isc-paths", "one", "--isc-max-steps", "150"]
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    assert doc["paper"] == "tang2024" and isinstance(doc["commit"], str)
    assert len(doc["rows"]) == 5
    for r in doc["rows"]:
        assert set(r) == {"metric", "ours", "paper", "relation", "unit", "holds"}
        assert r["relation"] in ("<=", ">=", "~") and isinstance(r["holds"], bool)
        assert isinstance(r["ours"], float) and np.isfinite(r["ours"]) and isinstance(r["paper"], float)
    assert doc["rows"][3]["ours"] >= 0.0
    md = (out / "results.md").read_text()
    cells = _md_cells(md)
    assert len(cells) == 5
    for r in doc["rows"]:
        c = cells[r["metric"]]
        assert c[1] == f"{r['ours']:.3g}" and c[2] == r["relation"] and c[3] == f"{r['paper']:.3g}"
        assert c[4] == r["unit"] and c[5] == ("yes" if r["holds"] else "no")
    assert f"]({ISC_FIGURE})" in md
    assert (out / ISC_FIGURE).read_bytes()[:4] == b"\x89PNG"
    assert not list(out.glob(".*.tmp"))
    isc = doc["diagnostics"]["isc"]
    assert isc["enabled"]["steps"] == isc["disabled"]["steps"] == isc["common_steps"] == 150
    assert doc["setup"]["experiments"] == ["isc"] and doc["setup"]["isc_paths"] == "one"


def test_main_rejects_unknown_experiment(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["tang2024", "--out", str(tmp_path), "--experiments", "isc,camra"])
    assert "camera" in capsys.readouterr().err


@pytest.mark.slow
def test_tang2024_isc_all_paths(tmp_path):
    """Both full scans of all eight paths (~30 s): every path visited to the end, rows finite."""
    assert main(["tang2024", "--out", str(tmp_path), "--experiments", "isc"]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert len(doc["rows"]) == 5 and all(np.isfinite(r["ours"]) for r in doc["rows"])
    isc = doc["diagnostics"]["isc"]
    for mode in ("enabled", "disabled"):
        assert isc[mode]["final_progress"] == pytest.approx(1.0) and not isc[mode]["terminated"]
    assert all("8 paths" in r["metric"] for r in doc["rows"])
