"""eval.muscle_headroom: the oracle arithmetic on runs with known errors, the tilt parser, and one short real run on
the simple phantom through the CLI (the law's row is the law, the bounds are no worse than the law, the tilt is
held at the asked angle)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eval.muscle_headroom import Run, main, parse_tilts, segment_oracle, summarise


def _run(subject, tilt, seg_sq, seg_n):
    n = np.asarray(seg_n, float)
    rmse = float(np.sqrt(np.sum(seg_sq) / n.sum()))
    return Run(subject, tilt, rmse, 0.1, 0.3, 10.0, False, list(map(float, seg_sq)), list(map(int, seg_n)))


def test_segment_oracle_takes_the_best_mean_square_per_segment_at_the_laws_counts():
    law = _run(1, (0.0, 0.0), [4.0, 4.0], [1, 1])  # mean square 4 in both segments
    a = _run(1, (8.0, 0.0), [1.0, 18.0], [1, 2])  # 1 in the first, 9 in the second
    b = _run(1, (0.0, 8.0), [9.0, 2.0], [1, 2])  # 9, then 1
    assert segment_oracle([law, a, b], law) == pytest.approx(1.0)  # (1·1 + 1·1) / 2
    assert segment_oracle([law], law) == pytest.approx(law.rmse)
    s = summarise([law, a, b])
    assert s["segment_oracle_vs_law"]["mean"] == pytest.approx(1.0 / 2.0 - 1.0)
    assert s["hindsight_best_vs_law"]["mean"] == pytest.approx(min(a.rmse, b.rmse) / law.rmse - 1.0)
    assert [r["tilt_deg"] for r in s["rows"]] == [[0.0, 0.0], [0.0, 8.0], [8.0, 0.0]]
    assert s["no_compression_vs_law"] is None


def test_parse_tilts_adds_the_law_and_names_bad_items():
    assert parse_tilts("8:0, 0:-4") == [(0.0, 0.0), (8.0, 0.0), (0.0, -4.0)]
    with pytest.raises(ValueError, match="'8'"):
        parse_tilts("8")
    with pytest.raises(ValueError, match="not finite"):
        parse_tilts("nan:0")


def test_cli_on_the_simple_phantom(tmp_path, capsys):
    rc = main(["--subjects", "arus_simple", "--tilts", "8:0", "--segments", "4", "--env-kwargs", "scan_speed:0.03",
               "--out", str(tmp_path)])
    assert rc == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    runs = doc["runs"]
    assert [r["tilt"] for r in runs] == [[0.0, 0.0], [8.0, 0.0], None]  # the law, the tilt, the floor
    law = runs[0]
    s = doc["summary"]
    assert s["rows"][0]["rmse_vs_law"] == 0.0
    assert s["segment_oracle_vs_law"]["mean"] <= 1e-12 and s["hindsight_best_vs_law"]["mean"] <= 0.0
    assert runs[1]["rmse"] != law["rmse"]  # the tilt changed the frames
    assert runs[2]["rmse"] < law["rmse"]  # without compression the surfaces are nearer the truth
    assert sum(law["seg_n"]) > 0 and np.sqrt(sum(law["seg_sq"]) / sum(law["seg_n"])) == pytest.approx(law["rmse"])
    assert "per-segment oracle" in (tmp_path / "headroom.md").read_text()
    assert main(["--subjects", "arus_simple", "--tilts", "20:0", "--out", str(tmp_path / "x")]) == 2
    assert "beyond the env's max_tilt_deg 15" in capsys.readouterr().err
