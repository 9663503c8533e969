"""eval.compare end to end on the toy envs: results.json schema, report numbers, atomicity, the CLI."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from eval_toyenvs import TrackPolicy

from eval import compare
from eval import report as rp
from eval.compare import (
    main,
    parse_env_kwargs,
    parse_policies,
    policy_label,
    resolve_policy,
    resolve_subjects,
    run_compare,
)
from eval.compare_report import display_unit
from rus_gym.errors import UnknownNameError

ROOT = Path(__file__).resolve().parents[2]
POLICIES = ["toy_zero", "toy_track", "toy_weak"]
FACTORIES = {"toy_weak": lambda env: TrackPolicy(env, gain=0.5)}
ARGS = {"subjects": "7,8", "episodes": 2, "seed": 3, "n_resamples": 500, "progress": False}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "report"
    html = run_compare("EvalToyRus-v0", POLICIES, out=out, policy_factories=FACTORIES, **ARGS)
    results = json.loads((out / "results.json").read_text())
    return out, html, results


# --------------------------------------------------------------------------------------------- schema


def _is_num_or_none(x) -> bool:
    return x is None or (isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x))


def _check_interval(ci, mean) -> None:
    assert isinstance(ci, list) and len(ci) == 2 and all(_is_num_or_none(v) for v in ci)
    if mean is not None:
        assert ci[0] <= mean <= ci[1]


def test_results_json_schema(run):
    out, html, r = run
    assert html == out / "report.html"
    assert {
        "schema_version",
        "created_utc",
        "env",
        "subjects_arg",
        "subjects",
        "seed",
        "seeds",
        "commit",
        "dirty",
        "baseline",
        "policies",
        "bootstrap",
        "episodes",
        "metrics",
        "summary",
        "comparisons",
        "per_subject",
        "units",
    } <= set(r)
    assert r["schema_version"] == 3
    # what the env declared: its key metrics (in order, first), their direction, every metric's unit
    assert [k["name"] for k in r["key_metrics"]] == ["mean_target_visibility", "force_rmse"]
    assert r["metrics"][:2] == ["mean_target_visibility", "force_rmse"]
    assert r["better"]["force_rmse"] == "lower" and r["better"]["mean_image_quality"] == "higher"
    assert r["env"]["id"] == "EvalToyRus-v0" and r["env"]["version"] == 0 and r["env"]["kwargs"] == {}
    assert isinstance(r["env"]["rus_gym_version"], str)
    assert r["subjects"] == [7, 8] and r["seeds"] == [3, 4] and r["seed"] == 3
    assert r["commit"] is None or re.fullmatch(r"[0-9a-f]{40}", r["commit"])
    assert r["baseline"] == "toy_zero"
    assert [p["name"] for p in r["policies"]] == POLICIES
    assert r["bootstrap"] == {"n_resamples": 500, "seed": 0, "confidence": 0.95}
    assert r["units"]["mean_force"] == "N" and r["units"]["mean_steering_angle"] == "rad"
    assert r["units"]["return"] == "" and set(r["units"]) == set(r["metrics"])
    metrics = r["metrics"]
    assert metrics[:5] == ["mean_target_visibility", "force_rmse", "return", "length", "terminated"]
    assert {
        "force_rmse",
        "mean_image_quality",
        "mean_steering_angle",
        "mean_force",
        "mean_reward_quality",
        "mean_progress",
        "mean_mu0",
    } <= set(metrics)
    assert "mean_subject" not in metrics and "mean_label" not in metrics and "mean_nan_signal" not in metrics
    for name in POLICIES:
        eps = r["episodes"][name]
        assert [(e["subject"], e["seed"]) for e in eps] == [(7, 3), (7, 4), (8, 3), (8, 4)]
        for e in eps:
            assert set(e["metrics"]) == set(metrics) and all(
                _is_num_or_none(v) for v in e["metrics"].values()
            )
        for m in metrics:
            s = r["summary"][name][m]
            assert set(s) == {"mean", "ci95", "n"} and _is_num_or_none(s["mean"]) and s["n"] == 4
            _check_interval(s["ci95"], s["mean"])
            assert s["mean"] == pytest.approx(np.mean([e["metrics"][m] for e in eps]))
        assert set(r["per_subject"][name]) == {"7", "8"}
    comps = r["comparisons"]
    assert len(comps) == 2 * len(metrics)
    for c in comps:
        assert {"policy", "baseline", "metric", "diff_mean", "ci95"} <= set(c)
        assert c["baseline"] == "toy_zero" and c["policy"] in POLICIES[1:] and c["metric"] in metrics
        assert c["paired"] is True and c["n"] == 4
        _check_interval(c["ci95"], c["diff_mean"])
        expect = np.mean(
            [
                a["metrics"][c["metric"]] - b["metrics"][c["metric"]]
                for a, b in zip(r["episodes"][c["policy"]], r["episodes"]["toy_zero"])
            ]
        )
        assert c["diff_mean"] == pytest.approx(expect)


def test_the_steering_policy_beats_no_steering(run):
    r = run[2]
    comp = {(c["policy"], c["metric"]): c for c in r["comparisons"]}
    c = comp[("toy_track", "mean_image_quality")]
    assert c["diff_mean"] > 0 and c["ci95"][0] > 0
    assert comp[("toy_track", "length")]["diff_mean"] == 0.0


def test_report_files_exist_and_nothing_else_is_left(run):
    out = run[0]
    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert {
        "results.json",
        "report.md",
        "report.html",
        rp.MARKER_FILE,
        "figures/headline.png",
        "figures/along_path.png",
        "figures/force.png",
        "figures/montage.png",
        "figures/paths_3d.png",
    } == names
    assert sorted(p.name for p in out.parent.iterdir()) == ["report"]
    md = (out / "report.md").read_text()
    assert "over the body surface" in md and "step 0" not in md  # frame titles live in the image
    assert "## Notes" not in md  # every figure could be drawn


# ------------------------------------------------------------------------------- report.md == results.json


def _md_tables(md: str) -> dict[str, tuple[list[str], list[list[str]]]]:
    """caption → (header, rows) of every captioned markdown table."""
    tables: dict[str, tuple[list[str], list[list[str]]]] = {}
    lines = md.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("|"):
            block = []
            while i < len(lines) and lines[i].startswith("|"):
                block.append([c.strip() for c in lines[i].strip().strip("|").split(" | ")])
                i += 1
            caption = next(l for l in reversed(lines[: i - len(block)]) if l.strip()).strip("*")
            tables[caption] = (block[0], block[2:])
        i += 1
    return tables


NUM = r"[+-]?(?:\d+\.?\d*(?:e[+-]?\d+)?)"


def _estimate(cell: str) -> tuple[float, float, float]:
    m = re.fullmatch(rf"({NUM}) \[({NUM}), ({NUM})\]", cell)
    assert m, cell
    return float(m[1]), float(m[2]), float(m[3])


def _same(printed: float, value: float) -> bool:
    return printed == pytest.approx(value, rel=6e-4, abs=1e-12)


def test_markdown_numbers_equal_results_json(run):
    out, _, r = run
    tables = _md_tables((out / "report.md").read_text())
    head, rows = tables["Mean over episodes [95% bootstrap CI]"]
    assert head == ["metric", "unit", *POLICIES]
    assert [row[0] for row in rows] == r["metrics"]
    # SI in results.json, angles in degrees (lengths in mm) at the report's edge
    assert [row[1] for row in rows] == [display_unit(r["units"][m])[0] for m in r["metrics"]]
    assert r["units"]["mean_steering_angle"] == "rad" and dict((row[0], row[1]) for row in rows)[
        "mean_steering_angle"] == "deg"
    for row in rows:
        k = display_unit(r["units"][row[0]])[1]
        for name, cell in zip(POLICIES, row[2:]):
            s = r["summary"][name][row[0]]
            mean, lo, hi = _estimate(cell)
            sc = [None if v is None else v * k for v in (s["mean"], *s["ci95"])]
            assert _same(mean, sc[0]) and _same(lo, sc[1]) and _same(hi, sc[2]), (name, row)
            assert cell == rp.fmt_estimate(*sc)
    caption = next(c for c in tables if c.startswith("Difference to the baseline toy_zero"))
    assert "paired by (subject, seed)" in caption
    head, rows = tables[caption]
    assert head == ["metric", "unit", "toy_track − toy_zero", "toy_weak − toy_zero"]
    comp = {(c["policy"], c["metric"]): c for c in r["comparisons"]}
    assert [row[0] for row in rows] == r["metrics"]
    for row in rows:
        k = display_unit(r["units"][row[0]])[1]
        for name, cell in zip(POLICIES[1:], row[2:]):
            c = comp[(name, row[0])]
            d, lo, hi = _estimate(cell)
            assert _same(d, k * c["diff_mean"]) and _same(lo, k * c["ci95"][0]) and _same(hi, k * c["ci95"][1])
    # one per-subject table per key metric the env declares, and the return
    assert not any(c.startswith("mean_image_quality per subject") for c in tables)
    for metric in ("mean_target_visibility", "force_rmse", "return"):
        unit = " [N]" if metric == "force_rmse" else ""
        head, rows = tables[f"{metric}{unit} per subject (mean over seeds)"]
        assert head == ["subject", *POLICIES] and [row[0] for row in rows] == ["7", "8"]
        for row in rows:
            for name, cell in zip(POLICIES, row[1:]):
                value = r["per_subject"][name][row[0]][metric]
                eps = [e for e in r["episodes"][name] if str(e["subject"]) == row[0]]
                assert value == pytest.approx(np.mean([e["metrics"][metric] for e in eps]))
                assert _same(float(cell), value)


def test_html_holds_the_same_tables(run):
    out = run[0]
    page = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    assert len(re.findall(r"<table[ >]", page)) == len(_md_tables(md))
    assert page.count('<img alt="') == 5  # the headline chart and four figures
    first_row = _md_tables(md)["Mean over episodes [95% bootstrap CI]"][1][0]
    assert "".join(f"<td>{c}</td>" for c in first_row) in page


def test_runs_are_deterministic(run, tmp_path):
    _, _, r = run
    run_compare("EvalToyRus-v0", POLICIES, out=tmp_path / "again", policy_factories=FACTORIES, **ARGS)
    r2 = json.loads((tmp_path / "again" / "results.json").read_text())
    for key in ("episodes", "summary", "comparisons", "per_subject", "metrics"):
        assert r2[key] == r[key]


# --------------------------------------------------------------------------------------------- atomicity


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir())


@pytest.mark.parametrize("failing", ["toy_fail", "toy_interrupt"])
def test_a_policy_failing_mid_run_leaves_no_report(tmp_path, failing):
    exc = KeyboardInterrupt if failing == "toy_interrupt" else RuntimeError
    with pytest.raises(exc, match="policy failed mid-run"):
        run_compare("EvalToyRus-v0", ["toy_zero", failing], out=tmp_path / "rep", **ARGS)
    assert _leftovers(tmp_path) == []


def test_a_failed_run_keeps_the_previous_report(run, tmp_path):
    out = tmp_path / "rep"
    run_compare("EvalToyRus-v0", ["toy_zero", "toy_track"], out=out, **ARGS)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(RuntimeError):
        run_compare("EvalToyRus-v0", ["toy_track", "toy_fail"], out=out, **ARGS)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert _leftovers(tmp_path) == ["rep"]


def test_cli_interrupt_exits_130_without_report(tmp_path, capsys):
    code = main(
        [
            "--env",
            "EvalToyRus-v0",
            "--policies",
            "toy_zero,toy_interrupt",
            "--subjects",
            "7",
            "--episodes",
            "2",
            "--out",
            str(tmp_path / "rep"),
            "--no-progress",
        ]
    )
    assert code == 130 and "no report written" in capsys.readouterr().err
    assert _leftovers(tmp_path) == []


# ------------------------------------------------------------------------------------- specs and arguments


def test_unknown_policy_spec_lists_the_allowed_forms():
    import gymnasium as gym

    env = gym.make("EvalToyRus-v0")
    with pytest.raises(UnknownNameError, match="did you mean 'admittance'") as e:
        resolve_policy("admitance", env, "EvalToyRus-v0")
    # the baselines offered are the ones this env declares, not another env's
    for form in ("zoo:<algo>", "<path>.zip", "admittance", "toy_track"):
        assert form in str(e.value)
    assert "isc_admittance" not in str(e.value)
    cardiac = gym.make("RusCardiac-v0", subjects=[1100])
    with pytest.raises(UnknownNameError, match="did you mean 'isc_admittance'") as e:
        resolve_policy("isc_admitance", cardiac, "RusCardiac-v0")
    for form in ("admittance", "none", "random"):
        assert form in str(e.value)
    cardiac.close()
    with pytest.raises(FileNotFoundError, match=r"no/such/model\.zip"):
        resolve_policy("no/such/model.zip", env, "EvalToyRus-v0")
    assert isinstance(resolve_policy("toy_weak", env, "EvalToyRus-v0", FACTORIES), TrackPolicy)
    env.close()


def test_register_policy_rejects_reserved_names():
    for bad in ("", "a,b", "zoo:ppo", "random"):
        with pytest.raises(ValueError, match="cannot be registered"):
            compare.register_policy(bad, TrackPolicy)


def test_parse_policies_and_labels():
    assert parse_policies("a, b,,c") == ["a", "b", "c"]
    assert policy_label("runs/x/best.zip") == "best" and policy_label("zoo:ppo") == "zoo:ppo"
    # a zoo variant or a scripted law keeps its spec as its name (a '/' in it is no path: it was labelled "bc")
    assert policy_label("zoo:ppo/bc") == "zoo:ppo/bc" and policy_label("scripted:fan_sweep") == "scripted:fan_sweep"
    assert parse_policies("zoo:ppo/bc,runs/bc.zip") == ["zoo:ppo/bc", "runs/bc.zip"]
    with pytest.raises(ValueError, match="names best twice"):
        parse_policies("a/best.zip,b/best.zip")
    with pytest.raises(ValueError, match="is empty"):
        parse_policies(" , ")


def test_parse_env_kwargs():
    assert parse_env_kwargs(["a:3", "b:0.5", "c:true", "d:[1, 2]", "e:text", "url:x:y"]) == {
        "a": 3,
        "b": 0.5,
        "c": True,
        "d": [1, 2],
        "e": "text",
        "url": "x:y",
    }
    with pytest.raises(ValueError, match="'novalue' is malformed"):
        parse_env_kwargs(["novalue"])
    # one parser for both CLIs: an empty value is YAML's null in eval as in training
    from training.config import parse_env_kwargs as training_parse

    assert training_parse is parse_env_kwargs and parse_env_kwargs(["k:"]) == {"k": None}


def test_resolve_subjects():
    assert resolve_subjects("1,2,3") == [1, 2, 3]
    test_ids = resolve_subjects("test", 3)
    assert isinstance(test_ids, str) or (len(test_ids) == 3 and len(set(test_ids)) == 3)
    with pytest.raises(UnknownNameError, match="subjects='tset'"):
        resolve_subjects("tset")
    with pytest.raises(ValueError, match="n_subjects=0"):
        resolve_subjects("test", 0)


def test_bad_baseline_and_env_are_named(tmp_path):
    with pytest.raises(UnknownNameError, match="baseline='toy_one'"):
        run_compare(
            "EvalToyRus-v0", ["toy_zero", "toy_track"], out=tmp_path / "r", baseline="toy_one", **ARGS
        )
    with pytest.raises(UnknownNameError, match="env='EvalToyRus-v9'"):
        run_compare("EvalToyRus-v9", ["toy_zero"], out=tmp_path / "r", **ARGS)
    assert _leftovers(tmp_path) == []


def test_the_baseline_can_be_named_by_its_report_name_or_its_spec():
    from eval.compare import baseline_label

    table = {"moruss": "moruss", "train96": "zoo:ppo/train96", "model": "runs/a/model.zip"}
    assert baseline_label(table, None) == "moruss"
    assert baseline_label(table, "train96") == baseline_label(table, "zoo:ppo/train96") == "train96"
    assert baseline_label(table, "runs/a/model.zip") == "model"
    with pytest.raises(UnknownNameError, match="baseline='zoo:ppo/train'"):
        baseline_label(table, "zoo:ppo/train")


def test_env_without_subjects_or_render(tmp_path):
    with pytest.warns(UserWarning, match="takes no 'subjects'"):
        run_compare(
            "EvalToyPlain-v0",
            ["toy_zero", "toy_one"],
            out=tmp_path / "r",
            baseline="toy_one",
            subjects="1,2",
            episodes=3,
            seed=0,
            n_resamples=200,
            progress=False,
        )
    r = json.loads((tmp_path / "r" / "results.json").read_text())
    assert r["subjects"] == [None] and r["baseline"] == "toy_one"
    assert [e["seed"] for e in r["episodes"]["toy_zero"]] == [0, 1, 2]
    (c,) = [c for c in r["comparisons"] if c["metric"] == "return"]
    assert c["paired"] and c["diff_mean"] == -6.0 and c["ci95"] == [-6.0, -6.0]
    md = (tmp_path / "r" / "report.md").read_text()
    assert "figures/montage.png" in md  # frames from the "image" observation
    assert "along-path figure omitted" in md and "3D path figure omitted" in md


# --------------------------------------------------------------------------------------------- CLI


def test_cli_writes_the_report_and_says_where(tmp_path):
    out = tmp_path / "cli"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), str(ROOT)])}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "eval.compare",
            "--gym-packages",
            "eval_toyenvs",
            "--env",
            "EvalToyRus-v0",
            "--policies",
            "toy_zero,toy_track",
            "--subjects",
            "7,8",
            "--episodes",
            "1",
            "--seed",
            "2",
            "--out",
            str(out),
            "--baseline",
            "toy_track",
            "--env-kwargs",
            "gain:0.2",
            "--bootstrap-resamples",
            "200",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert f"Report: {(out / 'report.html').resolve()}" in proc.stdout
    assert "ep/s" in proc.stderr or "ep]" in proc.stderr  # the tqdm progress bar
    r = json.loads((out / "results.json").read_text())
    assert r["env"]["kwargs"] == {"gain": 0.2} and r["baseline"] == "toy_track" and r["seeds"] == [2]
    assert (out / "report.html").is_file()


def test_cli_ctrl_c_leaves_no_report(tmp_path):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), str(ROOT)])}
    args = [
        "--gym-packages",
        "eval_toyenvs",
        "--env",
        "EvalToyRus-v0",
        "--subjects",
        "7,8",
        "--episodes",
        "2",
    ]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "eval.compare",
            *args,
            "--policies",
            "toy_zero,toy_sigint",
            "--out",
            str(tmp_path / "rep"),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        # a shell without job control starts background jobs with SIGINT ignored, and Python then keeps it
        # ignored (no KeyboardInterrupt): give the child the default disposition, as a terminal would
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert proc.returncode == 130, proc.stderr
    assert "interrupted: no report written" in proc.stderr
    assert _leftovers(tmp_path) == []


def test_cli_reports_a_bad_spec_briefly(tmp_path, capsys):
    code = main(
        ["--env", "EvalToyRus-v0", "--policies", "toy_zer", "--out", str(tmp_path / "x"), "--no-progress"]
    )
    err = capsys.readouterr().err
    assert code == 2 and "policies='toy_zer'" in err and "did you mean 'toy_zero'" in err
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--env", "EvalToyRus-v0", "--policies", "{broken}"], "is not a readable SB3 model zip"),
        (["--env", "RusCardiac-v0", "--policies", "none", "--subjects", "99999"], "99999 is not a known subject"),
        (["--env", "EvalToyRus-v0", "--policies", "toy_zero", "--env-kwargs", "gain:[oops"], "not valid YAML"),
    ],
)
def test_cli_errors_after_parsing_end_in_one_line_and_write_nothing(tmp_path, capsys, extra, needle):
    broken = tmp_path / "broken.zip"
    broken.write_bytes(b"not a zip")
    args = [a.replace("{broken}", str(broken)) for a in extra]
    code = main([*args, "--out", str(tmp_path / "x"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert _leftovers(tmp_path) == ["broken.zip"]  # no report directory, no temporary one


class _FakeModel:
    """Stands in for an SB3 model: echoes the observation it is given as its action."""

    def __init__(self, venv=None):
        self.venv = venv
        self.calls = []

    def get_env(self):
        return self.venv

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.calls.append(observation)
        return observation, state


def test_specs_route_to_baselines_zoo_and_model_files(monkeypatch, tmp_path):
    import gymnasium as gym

    import policies.baselines
    import policies.zoo

    env = gym.make("EvalToyRus-v0")
    seen = []
    monkeypatch.setattr(
        policies.baselines,
        "make_baseline",
        lambda name, e, seed=None: seen.append(("baseline", name, e, seed)) or "B",
    )
    monkeypatch.setattr(
        policies.zoo, "load", lambda name, env=None: seen.append(("zoo", name, env)) or _FakeModel()
    )
    monkeypatch.setattr(
        policies.zoo,
        "load_file",
        lambda path, env_id=None, env=None: seen.append(("file", Path(path), env_id, env)) or _FakeModel(),
    )
    model = tmp_path / "best.zip"
    model.write_bytes(b"")
    assert resolve_policy("admittance", env, "EvalToyRus-v0", seed=5) == "B"
    assert isinstance(resolve_policy("zoo:ppo", env, "EvalToyRus-v0"), _FakeModel)
    assert isinstance(resolve_policy(str(model), env, "EvalToyRus-v0"), _FakeModel)
    assert seen == [
        ("baseline", "admittance", env, 5),
        ("zoo", "EvalToyRus-v0/ppo", env),
        ("file", model, "EvalToyRus-v0", env),
    ]
    env.close()


def test_models_trained_with_vecnormalize_see_normalised_observations():
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make("EvalToyRus-v0")]), norm_reward=False, clip_obs=100.0)
    venv.obs_rms.mean = np.array([1.0, 2.0])
    venv.obs_rms.var = np.array([4.0, 16.0])
    fake = _FakeModel(venv)
    policy = compare.with_obs_normalisation(fake)
    assert isinstance(policy, compare.NormalizedObsPolicy)
    action, _ = policy.predict(np.array([3.0, 6.0], dtype=np.float32))
    assert action == pytest.approx([1.0, 1.0], abs=1e-6)
    plain = _FakeModel(DummyVecEnv([lambda: gym.make("EvalToyRus-v0")]))
    assert compare.with_obs_normalisation(plain) is plain
    venv.close()


def test_evaluate_takes_policy_objects_and_writes_nothing(tmp_path, monkeypatch):
    import gymnasium as gym

    from eval.compare import evaluate

    monkeypatch.chdir(tmp_path)
    env = gym.make("EvalToyRus-v0")
    ev = evaluate(
        "EvalToyRus-v0",
        {"mine": TrackPolicy(env), "zero": "toy_zero"},
        subjects="8",
        episodes=2,
        seed=1,
        n_resamples=100,
        progress=False,
        baseline="zero",
    )
    env.close()
    assert list(tmp_path.iterdir()) == []
    r = ev.results
    assert r["policies"] == [
        {"name": "mine", "spec": "<TrackPolicy object>", "env_kwargs": {}},
        {"name": "zero", "spec": "toy_zero", "env_kwargs": {}},
    ]
    assert [e["seed"] for e in r["episodes"]["mine"]] == [1, 2] and r["subjects"] == [8]
    assert set(ev.episodes) == {"mine", "zero"} and ev.episodes["mine"][0].frames


def test_summarise_handles_missing_metrics_and_unpaired_episodes():
    from eval.compare import difference_table, summarise, summary_table
    from eval.rollout import Episode

    a = [Episode("a", s, 0, {"return": float(s), "force_rmse": 0.5 * s}) for s in (1, 2, 3)]
    b = [Episode("b", s, 9, {"return": float(s) + 1.0}) for s in (1, 2, 3)]  # other seeds: no common key
    out = summarise({"a": a, "b": b}, "a", n_resamples=200)
    assert out["metrics"] == ["return", "force_rmse"]
    assert out["summary"]["b"]["force_rmse"] == {"mean": None, "ci95": [None, None], "n": 0}
    comp = {c["metric"]: c for c in out["comparisons"]}
    assert comp["return"]["paired"] is False and comp["return"]["diff_mean"] == pytest.approx(1.0)
    assert comp["force_rmse"]["diff_mean"] is None
    assert out["per_subject"]["a"]["2"] == {"return": 2.0, "force_rmse": 1.0}
    results = {"policies": [{"name": "a"}, {"name": "b"}], "baseline": "a", **out}
    rows = {r[0]: r[2:] for r in summary_table(results).rows}
    assert rows["force_rmse"][1] == "—" and rows["return"][0].startswith("2 [")
    diff = difference_table(results)
    assert "unpaired" in diff.caption and {r[0]: r[2] for r in diff.rows}["force_rmse"] == "—"
    with pytest.raises(UnknownNameError, match="baseline='c'"):
        summarise({"a": a}, "c")


def test_bmode_montage_from_the_image_observation_beside_the_render(tmp_path):
    run_compare(
        "EvalToyRus-v0",
        ["toy_zero", "toy_track"],
        out=tmp_path / "r",
        env_kwargs={"image_obs": True},
        **{**ARGS, "episodes": 1},
    )
    md = (tmp_path / "r" / "report.md").read_text()
    assert "figures/montage.png" in md and "figures/bmode_montage.png" in md
    r = json.loads((tmp_path / "r" / "results.json").read_text())
    assert r["env"]["kwargs"] == {"image_obs": True}


def test_identical_signals_are_plotted_once():
    from eval.compare_report import _same_series

    x = [np.arange(3.0)]
    assert _same_series(
        {"a": (x, [np.array([1.0, np.nan, 2.0])])}, {"a": (x, [np.array([1.0, np.nan, 2.0])])}
    )
    assert not _same_series({"a": (x, [np.array([1.0, 2.0, 3.0])])}, {"a": (x, [np.array([1.0, 2.0, 4.0])])})
    assert not _same_series({"a": (x, [np.ones(3)])}, {"b": (x, [np.ones(3)])})


# ----------------------------------------------------------------------------- subjects that cannot be set up


def test_a_failing_subject_is_reported_and_the_others_evaluated(tmp_path, capsys):
    """Subject 8 cannot be set up: every policy runs on 7 and 9, results.json and the report list 8 with its
    error, and the CLI exits 3 after writing the report."""
    out = tmp_path / "failing"
    code = compare.main(
        [
            "--gym-packages", "eval_toyenvs", "--env", "EvalToyRus-v0", "--policies", "toy_zero,toy_track",
            "--subjects", "7,8,9", "--out", str(out), "--env-kwargs", "fail_subjects:[8]",
            "--bootstrap-resamples", "100", "--no-progress",
        ]
    )
    assert code == compare.EXIT_FAILED_SUBJECTS == 3
    r = json.loads((out / "results.json").read_text())
    assert r["subjects"] == [7, 9]
    assert r["failed_subjects"] == [{"subject": 8, "error": "keypoint A not seen (toy)"}]
    for name in ("toy_zero", "toy_track"):
        assert sorted(e["subject"] for e in r["episodes"][name]) == [7, 9]
    md = (out / "report.md").read_text()
    assert "Subjects that could not be set up" in md and "keypoint A not seen (toy)" in md
    err = capsys.readouterr().err
    assert "subject 8 could not be set up" in err and "Traceback" not in err


def test_every_subject_failing_ends_in_one_line_and_no_report(tmp_path, capsys):
    out = tmp_path / "none"
    code = compare.main(
        [
            "--gym-packages", "eval_toyenvs", "--env", "EvalToyRus-v0", "--policies", "toy_zero",
            "--subjects", "7,8", "--out", str(out), "--env-kwargs", "fail_subjects:[7,8]", "--no-progress",
        ]
    )
    assert code == 2 and not out.exists()
    err = capsys.readouterr().err
    assert err.startswith("error: subject (all) cannot be set up") and "Traceback" not in err
