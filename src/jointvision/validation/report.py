"""Plots and summaries of tracking results."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np


def _column(rows: list[dict[str, object]], key: str) -> np.ndarray:
    out = []
    for r in rows:
        v = r.get(key)
        try:
            out.append(float(v) if v not in (None, "") else math.nan)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            out.append(math.nan)
    return np.array(out)


def tracking_summary(rows: list[dict[str, object]]) -> str:
    """One paragraph: frames measured, status counts, error against the truth when known, speed."""
    n = len(rows)
    angle = _column(rows, "angle_deg")
    truth = _column(rows, "true_angle_deg")
    ms = _column(rows, "proc_ms")
    statuses: dict[str, int] = {}
    for r in rows:
        statuses[str(r.get("status"))] = statuses.get(str(r.get("status")), 0) + 1
    measured = int(np.isfinite(angle).sum())
    lines = [f"{measured}/{n} frames measured ({', '.join(f'{k} {v}' for k, v in sorted(statuses.items()))})"]
    err = angle - truth
    ok = np.isfinite(err)
    if ok.any():
        e = err[ok]
        lines.append(
            f"error vs true angle: RMS {np.sqrt(np.mean(e**2)):.3f} deg, max |err| {np.abs(e).max():.3f} deg, "
            f"mean {e.mean():+.3f} deg"
        )
    if np.isfinite(ms).any():
        lines.append(f"processing: {np.nanmean(ms):.1f} ms per frame ({1000.0 / np.nanmean(ms):.0f} fps)")
    return "\n".join(lines)


def flagged_spans(t: np.ndarray, flagged: np.ndarray) -> list[tuple[float, float]]:
    """The time spans (s) of runs of flagged frames, each widened by half a frame interval either side."""
    if not flagged.any():
        return []
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    spans = []
    idx = np.flatnonzero(flagged)
    start = prev = int(idx[0])
    for i in (*idx[1:].tolist(), None):
        if i is not None and i == prev + 1:
            prev = i
            continue
        spans.append((float(t[start]) - dt / 2, float(t[prev]) + dt / 2))
        if i is not None:
            start = prev = i
    return spans


def plot_tracking(rows: list[dict[str, object]], path: str | Path, title: str = "") -> None:
    """Measured (and true, when known) angle against time; error below when the truth is known."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = _column(rows, "t_s")
    angle = _column(rows, "angle_deg")
    truth = _column(rows, "true_angle_deg")
    has_truth = np.isfinite(truth).any()
    fig, axes = plt.subplots(2 if has_truth else 1, 1, figsize=(9, 6 if has_truth else 4), sharex=True,
                             squeeze=False)
    ax = axes[0, 0]
    missing = ~np.isfinite(angle)
    spans = flagged_spans(t, missing)
    for k, (a, b) in enumerate(spans):  # frames without an angle: a gap in the line, shaded
        for axis in axes[:, 0]:
            axis.axvspan(a, b, color="C3", alpha=0.12, lw=0, label="no angle (flagged frames)" if k == 0 and
                         axis is ax else None)
    # the measured angle as dots joined where consecutive (NaN breaks the line: flagged frames are gaps)
    ax.plot(t, angle, "-", lw=0.8, color="C0", alpha=0.5, zorder=2)
    ax.plot(t, angle, "o", ms=3, color="C0", zorder=2, label="measured (per frame, unfiltered)")
    if has_truth:  # the simulated truth over the dots
        ax.plot(t, truth, "-", color="k", lw=1.0, zorder=3, label="true angle (simulated)")
    ax.set_ylabel("joint angle (deg)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    if has_truth:
        axe = axes[1, 0]
        axe.plot(t, angle - truth, ".", ms=3, color="C1", label="measured - true")
        axe.axhline(0, color="0.3", lw=0.8)
        axe.set_ylabel("error (deg)")
        axe.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure_png(fig: object) -> bytes:
    """A matplotlib figure as PNG bytes (and closes it)."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight", pad_inches=0.15)  # no label cut off
    plt.close(fig)
    return buf.getvalue()


def _cell(v: object) -> str:
    import html

    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.3f}"
    return html.escape(str(v))


def html_table(rows: list[dict[str, object]]) -> str:
    if not rows:
        return "<p>(no rows)</p>"
    cols = list(rows[0])
    head = "".join(f"<th>{_cell(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{_cell(r.get(c))}</td>" for c in cols) + "</tr>" for r in rows)
    return f"<div class='wide'><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>"


def write_tables_csv(rows: list[dict[str, object]], path: str | Path) -> None:
    import csv

    with Path(path).open("w", newline="", encoding="utf-8") as fh:
        if not rows:
            return
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})


def write_html_report(path: str | Path, title: str, sections: list[tuple[str, list[object]]]) -> None:
    """One self-contained HTML file: each section is (heading, parts); a part is HTML text, a list of row
    dicts (a table) or PNG bytes (an embedded image)."""
    import base64
    import html

    out = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "table{border-collapse:collapse;margin:1em 0;font-size:13px}"
        "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}th{background:#eee;font-size:12px}"
        ".wide{overflow-x:auto;max-width:100%}"
        "img{max-width:100%}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    for heading, parts in sections:
        out.append(f"<h2>{html.escape(heading)}</h2>")
        for p in parts:
            if isinstance(p, bytes):
                out.append(f"<img src='data:image/png;base64,{base64.b64encode(p).decode()}'>")
            elif isinstance(p, list):
                out.append(html_table(p))
            else:
                out.append(str(p))
    out.append("</body></html>")
    Path(path).write_text("\n".join(out), encoding="utf-8")


#: the PDF report's page (landscape A4) and margins, in; its tables' font size, pt
_PAGE_IN = (11.69, 8.27)
_MARGIN_IN = 0.55
_TABLE_PT = 7.0
_TEXT_PT = 8.0


def _text_in(text: str, size_pt: float) -> float:
    """A generous estimate of the width of ``text`` in the report's sans-serif font, in."""
    return len(text) * 0.58 * size_pt / 72.0


def _pdf_cell(v: object) -> str:
    """A table cell as the PDF shows it (as the HTML report does, not escaped)."""
    import html

    return html.unescape(_cell(v))


def _is_number(v: object) -> bool:
    """Whether a table cell holds a number (or nothing)."""
    if v is None or isinstance(v, int | float) and not isinstance(v, bool):
        return True
    try:
        float(str(v))
    except ValueError:
        return str(v) == ""
    return True


def _plain(part: str) -> str:
    """An HTML fragment of the report as plain text (its tags dropped)."""
    import html
    import re

    return html.unescape(re.sub(r"<[^>]+>", "", part)).strip()


class _PdfLayout:
    """Pages of a report laid out top to bottom: headings, paragraphs, ruled tables (a rule above and below
    the header and below the last row, as a paper's tables; split across pages with the header repeated, and
    into column groups when too wide) and figures, as many on a page as fit."""

    def __init__(self, pdf: Any, title: str) -> None:
        import matplotlib.pyplot as plt

        self.plt, self.pdf, self.title = plt, pdf, title
        self.w, self.h = _PAGE_IN
        self.fig: Any = None
        self.y = 0.0
        self.pages = 0
        self.numeric: dict[str, bool] = {}  # the current table's columns: numbers (right-aligned) or text
        self.fig_row: tuple[float, float, float, float] | None = None  # the last row of figures on this page

    # pages ------------------------------------------------------------------------------------------------
    def new_page(self) -> None:
        self.close_page()
        self.fig = self.plt.figure(figsize=(self.w, self.h))
        self.pages += 1
        self.y = _MARGIN_IN
        self.fig_row = None
        self.text(_MARGIN_IN, self.y, self.title, 12 if self.pages == 1 else 8, weight="bold",
                  colour="k" if self.pages == 1 else "0.4")
        self.fig.text(1 - _MARGIN_IN / self.w, _MARGIN_IN / 2 / self.h, f"page {self.pages}", ha="right",
                      fontsize=7, color="0.4")
        self.y += 0.35 if self.pages == 1 else 0.25

    def close_page(self) -> None:
        if self.fig is not None:
            self.pdf.savefig(self.fig)
            self.plt.close(self.fig)
            self.fig = None

    def room(self, need_in: float) -> None:
        """A new page unless ``need_in`` inches are left on this one."""
        if self.fig is None or self.y + need_in > self.h - _MARGIN_IN:
            self.new_page()

    # drawing ----------------------------------------------------------------------------------------------
    def text(self, x_in: float, y_in: float, text: str, size_pt: float, ha: str = "left", weight: str = "normal",
             colour: str = "k") -> None:
        self.fig.text(x_in / self.w, 1 - y_in / self.h, text, fontsize=size_pt, ha=ha, va="top",
                      weight=weight, color=colour)

    def rule(self, x0_in: float, x1_in: float, y_in: float, lw: float) -> None:
        from matplotlib.lines import Line2D

        y = 1 - y_in / self.h
        self.fig.add_artist(Line2D([x0_in / self.w, x1_in / self.w], [y, y], lw=lw, color="k",
                                   transform=self.fig.transFigure))

    # parts ------------------------------------------------------------------------------------------------
    def heading(self, text: str) -> None:
        self.room(0.9)  # a heading is never left alone at a page's foot
        self.y += 0.12
        self.text(_MARGIN_IN, self.y, text, 10, weight="bold")
        self.y += 0.28

    def paragraph(self, text: str) -> None:
        import textwrap

        width = int((self.w - 2 * _MARGIN_IN) / _text_in("x", _TEXT_PT))
        for line in textwrap.wrap(text, width) or [""]:
            self.room(0.17)
            self.text(_MARGIN_IN, self.y, line, _TEXT_PT)
            self.y += 0.16
        self.y += 0.06

    def table(self, rows: list[dict[str, object]]) -> None:
        cols = list(rows[0])
        pad = 0.16
        # a header is set in bold (about 12 % wider)
        width = {c: max(1.12 * _text_in(str(c), _TABLE_PT), *(_text_in(_pdf_cell(r.get(c)), _TABLE_PT) for r in rows))
                 + pad for c in cols}
        usable = self.w - 2 * _MARGIN_IN
        groups: list[list[str]] = []
        for c in cols:
            if groups and sum(width[k] for k in groups[-1]) + width[c] <= usable:
                groups[-1].append(c)
            else:
                groups.append([c])
        row_in = _TABLE_PT * 1.45 / 72.0
        self.numeric = {c: all(_is_number(r.get(c)) for r in rows) for c in cols}
        for g, group in enumerate(groups):
            if len(groups) > 1:
                self.room(4 * row_in)
                self.text(_MARGIN_IN, self.y, f"columns {g + 1} of {len(groups)}", 6.5, colour="0.4")
                self.y += row_in
            k = 0
            while k < len(rows):
                self.room(4 * row_in)
                x1 = _MARGIN_IN + sum(width[c] for c in group)
                self.rule(_MARGIN_IN, x1, self.y, 0.9)
                self.y += 0.03
                self._row(group, width, {c: str(c) for c in group}, weight="bold")
                self.y += row_in
                self.rule(_MARGIN_IN, x1, self.y, 0.5)
                self.y += 0.03
                while k < len(rows) and self.y + row_in + 0.05 <= self.h - _MARGIN_IN:
                    self._row(group, width, {c: _pdf_cell(rows[k].get(c)) for c in group})
                    self.y += row_in
                    k += 1
                self.rule(_MARGIN_IN, x1, self.y + 0.02, 0.9)
                self.y += 0.2
                if k < len(rows):
                    self.new_page()
                    self.text(_MARGIN_IN, self.y, "(continued)", 6.5, colour="0.4")
                    self.y += row_in

    def _row(self, group: list[str], width: dict[str, float], cells: dict[str, str], weight: str = "normal") -> None:
        x = _MARGIN_IN
        for c in group:  # numbers right-aligned, text left-aligned (their headers alike)
            if self.numeric[c]:
                self.text(x + width[c] - 0.06, self.y, cells[c], _TABLE_PT, ha="right", weight=weight)
            else:
                self.text(x + 0.03, self.y, cells[c], _TABLE_PT, weight=weight)
            x += width[c]

    def figure(self, png: bytes) -> None:
        import io

        import matplotlib.image as mpimg

        img = mpimg.imread(io.BytesIO(png), format="png")
        h_px, w_px = img.shape[:2]
        usable_w, usable_h = self.w - 2 * _MARGIN_IN, self.h - 2 * _MARGIN_IN - 0.4
        # at most half a page high (two figures a page) and the 100 dpi it was drawn at
        scale = min(usable_w / w_px, 0.46 * usable_h / h_px, 1 / 100.0)
        fw, fh = w_px * scale, h_px * scale
        if self.fig is not None and self.fig_row is not None and self.fig_row[1] + fw <= self.w - _MARGIN_IN \
                and self.fig_row[2] >= fh and self.fig_row[0] == self.y:  # beside the one before
            y, x = self.fig_row[3], self.fig_row[1]
        else:
            self.room(fh + 0.1)
            y, x = self.y, _MARGIN_IN
            self.y += fh + 0.15
        ax = self.fig.add_axes((x / self.w, 1 - (y + fh) / self.h, fw / self.w, fh / self.h))
        ax.imshow(img)
        ax.axis("off")
        # (the cursor after this row, where the next figure may start, the row's height, its top)
        self.fig_row = (self.y, x + fw + 0.15, fh if x == _MARGIN_IN else self.fig_row[2], y)


def write_pdf_report(path: str | Path, title: str, sections: list[tuple[str, list[object]]]) -> int:
    """The same report as a PDF, landscape A4, laid out as a paper's tables: each section's heading, its notes,
    its tables ruled (no column cut short: a table too wide is split into column groups, one too long is
    continued on the next page with its header) and its figures, several to a page where they fit. Returns
    the number of pages."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_pdf import PdfPages

    with PdfPages(str(path)) as pdf:
        layout = _PdfLayout(pdf, title)
        layout.new_page()
        for heading, parts in sections:
            layout.heading(heading)
            for p in parts:
                if isinstance(p, bytes):
                    layout.figure(p)
                elif isinstance(p, list):
                    if p:
                        layout.table(p)
                    else:
                        layout.paragraph("(no rows)")
                else:
                    layout.paragraph(_plain(str(p)))
        layout.close_page()
        return layout.pages
