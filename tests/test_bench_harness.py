"""The bench harness writes JSON of the documented shape and computes ratios against references."""

from __future__ import annotations

import json
import sys

import pytest

from rus_gym import bench
from rus_gym.bench import __main__ as bench_main


@pytest.fixture
def fake_benchmarks(monkeypatch):
    reg: dict[str, bench.Benchmark] = {}
    monkeypatch.setattr(bench, "_REGISTRY", reg)
    monkeypatch.setattr(bench_main, "discover", lambda: [])

    @bench.register("fake.frames_per_s", unit="1/s")
    def _fast() -> bench.Result:
        """A benchmark with a reference."""
        return bench.Result(1234.5, bench.Reference("ref.impl", 0.5, "1/s"), extra={"note": "x"})

    @bench.register("fake.size_mb", unit="MB")
    def _size() -> float:
        return 42.0

    @bench.register("other.broken", unit="s")
    def _broken() -> float:
        raise RuntimeError("boom")

    return reg


def test_json_shape(tmp_path, fake_benchmarks, monkeypatch):
    out = tmp_path / "b.json"
    monkeypatch.setattr(sys, "argv", ["x"])
    assert bench_main.main(["--only", "fake.", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc) == {"machine", "results"}
    assert set(doc["machine"]) == {"cpu", "cores", "python", "commit"}
    assert isinstance(doc["machine"]["cores"], int)
    rows = {r["name"]: r for r in doc["results"]}
    assert set(rows) == {"fake.frames_per_s", "fake.size_mb"}
    fast = rows["fake.frames_per_s"]
    assert fast["reference"] == {"name": "ref.impl", "value": 0.5, "unit": "1/s"}
    assert fast["ratio"] == pytest.approx(2469.0)
    assert rows["fake.size_mb"]["reference"] is None and rows["fake.size_mb"]["ratio"] is None


def test_failing_benchmark_is_reported_and_others_run(fake_benchmarks, capsys):
    assert bench_main.main([]) == 1
    err = capsys.readouterr()
    assert "other.broken" in err.err and "fake.size_mb = 42" in err.out


def test_unknown_prefix_is_an_error(fake_benchmarks):
    assert bench_main.main(["--only", "nothing."]) == 2


def test_median_time_runs_warmup_and_repeats():
    calls = []
    t = bench.median_time(lambda: calls.append(1), warmup=3, repeat=5, number=2)
    assert len(calls) == 3 + 5 * 2 and t >= 0


def test_duplicate_name_rejected(fake_benchmarks):
    with pytest.raises(ValueError, match="registered twice"):
        bench.register("fake.size_mb", unit="MB")(lambda: 1.0)
