"""The report of an evaluation (``report.md``, ``report.html``, ``figures/``), rendered from results.json and
the episodes' traces.

It opens with a headline: the env's declared key metrics (its success measure, the paper's measure, force),
each policy against the baseline with its 95 % interval and a plain verdict — better, worse, or no significant
difference — and a chart; then the run, the summary and difference tables, per-subject tables and the
figures. Numbers are SI in results.json; here lengths are shown in mm and angles in degrees.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from eval import report as rp
from eval.results import subject_label
from eval.rollout import Episode

__all__ = ["PER_SUBJECT_METRICS", "build_figures", "build_report", "difference_table", "display_unit", "headline",
           "per_subject_tables", "summary_table", "verdict"]

PER_SUBJECT_METRICS: tuple[str, ...] = ("return", "mean_image_quality", "mean_target_visibility", "force_rmse")
"""Per-subject tables of an env that declares no key metrics."""
_DISPLAY = {"m": ("mm", 1e3), "rad": ("deg", 180.0 / math.pi), "m/s": ("mm/s", 1e3)}


def display_unit(unit: str) -> tuple[str, float]:
    """The unit a report shows for an SI ``unit`` and the factor to it (m → mm, rad → deg)."""
    return _DISPLAY.get(unit, (unit, 1.0))


def _scaled(x: float | None, k: float) -> float | None:
    return None if x is None else x * k


def _num(x: float | None, k: float = 1.0, signed: bool = False) -> str:
    return rp.fmt_num(_scaled(x, k), signed=signed)


def _estimate(mean: float | None, lo: float | None, hi: float | None, *, scale: float = 1.0,
              signed: bool = False) -> str:
    return rp.fmt_estimate(_scaled(mean, scale), _scaled(lo, scale), _scaled(hi, scale), signed=signed)


def verdict(ci95: Sequence[float | None], better: str | None) -> str:
    """``better``, ``worse`` or ``no significant difference`` for a difference's 95 % interval (``higher`` /
    ``lower`` / ``different`` when the metric has no better direction)."""
    lo, hi = ci95
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)) or lo <= 0 <= hi:
        return "no significant difference"
    up = lo > 0
    if better == "higher":
        return "better" if up else "worse"
    if better == "lower":
        return "worse" if up else "better"
    return "higher" if up else "lower"


def headline(results: Mapping[str, Any]) -> list[rp.Block]:
    """The key metrics of the env, per policy against the baseline, with verdicts and a chart."""
    keys = [k for k in results.get("key_metrics") or [] if k["name"] in results["metrics"]]
    if not keys:
        return []
    names = [p["name"] for p in results["policies"]]
    baseline = results["baseline"]
    by = {(c["policy"], c["metric"]): c for c in results["comparisons"]}
    rows = []
    for k in keys:
        m = k["name"]
        unit, f = display_unit(k["unit"])
        for n in names:
            s = results["summary"][n][m]
            if n == baseline:
                diff, rel, word = "—", "—", "baseline"
            else:
                c = by[(n, m)]
                diff = _estimate(c["diff_mean"], *c["ci95"], scale=f, signed=True)
                base_mean = results["summary"][baseline][m]["mean"]
                rel = (f"{100.0 * c['diff_mean'] / abs(base_mean):+.0f} %"
                       if c["diff_mean"] is not None and base_mean not in (None, 0.0) else "—")
                word = verdict(c["ci95"], k["better"])
            label = k["label"] + (f" [{unit}]" if unit else "")
            rows.append([label, n, _estimate(s["mean"], *s["ci95"], scale=f), diff, rel, word])
    table = rp.Table(["measure", "policy", "mean [95% CI]", f"− {baseline} [95% CI]", "relative", "verdict"], rows,
                     caption=f"Key measures of {results['env']['id']} against the baseline {baseline} "
                     f"({len(results['subjects'])} subjects × {len(results['seeds'])} seeds; "
                     "verdict: the 95 % interval of the difference excludes 0)", numeric=False)
    notes = [rp.Text(f"{k['label']} ({k['name']}, {k['better']} is better): {k['doc']}.") for k in keys if k["doc"]]
    return [rp.Heading("Headline"), table, *notes,
            rp.Figure("headline", _headline_chart(results, keys), caption="Key measures per policy, mean and 95 % "
                      "bootstrap interval; the baseline is hatched")]


def _headline_chart(results: Mapping[str, Any], keys: Sequence[Mapping[str, Any]]) -> bytes:
    import matplotlib.pyplot as plt

    names = [p["name"] for p in results["policies"]]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 2.8), squeeze=False)
    for ax, k in zip(axes[0], keys):
        unit, f = display_unit(k["unit"])
        stats = [results["summary"][n][k["name"]] for n in names]
        means = np.array([np.nan if s["mean"] is None else s["mean"] * f for s in stats])
        lo = np.array([np.nan if s["ci95"][0] is None else s["ci95"][0] * f for s in stats])
        hi = np.array([np.nan if s["ci95"][1] is None else s["ci95"][1] * f for s in stats])
        err = np.vstack([np.nan_to_num(means - lo), np.nan_to_num(hi - means)])
        bars = ax.bar(range(len(names)), np.nan_to_num(means), yerr=err, capsize=3, color="#4c72b0")
        for bar, n in zip(bars, names):
            if n == results["baseline"]:
                bar.set_hatch("//")
                bar.set_facecolor("#a0a0a0")
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.set_title(f"{k['label']}" + (f" [{unit}]" if unit else "") + f"\n({k['better']} is better)", fontsize=9)
    fig.tight_layout()
    return rp.figure_png(fig)


def summary_table(results: Mapping[str, Any]) -> rp.Table:
    """Metric rows × policy columns, each cell ``mean [lo, hi]`` (lengths in mm, angles in degrees)."""
    names = [p["name"] for p in results["policies"]]
    rows = []
    for m in results["metrics"]:
        unit, k = display_unit(results.get("units", {}).get(m, ""))
        cells = [results["summary"][n][m] for n in names]
        rows.append([m, unit, *(_estimate(c["mean"], *c["ci95"], scale=k) for c in cells)])
    return rp.Table(["metric", "unit", *names], rows, caption="Mean over episodes [95% bootstrap CI]")


def difference_table(results: Mapping[str, Any]) -> rp.Table | None:
    """Metric rows × non-baseline policy columns, each cell ``Δ [lo, hi]`` (policy − baseline)."""
    baseline = results["baseline"]
    others = [p["name"] for p in results["policies"] if p["name"] != baseline]
    if not others:
        return None
    by = {(c["policy"], c["metric"]): c for c in results["comparisons"]}
    rows = []
    for m in results["metrics"]:
        unit, k = display_unit(results.get("units", {}).get(m, ""))
        cells = [by[(n, m)] for n in others]
        rows.append([m, unit, *(_estimate(c["diff_mean"], *c["ci95"], scale=k, signed=True) for c in cells)])
    paired = all(c["paired"] for c in results["comparisons"])
    how = "paired by (subject, seed)" if paired else "unpaired where episodes could not be matched"
    return rp.Table(
        ["metric", "unit", *(f"{n} − {baseline}" for n in others)],
        rows,
        caption=f"Difference to the baseline {baseline} [95% bootstrap CI], {how}",
    )


def per_subject_metrics(results: Mapping[str, Any]) -> list[str]:
    """The metrics with a per-subject table: the env's key metrics (else :data:`PER_SUBJECT_METRICS`), then
    the return."""
    keys = [k["name"] for k in results.get("key_metrics") or []] or list(PER_SUBJECT_METRICS)
    return [m for m in dict.fromkeys([*keys, "return"]) if m in results["metrics"]]


def per_subject_tables(results: Mapping[str, Any]) -> list[rp.Table]:
    """One table per metric of :func:`per_subject_metrics`: subject rows × policy columns (seed means)."""
    names = [p["name"] for p in results["policies"]]
    subjects = list(dict.fromkeys(s for n in names for s in results["per_subject"][n]))
    tables = []
    for m in per_subject_metrics(results):
        shown, k = display_unit(results.get("units", {}).get(m, ""))
        rows = [
            [s, *(_num(results["per_subject"][n].get(s, {}).get(m), k) for n in names)] for s in subjects
        ]
        unit = f" [{shown}]" if shown else ""
        tables.append(rp.Table(["subject", *names], rows, caption=f"{m}{unit} per subject (mean over seeds)"))
    return tables


def _subjects_text(arg: str, subjects: Sequence[int | str | None], show: int = 12) -> str:
    ids = [subject_label(s) for s in subjects]
    listed = ", ".join(ids[:show]) + (f", … ({len(ids)} in all)" if len(ids) > show else "")
    return listed if arg.replace(" ", "") == ",".join(ids) else f"{arg}: {listed}"



def _policy_text(policy: dict[str, Any], env_kwargs: dict[str, Any]) -> str:
    """``name (spec)``, with the env kwargs the policy ran with when they differ from the run's."""
    text = f"{policy['name']} ({policy['spec']})"
    own = policy.get("env_kwargs", env_kwargs)
    if own != env_kwargs:
        text += f" in envs with {json.dumps(own, sort_keys=True)}"
    return text

def _run_table(results: Mapping[str, Any]) -> rp.Table:
    env = results["env"]
    commit = results["commit"] or "unknown"
    if results.get("dirty"):
        commit += " (with uncommitted changes)"
    rows = [
        ["env", f"{env['id']} (version {env['version']})"],
        ["env kwargs", json.dumps(env["kwargs"], sort_keys=True) if env["kwargs"] else "none"],
        ["subjects", _subjects_text(results["subjects_arg"], results["subjects"])],
        ["seeds", ", ".join(map(str, results["seeds"]))],
        *(
            [["subjects that could not be set up", ", ".join(str(f["subject"]) for f in results["failed_subjects"])]]
            if results.get("failed_subjects")
            else []
        ),
        ["policies", ", ".join(_policy_text(p, env["kwargs"]) for p in results["policies"])],
        ["baseline", results["baseline"]],
        ["commit", commit],
        ["created", results["created_utc"]],
        [
            "bootstrap",
            f"{results['bootstrap']['n_resamples']} resamples, seed {results['bootstrap']['seed']}",
        ],
    ]
    return rp.Table(["", "value"], rows, caption="Run", numeric=False)


def _series(episodes: Mapping[str, Sequence[Episode]], key: str, xkey: str) -> rp.Series:
    out = {}
    for name, eps in episodes.items():
        pairs = [(ep.traces[xkey], ep.traces[key]) for ep in eps if key in ep.traces and xkey in ep.traces]
        if pairs:
            out[name] = ([p[0] for p in pairs], [p[1] for p in pairs])
    return out


def _same_series(a: rp.Series, b: rp.Series) -> bool:
    if set(a) != set(b):
        return False
    for name in a:
        ya, yb = a[name][1], b[name][1]
        if len(ya) != len(yb) or not all(np.array_equal(u, v, equal_nan=True) for u, v in zip(ya, yb)):
            return False
    return True


def _add_figure(blocks: list[rp.Block], heading: str, name: str, png: bytes, caption: str) -> None:
    """A figure section: its heading, then the figure."""
    blocks += [rp.Heading(heading), rp.Figure(name, png, caption=caption)]


def build_figures(
    episodes: Mapping[str, Sequence[Episode]], surface: np.ndarray | None = None
) -> tuple[list[rp.Block], list[str]]:
    """The figure blocks of the report and notes on the figures that could not be drawn (missing signals)."""
    blocks: list[rp.Block] = []
    notes: list[str] = []
    all_eps = [ep for eps in episodes.values() for ep in eps]
    xkey = "progress" if all_eps and all("progress" in ep.traces for ep in all_eps) else "step"
    xlabel = "progress along the path" if xkey == "progress" else "step"
    panels = []
    steer = _series(episodes, "steering_angle", xkey)
    if steer:
        panels.append(("steering angle [deg]", steer, 180.0 / math.pi))
    mu0 = _series(episodes, "mu0", xkey)
    if mu0:
        panels.append(("mean grey value μ0", mu0, 1.0))
    quality = _series(episodes, "image_quality", xkey)
    if quality and not _same_series(quality, mu0):  # some envs define image quality as μ0
        panels.append(("image quality", quality, 1.0))
    if panels:
        _add_figure(blocks, "Steering angle and image quality along the path", "along_path",
            rp.plot_along_path(panels, xlabel),
            caption="Mean over episodes ± 1 sd, binned along the path (as Tang et al. 2024, Fig. 13: "
            "A desired steering angle, B mean grey value in the window)")
    else:
        notes.append("no steering_angle or image_quality in info: along-path figure omitted")
    fkey = "force" if any("force" in ep.traces for ep in all_eps) else "force_error"
    force = _series(episodes, fkey, xkey)
    if force:
        values = {n: np.concatenate(ys) for n, (_, ys) in force.items()}
        _add_figure(blocks, "Contact force", "force",
            rp.plot_force(force, values, xlabel, f"{fkey} [N]"),
            caption=f"{fkey} along the path (mean ± 1 sd) and its distribution over all steps")
    else:
        notes.append("no force or force_error in info: force figure omitted")
    frames = {n: eps[0].frames for n, eps in episodes.items() if eps and eps[0].frames}
    titles = {n: [f"step {t}" for t in episodes[n][0].frame_steps] for n in frames}
    if frames:
        first = next(iter(episodes.values()))[0]
        _add_figure(blocks, "Frames", "montage",
            rp.plot_montage(frames, titles),
            caption=f"Frames evenly spaced over the episode of subject {subject_label(first.subject)}, "
            f"seed {first.seed}, per policy")
    else:
        notes.append("env gave neither rgb_array renders nor an image observation: montage omitted")
    images = {n: eps[0].images for n, eps in episodes.items() if eps and eps[0].images}
    if images:
        first = next(iter(episodes.values()))[0]
        _add_figure(blocks, "B-mode frames", "bmode_montage",
            rp.plot_montage(
                images, {n: [f"step {t}" for t in episodes[n][0].frame_steps] for n in images}
            ),
            caption=f"The image observation at the same steps (subject {subject_label(first.subject)}, "
            f"seed {first.seed})")
    paths = {
        n: eps[0].traces["probe_position"]
        for n, eps in episodes.items()
        if eps and "probe_position" in eps[0].traces
    }
    if paths:
        _add_figure(blocks, "Probe paths", "paths_3d",
            rp.plot_paths_3d(paths, surface),
            caption="Probe position in the world frame during the first episode of each policy"
            + (" over the body surface" if surface is not None else ""))
    else:
        notes.append("no probe_position in info: 3D path figure omitted")
    return blocks, notes


def build_report(
    results: Mapping[str, Any], episodes: Mapping[str, Sequence[Episode]], surface: np.ndarray | None = None
) -> rp.Report:
    """The report document: run table, summary, differences, per-subject tables and figures."""
    env = results["env"]
    rep = rp.Report(f"{env['id']}: {', '.join(p['name'] for p in results['policies'])}")
    rep.add(*headline(results))
    rep.add(_run_table(results))
    failed = results.get("failed_subjects") or []
    if failed:
        rep.add(
            rp.Heading("Subjects that could not be set up"),
            rp.Table(
                ["subject", "error"],
                [[str(f["subject"]), f["error"]] for f in failed],
                caption="Skipped for every policy; the summary covers the other subjects",
                numeric=False,
            ),
        )
    rep.add(rp.Heading("Summary"), summary_table(results))
    diff = difference_table(results)
    if diff is not None:
        rep.add(rp.Heading("Difference to the baseline"), diff)
    tables = per_subject_tables(results)
    if tables:
        rep.add(rp.Heading("Per subject"), *tables)
    figures, notes = build_figures(episodes, surface)
    rep.add(*figures)
    if notes:
        rep.add(rp.Heading("Notes"), *(rp.Text(n) for n in notes))
    return rep


