"""eval.paper arus (#17): the quick configuration end to end, the results.json schema, Fig. 12, and rows against
direct computations."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eval.paper import PAPERS
from eval.paper.__main__ import main
from eval.paper.arus import (
    CONFIGS,
    HEAT_MAP,
    MARKER_DISTANCE,
    PAPER_TABLE_I,
    ROBOT_NOISE,
    _weights_arg,
    episode_segmentation,
    marker_error_mm,
    segmentation_rows,
)
from rus_gym.errors import UnknownNameError
from rus_gym.geometry import rotation_about, transform


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("arus")
    assert main(["arus", "--out", str(out), "--arus-quick"]) == 0
    return out, json.loads((out / "results.json").read_text())


def _row(doc, start):
    rows = [r for r in doc["rows"] if r["metric"].startswith(start)]
    assert len(rows) == 1, [r["metric"] for r in doc["rows"] if start[:20] in r["metric"]]
    return rows[0]


def test_registered():
    assert PAPERS["arus"] == "eval.paper.arus"


def test_schema_and_heat_map(quick):
    out, doc = quick
    assert set(doc) == {"paper", "commit", "rows", "setup", "diagnostics"} and doc["paper"] == "arus"
    assert doc["setup"]["quick"] is True and doc["setup"]["tolerances"]["absolute"] == 0.5
    for r in doc["rows"]:
        assert set(r) == {"metric", "ours", "paper", "relation", "unit", "holds"}
        assert isinstance(r["paper"], float) and isinstance(r["holds"], bool)
        assert r["ours"] is None or np.isfinite(r["ours"])
        assert r["holds"] is False or r["ours"] is not None  # no value never holds
    # Table I: six figures per configuration, then the two findings
    for cfg in CONFIGS:
        assert sum(r["metric"].startswith(f"Table I, {cfg} VS") for r in doc["rows"]) == 6
    t = _row(doc, "Table I, both VS (hybrid_pi_both, label_noise segmentation): execution time")
    assert t["paper"] == PAPER_TABLE_I["both"]["execution_time"]
    assert len([r for r in doc["rows"] if r["metric"].startswith("Table I finding")]) == 2
    png = (out / HEAT_MAP).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    assert not list(out.glob(".tmp-*"))
    md = (out / "results.md").read_text()
    assert "| metric | ours | relation | paper | unit | holds |" in md and "eval.paper arus" in md


def test_rows_match_the_episodes(quick):
    _, doc = quick
    d = doc["diagnostics"]["table_i"]
    for cfg in CONFIGS:
        f = d[cfg]["final"]
        assert d[cfg]["steps"] > 50 and not d[cfg]["terminated"]
        mean = _row(doc, f"Table I, {cfg} VS ({CONFIGS[cfg]}, label_noise segmentation): force mean")
        assert mean["ours"] == pytest.approx(f["final_force_mean"])
        pos = _row(doc, f"Table I, {cfg} VS ({CONFIGS[cfg]}, label_noise segmentation): position RMSE")
        assert pos["ours"] == pytest.approx(f["final_position_rmse"] * 1e3) and pos["unit"] == "mm"
    # the law holds f_dz = 3 N on the simple phantom
    assert doc["setup"]["episode_segmentation"] == {"arus_simple": "label_noise", "arus_realistic": "label_noise"}
    f_mean = _row(doc, "simple phantom (III-A, hybrid_pi, label_noise segmentation): force mean")
    assert f_mean["ours"] == pytest.approx(3.0, abs=0.3)
    gain = _row(doc, "Table I finding (label_noise segmentation), VS does not improve")
    rec = [d[c]["final"]["final_reconstruction_rmse"] for c in CONFIGS]
    assert gain["ours"] == pytest.approx(100 * (rec[0] - min(rec[1:])) / rec[0]) and gain["unit"] == "%"


def test_handeye_row_against_direct_computation(quick):
    from rus_gym.pipeline.arus import calibrate_hand_eye, simulate_handeye_views

    _, doc = quick
    setup = doc["setup"]
    v = simulate_handeye_views(setup["handeye_views"], pixel_noise=setup["pixel_noise_px"],
                               robot_noise_mm=ROBOT_NOISE[0], robot_noise_deg=ROBOT_NOISE[1], seed=setup["seed"])
    X = calibrate_hand_eye(v.R_gripper2base, v.t_gripper2base, v.R_target2cam, v.t_target2cam, method="park")
    p = np.array([0.0, 0.0, MARKER_DISTANCE, 1.0])
    direct = np.linalg.norm((X @ p - v.T_flange_camera @ p)[:3]) * 1e3
    row = _row(doc, "hand-eye (park)")
    assert row["ours"] == pytest.approx(direct, rel=1e-9) and row["holds"] == (direct <= 2.0)
    assert 0.0 < direct < 5.0


def test_us_calibration_rows(quick):
    _, doc = quick
    cal = doc["diagnostics"]["us_calibration"]
    low, high = cal["default"], cal["paper-like"]
    rows = [r for r in doc["rows"] if r["metric"].startswith("US calibration, default") and "RMSE" in r["metric"]]
    assert rows[0]["ours"] == pytest.approx(low["rmse_mm"]) and rows[0]["paper"] == 2.75
    # more out-of-plane scatter and flange error give a larger residual
    assert high["rmse_mm"] > 3 * low["rmse_mm"] and low["rmse_mm"] < 1.0


def test_marker_error_known_offsets():
    T = transform(np.eye(3), [0.01, 0.02, 0.03])
    assert marker_error_mm(T, T) == 0.0
    assert marker_error_mm(transform(np.eye(3), [0.011, 0.02, 0.03]), T) == pytest.approx(1.0)
    R = rotation_about([1.0, 0.0, 0.0], 0.002)
    # a rotation θ about an axis through the camera moves the marker 2 d sin(θ/2)
    assert marker_error_mm(transform(R, [0, 0, 0]), np.eye(4)) == pytest.approx(
        2 * MARKER_DISTANCE * np.sin(0.001) * 1e3)


def test_missing_weights_give_rows_without_values(monkeypatch, tmp_path):
    import rus_gym.segmentation.segmenter as segmenter

    monkeypatch.setattr(segmenter, "WEIGHTS_DIR", tmp_path)  # no shipped weights at all
    rows, diag = segmentation_rows("arus_realistic", 1, 2)
    assert len(rows) == 12 and diag["weights"] is None and "arus_realistic" in diag["error"]
    for r in rows:
        j = r.as_json()
        assert j["ours"] is None and j["holds"] is False and "not measured: no weights" in j["metric"]


def test_episode_segmentation(monkeypatch, tmp_path):
    import rus_gym.segmentation.segmenter as segmenter

    assert episode_segmentation("label_noise", "arus_simple") == "label_noise"
    monkeypatch.setattr(segmenter, "WEIGHTS_DIR", tmp_path)
    assert episode_segmentation("auto", "arus_realistic") == "label_noise"
    with pytest.raises(FileNotFoundError, match="arus_realistic"):
        episode_segmentation("unet", "arus_realistic")
    (tmp_path / "arus_realistic_fast.pt").write_bytes(b"x")
    assert episode_segmentation("auto", "arus_realistic") == "unet"
    with pytest.raises(UnknownNameError):
        episode_segmentation("otsu", "arus_simple")


def test_bad_arguments(tmp_path):
    with pytest.raises(UnknownNameError):
        _weights_arg(["nosuch=w.pt"])
    with pytest.raises(ValueError, match="TASK=FILE"):
        _weights_arg(["forearm"])
    assert _weights_arg(["forearm=w.pt"]) == {"forearm": "w.pt"}
    with pytest.raises(ValueError, match="arus-scan-speed"):
        main(["arus", "--out", str(tmp_path), "--arus-scan-speed", "-1"])
    assert not (tmp_path / "results.json").exists()
