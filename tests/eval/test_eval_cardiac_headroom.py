"""eval.cardiac_headroom: the oracle arithmetic on runs with known heart areas, and one short real run on a test
subject through the CLI (the law is the law, the tilt is held at the asked angle, the bounds are no worse than the
law, bad arguments are refused by name)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from eval.cardiac_headroom import LAW, Run, main, segment_oracle, summarise
from eval.headroom import parse_tilts
from rus_gym.anatomy import subject_ids


def _run(subject, policy, tilt, seg_sum, seg_n, force_rmse=0.5):
    area = float(np.sum(seg_sum) / np.sum(seg_n))
    return Run(subject, policy, tilt, area, 0.3, force_rmse, 0.0, tilt or (0.0, 0.0), int(np.sum(seg_n)), False,
               list(map(float, seg_sum)), list(map(int, seg_n)))


def test_segment_oracle_takes_the_most_heart_per_segment_at_the_laws_counts():
    law = _run(1, LAW, None, [0.2, 0.2], [1, 1])  # 0.2 in both halves
    a = _run(1, "tilt", (-15.0, 0.0), [0.4, 0.2], [1, 2])  # 0.4, then 0.1
    b = _run(1, "tilt", (0.0, 15.0), [0.1, 0.6], [1, 2])  # 0.1, then 0.3
    assert segment_oracle([law, a, b], law) == pytest.approx((0.4 + 0.3) / 2)
    assert segment_oracle([law], law) == pytest.approx(law.heart_area)
    s = summarise([law, a, b])
    assert s["law"]["heart_area"] == pytest.approx(0.2)
    assert s["segment_oracle"]["vs_law"] == pytest.approx(0.35 / 0.2 - 1.0)
    # b sees 0.7 / 3 = 0.233 over its episode, a 0.2: the hindsight best is b's, the best constant too
    assert s["hindsight_best"]["heart_area"] == pytest.approx(0.7 / 3)
    assert s["best_constant"]["tilt_deg"] == [0.0, 15.0]
    assert [r["tilt_deg"] for r in s["tilts"]] == [[-15.0, 0.0], [0.0, 15.0]]
    assert [r["policy"] for r in s["policies"]] == [LAW]


def test_ratios_are_of_means_over_subjects_and_the_law_bounds_the_hindsight_from_below():
    runs = [_run(1, LAW, None, [0.1], [1]), _run(1, "tilt", (5.0, 0.0), [0.05], [1]),
            _run(2, LAW, None, [0.3], [1]), _run(2, "tilt", (5.0, 0.0), [0.5], [1])]
    s = summarise(runs)
    assert s["tilts"][0]["vs_law"] == pytest.approx(0.275 / 0.2 - 1.0)
    # subject 1 keeps the law (0.1 > 0.05), subject 2 takes the tilt
    assert s["hindsight_best"]["heart_area"] == pytest.approx(0.3)
    with pytest.raises(ValueError, match="no isc_admittance run"):
        summarise(runs[1:2])


def test_parse_tilts_is_shared_and_adds_upright():
    assert parse_tilts("-15:-15") == [(0.0, 0.0), (-15.0, -15.0)]


def test_cli_on_a_test_subject(tmp_path, capsys):
    sid = subject_ids("test")[0]
    rc = main(["--subjects", str(sid), "--tilts=-15:-15", "--segments", "4", "--policies", "admittance",
               "--out", str(tmp_path)])
    assert rc == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    runs = doc["runs"]
    assert [(r["policy"], r["tilt"]) for r in runs] == [(LAW, None), ("admittance", None), ("tilt", [0.0, 0.0]),
                                                         ("tilt", [-15.0, -15.0])]
    law, adm, up, corner = runs
    # the tilts are held: upright stays upright (the ISC's increment cancelled); out of plane (no ISC) the corner
    # is reached within a few steps at 2°/step and held; in plane the residual action can only cancel an ISC
    # increment at its full step, so the tilt is pushed toward −15° but not held there
    assert np.allclose(up["tilt_deg_mean"], 0.0, atol=1e-6) and up["at_tilt_limit"] == 0.0
    assert corner["tilt_deg_mean"][1] < -14.0 and corner["at_tilt_limit"] > 0.9
    assert corner["tilt_deg_mean"][0] < law["tilt_deg_mean"][0] - 3.0
    assert law["tilt_deg_mean"][0] != 0.0  # the law's ISC steers in plane; the held upright does not
    assert len({r["steps"] for r in runs}) == 1 and len({tuple(r["seg_n"]) for r in runs}) == 1
    s = doc["summary"]
    assert s["law"]["heart_area"] == law["heart_area"] and s["policies"][1]["policy"] == "admittance"
    assert s["segment_oracle"]["vs_law"] >= s["hindsight_best"]["vs_law"] - 1e-12 >= -1e-12
    assert corner["heart_area"] != up["heart_area"]  # the tilt changed what the frames show
    assert "per-segment oracle (4 segments)" in (tmp_path / "headroom.md").read_text()
    assert main(["--subjects", str(sid), "--tilts", "20:0", "--out", str(tmp_path / "x")]) == 2
    assert "beyond the env's max_tilt_deg 15" in capsys.readouterr().err
    assert main(["--subjects", str(sid), "--policies", "nope", "--tilts", "5:0", "--out", str(tmp_path / "y")]) == 2
    assert "nope" in capsys.readouterr().err
    assert main(["--subjects", str(sid), "--env-kwargs", "obs_mode:image", "--out", str(tmp_path / "z")]) == 2
    assert "set by this command" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_absolute_mode_holds_both_tilts(tmp_path):
    sid = subject_ids("test")[0]
    assert main(["--subjects", str(sid), "--tilts=-15:-15", "--segments", "2", "--env-kwargs",
                 "action_mode:absolute", "--out", str(tmp_path)]) == 0
    law, up, corner = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert law["policy"] == LAW and np.allclose(up["tilt_deg_mean"], 0.0, atol=1e-6)
    assert max(corner["tilt_deg_mean"]) < -14.0  # both reached at 2°/step and held
    assert corner["force_rmse"] < 2.0  # the admittance's Δz applied by hand keeps the force
