"""eval.report: number formatting, markdown/HTML rendering, plots, atomic report directories."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eval import report as rp

PNG = b"\x89PNG\r\n\x1a\n"


def test_fmt_num_and_estimate():
    assert rp.fmt_num(1234.5678) == "1235"
    assert rp.fmt_num(0.000123456) == "0.0001235"
    assert rp.fmt_num(-0.0) == "0"
    assert rp.fmt_num(0.5, signed=True) == "+0.5"
    assert rp.fmt_num(None) == rp.fmt_num(float("nan")) == "—"
    assert rp.fmt_estimate(1.0, 0.5, 1.5) == "1 [0.5, 1.5]"
    assert rp.fmt_estimate(-0.25, -0.5, 0.125, signed=True) == "-0.25 [-0.5, +0.125]"
    assert rp.fmt_estimate(None, None, None) == "—"


def test_markdown_table_escapes_pipes():
    md = rp.markdown_table(["a", "b|c"], [["1", "x|y"]])
    assert md.splitlines() == ["| a | b\\|c |", "|---|---|", "| 1 | x\\|y |"]


def test_table_rows_must_match_columns():
    with pytest.raises(ValueError, match=r"rows\[1\] has 1 cells"):
        rp.Table(["a", "b"], [["1", "2"], ["3"]])


def _report() -> rp.Report:
    png = rp.plot_montage({"p": [np.zeros((8, 8), np.uint8), np.full((8, 8, 3), 255, np.uint8)]})
    return rp.Report("T <&>").add(
        rp.Heading("Sec"),
        rp.Text("a < b"),
        rp.Table(["m", "v"], [["x", "1"]], caption="cap"),
        rp.Figure("fig", png, caption="a figure"),
    )


def test_markdown_references_figure_files():
    md, files = rp.render_markdown(_report())
    assert md.startswith("# T <&>\n")
    assert "## Sec" in md and "*cap*" in md and "| x | 1 |" in md
    assert "![a figure](figures/fig.png)" in md
    assert list(files) == ["figures/fig.png"] and files["figures/fig.png"].startswith(PNG)
    dup = rp.Report("d").add(rp.Figure("f", PNG), rp.Figure("f", PNG))
    with pytest.raises(ValueError, match="name='f' is used twice"):
        rp.render_markdown(dup)


def test_html_is_self_contained_and_escaped():
    page = rp.render_html(_report())
    assert "<title>T &lt;&amp;&gt;</title>" in page and "<p>a &lt; b</p>" in page
    assert "<table>" in page and "<caption>cap</caption>" in page
    srcs = re.findall(r'(?:src|href)="([^"]*)"', page)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert base64.b64decode(srcs[0].split(",", 1)[1]).startswith(PNG)
    assert "http" not in page.lower() and "@import" not in page and "<script" not in page


def test_plots_return_png():
    xs = [np.linspace(0, 1, 20)] * 2
    ys = [np.sin(np.linspace(0, 3, 20)), np.cos(np.linspace(0, 3, 20))]
    assert rp.plot_along_path([("a", {"p": (xs, ys)}, 1.0)], "x").startswith(PNG)
    assert rp.plot_force({"p": (xs, ys)}, {"p": np.concatenate(ys)}, "x", "force [N]").startswith(PNG)
    path = np.c_[np.linspace(0, 0.1, 10), np.zeros(10), np.full(10, np.nan)]
    assert rp.plot_paths_3d(
        {"p": np.c_[np.linspace(0, 0.1, 10), np.zeros((10, 2))], "q": path}, surface=np.zeros((5, 3))
    ).startswith(PNG)


def test_binned_mean():
    c, m, s = rp.binned_mean(
        [np.array([0.1, 0.2, 0.9]), np.array([0.15, np.nan])],
        [np.array([1.0, 3.0, 5.0]), np.array([2.0, 7.0])],
        np.array([0.0, 0.5, 1.0]),
    )
    assert c.tolist() == [0.25, 0.75]
    assert m.tolist() == [2.0, 5.0]
    assert s[0] == pytest.approx(np.std([1.0, 3.0, 2.0])) and s[1] == 0.0
    _, m2, _ = rp.binned_mean([np.array([0.1])], [np.array([1.0])], np.array([0.0, 0.5, 1.0]))
    assert np.isnan(m2[1])


def test_write_atomically_creates_and_replaces_a_report(tmp_path):
    out = tmp_path / "rep"
    rp.write_atomically(out, {"a.txt": "one", "sub/b.bin": b"\x00\x01"})
    assert (out / "a.txt").read_text() == "one" and (out / "sub/b.bin").read_bytes() == b"\x00\x01"
    assert (out / rp.MARKER_FILE).is_file()
    rp.write_atomically(out, {"c.txt": "two"})
    assert sorted(p.name for p in out.iterdir()) == sorted(["c.txt", rp.MARKER_FILE])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]  # no temporary or old directories left


def test_a_failure_leaves_the_old_report_untouched(tmp_path):
    out = tmp_path / "rep"
    rp.write_atomically(out, {"a.txt": "old"})
    for exc in (RuntimeError, KeyboardInterrupt):
        with pytest.raises(exc), rp.atomic_directory(out) as tmp:
            (tmp / "a.txt").write_text("half")
            raise exc("boom")
        assert (out / "a.txt").read_text() == "old"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    with pytest.raises(RuntimeError), rp.atomic_directory(tmp_path / "new"):
        raise RuntimeError("boom")
    assert not (tmp_path / "new").exists()


def test_refuses_to_replace_a_directory_that_is_not_a_report(tmp_path):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "precious.txt").write_text("keep")
    with pytest.raises(FileExistsError, match="is not an earlier rus_gym report"):
        rp.write_atomically(tmp_path / "data", {"x": "y"})
    assert (tmp_path / "data" / "precious.txt").read_text() == "keep"
    (tmp_path / "empty").mkdir()
    rp.write_atomically(tmp_path / "empty", {"x": "y"})  # an empty directory is fine
    assert (tmp_path / "empty" / "x").read_text() == "y"


def test_write_files_stays_inside(tmp_path):
    with pytest.raises(ValueError, match="leaves the directory"):
        rp.write_files(tmp_path, {"../evil.txt": "x"})
    assert not (tmp_path.parent / "evil.txt").exists()


def test_write_report_writes_md_html_and_figures(tmp_path):
    files = rp.write_report(tmp_path, _report())
    assert set(files) == {"report.md", "report.html", "figures/fig.png"}
    assert (tmp_path / "figures" / "fig.png").read_bytes().startswith(PNG)


def test_paper_table_puts_ours_beside_the_paper():
    t = rp.paper_table(
        [
            rp.PaperValue("mean grey difference", 0.041, 0.05),
            rp.PaperValue("steering difference", 39.5, None, "deg"),
            rp.PaperValue("zero", 0.0, 0.2),
        ],
        caption="Tang 2024",
    )
    assert t.columns[2:4] == ["paper", "ours"]
    assert t.rows[0] == ["mean grey difference", "", "0.041", "0.05", "+0.009", "+22%"]
    assert t.rows[1][3:] == ["—", "—", "—"]
    assert t.rows[2][4:] == ["+0.2", "—"]


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(allow_nan=False, allow_infinity=False, min_value=-1e300, max_value=1e300))
def test_printed_numbers_read_back_to_four_significant_digits(x):
    for signed in (False, True):
        assert float(rp.fmt_num(x, signed=signed)) == pytest.approx(x, rel=5e-4, abs=0.0)
