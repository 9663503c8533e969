"""Report rendering shared by ``eval.compare`` and ``eval.paper``: tables, figures, markdown, HTML, files.

A report is a title and a list of blocks (:class:`Heading`, :class:`Text`, :class:`Table`, :class:`Figure`).
:func:`render_markdown` turns it into markdown plus PNG files referenced from it; :func:`render_html` into
one self-contained HTML page (inline CSS, figures as base64 ``data:`` URIs, no external resource).
:func:`write_atomically` writes a set of files into a directory so that readers see either the old
directory or the complete new one, never a half-written report.

Numbers are formatted in one place (:func:`fmt_num`, 4 significant digits) so that tests can read
them back from the markdown and compare them with ``results.json``. :func:`paper_table` puts reproduced
figures beside the paper's (:class:`PaperValue`: paper, ours, ours − paper, relative difference).

Typical use (``eval.paper`` does the same)::

    rep = Report("Tang 2024").add(Heading("Table 1"), paper_table(values), Figure("fig13", png))
    with atomic_directory(out) as tmp:          # or: write_atomically(out, {name: text or bytes})
        write_files(tmp, {"results.json": json_text})
        write_report(tmp, rep)                  # report.md, report.html, figures/*.png

The plotting helpers (:func:`plot_along_path`, :func:`plot_force`, :func:`plot_montage`,
:func:`plot_paths_3d`) take plain arrays per policy and return PNG bytes (matplotlib, Agg backend).
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # before pyplot: reports are rendered headless
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure as MplFigure

MARKER_FILE = ".rus_gym_report"
SIGNIFICANT_DIGITS = 4
MISSING = "—"


# --------------------------------------------------------------------------------------------- numbers


def fmt_num(x: float | None, *, signed: bool = False, digits: int = SIGNIFICANT_DIGITS) -> str:
    """``x`` to ``digits`` significant digits (``+`` sign if ``signed``); ``—`` for None or non-finite."""
    if x is None or not math.isfinite(float(x)):
        return MISSING
    v = float(x) if float(x) != 0.0 else 0.0  # no "-0"
    return f"{v:{'+' if signed else ''}.{digits}g}"


def fmt_estimate(mean: float | None, lo: float | None, hi: float | None, *, signed: bool = False) -> str:
    """``mean [lo, hi]`` as printed in the report tables (``—`` when there is no estimate)."""
    if mean is None or not math.isfinite(float(mean)):
        return MISSING
    return f"{fmt_num(mean, signed=signed)} [{fmt_num(lo, signed=signed)}, {fmt_num(hi, signed=signed)}]"


# --------------------------------------------------------------------------------------------- blocks


@dataclass(frozen=True)
class Heading:
    """A section heading; ``level`` 2 is a section, 3 a subsection."""

    text: str
    level: int = 2


@dataclass(frozen=True)
class Text:
    """A paragraph of plain text (escaped in HTML, kept as is in markdown)."""

    text: str


@dataclass(frozen=True)
class Table:
    """A table of preformatted cells; ``caption`` is printed above it."""

    columns: Sequence[str]
    rows: Sequence[Sequence[str]]
    caption: str = ""
    numeric: bool = True  # right-align the cells after the first (False: a table of text)

    def __post_init__(self) -> None:
        for i, row in enumerate(self.rows):
            if len(row) != len(self.columns):
                raise ValueError(
                    f"rows[{i}] has {len(row)} cells; allowed: exactly {len(self.columns)} (one per column)"
                )


@dataclass(frozen=True)
class Figure:
    """A PNG figure; ``name`` is its file stem in the markdown report (``figures/<name>.png``)."""

    name: str
    png: bytes
    caption: str = ""


Block = Heading | Text | Table | Figure


@dataclass
class Report:
    """A document: a title and its blocks, in order."""

    title: str
    blocks: list[Block] = field(default_factory=list)

    def add(self, *blocks: Block) -> Report:
        """Append blocks; returns ``self`` for chaining."""
        self.blocks.extend(blocks)
        return self


@dataclass(frozen=True)
class PaperValue:
    """One reproduced figure: the paper's number beside ours (``eval.paper``)."""

    quantity: str
    paper: float | None
    ours: float | None
    unit: str = ""

    @property
    def difference(self) -> float | None:
        """``ours − paper``, or None when either is missing."""
        if self.paper is None or self.ours is None:
            return None
        return float(self.ours) - float(self.paper)

    @property
    def relative(self) -> float | None:
        """``(ours − paper) / |paper|``, or None when undefined (missing values, paper value 0)."""
        d = self.difference
        return None if d is None or not self.paper else d / abs(float(self.paper))


def paper_table(values: Sequence[PaperValue], caption: str = "") -> Table:
    """Columns quantity, unit, paper, ours, ours − paper, relative difference (in %)."""
    rows = [
        [
            v.quantity,
            v.unit,
            fmt_num(v.paper),
            fmt_num(v.ours),
            fmt_num(v.difference, signed=True),
            MISSING if v.relative is None else f"{fmt_num(100.0 * v.relative, signed=True, digits=3)}%",
        ]
        for v in values
    ]
    return Table(["quantity", "unit", "paper", "ours", "ours − paper", "relative"], rows, caption=caption)


# --------------------------------------------------------------------------------------------- markdown


def _md_cell(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def markdown_table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A GitHub-flavoured markdown table (pipes in cells escaped)."""
    lines = ["| " + " | ".join(_md_cell(c) for c in columns) + " |"]
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    lines.extend("| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows)
    return "\n".join(lines)


def render_markdown(report: Report, figure_dir: str = "figures") -> tuple[str, dict[str, bytes]]:
    """Markdown text of ``report`` and the PNG files it references (relative path → bytes)."""
    out = [f"# {report.title}", ""]
    files: dict[str, bytes] = {}
    for block in report.blocks:
        if isinstance(block, Heading):
            out += ["#" * max(1, min(6, block.level)) + " " + block.text, ""]
        elif isinstance(block, Text):
            out += [block.text, ""]
        elif isinstance(block, Table):
            if block.caption:
                out += [f"*{block.caption}*", ""]
            out += [markdown_table(block.columns, block.rows), ""]
        elif isinstance(block, Figure):
            rel = f"{figure_dir}/{block.name}.png"
            if rel in files:
                raise ValueError(f"figure name={block.name!r} is used twice; allowed: unique names")
            files[rel] = block.png
            out += [f"![{block.caption or block.name}]({rel})", ""]
            if block.caption:
                out += [f"*{block.caption}*", ""]
    return "\n".join(out).rstrip() + "\n", files


# --------------------------------------------------------------------------------------------- HTML

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:2em auto;max-width:72em;padding:0 1em;
color:#222;line-height:1.4}
h1{font-size:1.6em}h2{font-size:1.3em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0 1.2em 0;font-size:.9em}
th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th:first-child,td:first-child,table.text td,table.text th{text-align:left}
th{background:#f0f0f0}
caption{caption-side:top;text-align:left;font-style:italic;padding:.3em 0;white-space:nowrap}
figure{margin:1em 0}img{max-width:100%;height:auto}figcaption{font-style:italic;font-size:.9em}
"""


def png_data_uri(png: bytes) -> str:
    """A ``data:image/png;base64,…`` URI embedding ``png``."""
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


def html_table(
    columns: Sequence[str], rows: Sequence[Sequence[str]], caption: str = "", numeric: bool = True
) -> str:
    """An HTML ``<table>`` with escaped cells and an optional caption (``numeric``: right-aligned)."""
    e = html.escape
    parts = ["<table>" if numeric else '<table class="text">']
    if caption:
        parts.append(f"<caption>{e(caption)}</caption>")
    parts.append("<thead><tr>" + "".join(f"<th>{e(str(c))}</th>" for c in columns) + "</tr></thead>")
    parts.append("<tbody>")
    parts.extend("<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>" for row in rows)
    parts.append("</tbody></table>")
    return "\n".join(parts)


def render_html(report: Report) -> str:
    """One self-contained HTML page of ``report``: inline CSS, figures embedded as base64 PNG."""
    e = html.escape
    body = [f"<h1>{e(report.title)}</h1>"]
    for block in report.blocks:
        if isinstance(block, Heading):
            lv = max(1, min(6, block.level))
            body.append(f"<h{lv}>{e(block.text)}</h{lv}>")
        elif isinstance(block, Text):
            body.append(f"<p>{e(block.text)}</p>")
        elif isinstance(block, Table):
            body.append(html_table(block.columns, block.rows, block.caption, block.numeric))
        elif isinstance(block, Figure):
            alt = e(block.caption or block.name, quote=True)
            cap = f"<figcaption>{e(block.caption)}</figcaption>" if block.caption else ""
            body.append(
                f'<figure id="fig-{e(block.name, quote=True)}"><img alt="{alt}" '
                f'src="{png_data_uri(block.png)}">{cap}</figure>'
            )
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{e(report.title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


# --------------------------------------------------------------------------------------------- files


def _is_replaceable(directory: Path) -> bool:
    return directory.is_dir() and (not any(directory.iterdir()) or (directory / MARKER_FILE).is_file())


@contextlib.contextmanager
def atomic_directory(directory: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a fresh temporary directory next to ``directory``; on success it becomes ``directory``.

    On any exception — including ``KeyboardInterrupt`` — the temporary directory is removed and
    ``directory`` is left as it was. An existing ``directory`` is replaced only if it is empty or is an
    earlier report (holds the marker file ``.rus_gym_report``, written into every report); anything else
    raises ``FileExistsError`` before work starts, so a mistyped ``--out`` never deletes user data.
    """
    target = Path(directory).absolute()
    if target.exists() and not _is_replaceable(target):
        raise FileExistsError(
            f"out={str(directory)!r} exists and is not an earlier rus_gym report; allowed: a new path, "
            f"an empty directory, or a directory holding {MARKER_FILE}"
        )
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    umask = os.umask(0o022)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; the report is an ordinary directory
    try:
        yield tmp
        (tmp / MARKER_FILE).write_text("rus_gym report directory; replaced as a whole by the next run\n")
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
            os.rmdir(old)
            os.replace(target, old)
            try:
                os.replace(tmp, target)
            except BaseException:
                os.replace(old, target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_files(directory: str | os.PathLike[str], files: Mapping[str, str | bytes]) -> None:
    """Write ``files`` (relative path → text or bytes) under ``directory``, creating sub-directories.

    Paths must stay inside ``directory``.
    """
    root = Path(os.path.normpath(Path(directory).absolute()))
    for rel, content in files.items():
        path = Path(os.path.normpath(root / rel))
        if os.path.commonpath([root, path]) != str(root) or path == root:
            raise ValueError(f"files key {rel!r} leaves the directory; allowed: relative paths inside it")
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")


def write_atomically(directory: str | os.PathLike[str], files: Mapping[str, str | bytes]) -> Path:
    """Write ``files`` as the whole content of ``directory``, atomically (see :func:`atomic_directory`)."""
    with atomic_directory(directory) as tmp:
        write_files(tmp, files)
    return Path(directory)


def write_report(
    directory: str | os.PathLike[str], report: Report, stem: str = "report"
) -> dict[str, str | bytes]:
    """The files of ``report`` (``<stem>.md``, ``<stem>.html``, ``figures/*.png``) written into ``directory``.

    ``directory`` is usually the temporary directory of :func:`atomic_directory`. Returns what was written.
    """
    md, pngs = render_markdown(report)
    files: dict[str, str | bytes] = {f"{stem}.md": md, f"{stem}.html": render_html(report), **pngs}
    write_files(directory, files)
    return files


# --------------------------------------------------------------------------------------------- plots


def figure_png(fig: MplFigure, dpi: int = 100) -> bytes:
    """PNG bytes of a matplotlib figure (which is closed afterwards)."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return buf.getvalue()


def binned_mean(
    x: Sequence[np.ndarray], y: Sequence[np.ndarray], edges: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bin centres, mean and standard deviation of ``y`` over all series, binned by ``x``.

    Non-finite pairs are ignored; empty bins give NaN.
    """
    xs = np.concatenate([np.asarray(a, dtype=float).ravel() for a in x]) if x else np.empty(0)
    ys = np.concatenate([np.asarray(a, dtype=float).ravel() for a in y]) if y else np.empty(0)
    ok = np.isfinite(xs) & np.isfinite(ys)
    xs, ys = xs[ok], ys[ok]
    nb = len(edges) - 1
    idx = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, nb - 1)
    count = np.bincount(idx, minlength=nb).astype(float)
    s1 = np.bincount(idx, weights=ys, minlength=nb)
    s2 = np.bincount(idx, weights=ys**2, minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, s1 / count, np.nan)
        std = np.sqrt(np.maximum(np.where(count > 0, s2 / count, np.nan) - mean**2, 0.0))
    return 0.5 * (edges[1:] + edges[:-1]), mean, std


Series = Mapping[str, tuple[Sequence[np.ndarray], Sequence[np.ndarray]]]
"""policy → (x arrays, y arrays), one array pair per episode."""


def _edges(series: Series, bins: int) -> np.ndarray:
    xmax = max((np.nanmax(a) for xs, _ in series.values() for a in xs if np.isfinite(a).any()), default=1.0)
    xmin = min((np.nanmin(a) for xs, _ in series.values() for a in xs if np.isfinite(a).any()), default=0.0)
    if not xmax > xmin:
        xmax = xmin + 1.0
    return np.linspace(xmin, xmax, bins + 1)


def _band(ax: plt.Axes, series: Series, bins: int, scale: float = 1.0) -> None:
    # No more bins than samples per episode, so that short episodes still give a connected line.
    longest = max((len(a) for xs, _ in series.values() for a in xs), default=1)
    edges = _edges(series, max(1, min(bins, longest)))
    for name, (xs, ys) in series.items():
        c, m, s = binned_mean(xs, ys, edges)
        ok = np.isfinite(m)
        (line,) = ax.plot(c[ok], m[ok] * scale, label=name, lw=1.5)
        ax.fill_between(
            c[ok], (m[ok] - s[ok]) * scale, (m[ok] + s[ok]) * scale, color=line.get_color(), alpha=0.15, lw=0
        )


def plot_along_path(panels: Sequence[tuple[str, Series, float]], xlabel: str, bins: int = 50) -> bytes:
    """Stacked panels of per-policy signals along the path (Tang 2024 Fig. 13: steering angle, image quality).

    ``panels`` are ``(y label, series, scale)``; each line is the mean over episodes in ``bins`` bins of x,
    shaded ± one standard deviation.
    """
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.8 * len(panels)), sharex=True, squeeze=False)
    for ax, (label, series, scale), letter in zip(axes[:, 0], panels, "ABCDEFGH"):
        _band(ax, series, bins, scale)
        ax.set_ylabel(label)
        ax.set_title(f"({letter}) {label}", loc="left", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    axes[-1, 0].set_xlabel(xlabel)
    fig.tight_layout()
    return figure_png(fig)


def plot_force(
    traces: Series, values: Mapping[str, np.ndarray], xlabel: str, ylabel: str, bins: int = 50
) -> bytes:
    """Force along the path per policy (mean ± sd over episodes) beside the histogram of all its samples."""
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 3.6), gridspec_kw={"width_ratios": [3, 2]})
    _band(ax0, traces, bins)
    ax0.set_xlabel(xlabel)
    ax0.set_ylabel(ylabel)
    ax0.grid(alpha=0.3)
    ax0.legend(fontsize=8)
    finite_all = [v[np.isfinite(v)] for v in values.values()]
    allv = np.concatenate(finite_all) if finite_all else np.empty(0)
    if allv.size:
        lo, hi = float(allv.min()), float(allv.max())
        edges = np.linspace(lo, hi if hi > lo else lo + 1.0, 41)
        for name, v in values.items():
            ax1.hist(v[np.isfinite(v)], bins=edges, histtype="step", density=True, label=name, lw=1.5)
    ax1.set_xlabel(ylabel)
    ax1.set_ylabel("density")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    fig.tight_layout()
    return figure_png(fig)


def plot_montage(
    frames: Mapping[str, Sequence[np.ndarray]], titles: Mapping[str, Sequence[str]] | None = None
) -> bytes:
    """A grid of frames: one row per policy, frames in time order left to right, optional frame titles."""
    names = [n for n, f in frames.items() if len(f)]
    ncols = max(len(frames[n]) for n in names)
    fig, axes = plt.subplots(len(names), ncols, figsize=(1.8 * ncols, 1.9 * len(names)), squeeze=False)
    for r, name in enumerate(names):
        for c in range(ncols):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
            if c < len(frames[name]):
                img = frames[name][c]
                ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=255)
                labels = (titles or {}).get(name, ())
                if c < len(labels):
                    ax.set_title(labels[c], fontsize=7)
            if c == 0:
                ax.set_ylabel(name, fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def _true_proportions(ax: Any, clouds: Sequence[np.ndarray], floor: float = 0.3) -> None:
    """Axis limits and box aspect in the data's proportions, no axis under ``floor`` × the longest.

    An equal aspect alone would flatten a path that is nearly straight into a line.
    """
    pts = np.concatenate([c[np.isfinite(c).all(axis=1)] for c in clouds]) if clouds else np.empty((0, 3))
    if len(pts) == 0:
        return
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    span = np.maximum(span, floor * span.max()) * 1.05
    centre = 0.5 * (lo + hi)
    ax.set_xlim(centre[0] - span[0] / 2, centre[0] + span[0] / 2)
    ax.set_ylim(centre[1] - span[1] / 2, centre[1] + span[1] / 2)
    ax.set_zlim(centre[2] - span[2] / 2, centre[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span / span.max()))


def plot_paths_3d(
    paths: Mapping[str, np.ndarray], surface: np.ndarray | None = None, unit_scale: float = 1000.0
) -> bytes:
    """Probe paths (policy → (T, 3) world positions in m) in 3D, in mm, over optional body-surface points."""
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    if surface is not None and len(surface):
        pts = np.asarray(surface, dtype=float).reshape(-1, 3)
        step = max(1, len(pts) // 4000)
        p = pts[::step] * unit_scale
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=1, c="0.75", alpha=0.4, label="body surface")
    for name, path in paths.items():
        q = np.asarray(path, dtype=float).reshape(-1, 3)
        q = q[np.isfinite(q).all(axis=1)] * unit_scale
        if len(q) == 0:
            continue
        (line,) = ax.plot(q[:, 0], q[:, 1], q[:, 2], label=name, lw=1.5)
        ax.scatter(*q[0], color=line.get_color(), marker="o", s=20)
    _true_proportions(ax, [np.asarray(p, dtype=float).reshape(-1, 3) * unit_scale for p in paths.values()])
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return figure_png(fig)
