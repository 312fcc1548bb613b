"""Plots and summaries of tracking results."""

from __future__ import annotations

import math
from pathlib import Path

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
    if has_truth:
        ax.plot(t, truth, color="0.6", lw=3, label="true angle")
    ax.plot(t, angle, ".", ms=3, color="C0", label="measured (per frame, unfiltered)")
    missing = ~np.isfinite(angle)
    if missing.any():
        ax.plot(t[missing], np.zeros(missing.sum()), "x", color="C3", ms=4, label="no angle (flagged)")
    ax.set_ylabel("joint angle (deg)")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    if has_truth:
        axe = axes[1, 0]
        axe.plot(t, angle - truth, ".", ms=3, color="C1")
        axe.axhline(0, color="0.5", lw=0.8)
        axe.set_ylabel("error (deg)")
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


#: characters of monospace text across a landscape A4 page at the tables' font size
_PDF_LINE_CHARS = 200
_PDF_ROWS = 60


def _table_pages(rows: list[dict[str, object]]) -> list[list[str]]:
    """A table as pages of text lines: every column whole (name and values), as many columns side by side as
    fit the page, the rest on the next page; ``_PDF_ROWS`` rows a page."""
    cols = list(rows[0])
    width = {c: max(len(str(c)), *(len(_cell(r.get(c))) for r in rows)) + 2 for c in cols}
    groups: list[list[str]] = []
    for c in cols:
        if groups and sum(width[k] for k in groups[-1]) + width[c] <= _PDF_LINE_CHARS:
            groups[-1].append(c)
        else:
            groups.append([c])
    pages = []
    for g in groups:
        for start in range(0, len(rows), _PDF_ROWS):
            lines = ["".join(f"{c:>{width[c]}}" for c in g)]
            lines += ["".join(f"{_cell(r.get(c)):>{width[c]}}" for c in g) for r in rows[start:start + _PDF_ROWS]]
            pages.append(lines)
    return pages


def write_pdf_report(path: str | Path, title: str, sections: list[tuple[str, list[object]]]) -> None:
    """The same report as a PDF, landscape A4: a page per figure, and per table as many pages as its columns
    and rows need (no column cut short)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.image as mpimg
    import matplotlib.pyplot as plt
    from matplotlib.backends.backend_pdf import PdfPages

    with PdfPages(str(path)) as pdf:
        for heading, parts in sections:
            for p in parts:
                if isinstance(p, bytes):
                    fig = plt.figure(figsize=(11.69, 8.27))
                    fig.text(0.04, 0.95, f"{title}: {heading}", fontsize=11, weight="bold")
                    ax = fig.add_axes((0.03, 0.03, 0.94, 0.88))
                    ax.imshow(mpimg.imread(io.BytesIO(p), format="png"))
                    ax.axis("off")
                    pdf.savefig(fig)
                    plt.close(fig)
                elif isinstance(p, list) and p:
                    for lines in _table_pages(p):
                        fig = plt.figure(figsize=(11.69, 8.27))
                        fig.text(0.04, 0.95, f"{title}: {heading}", fontsize=11, weight="bold")
                        fig.text(0.02, 0.91, "\n".join(lines), family="monospace", fontsize=6, va="top")
                        pdf.savefig(fig)
                        plt.close(fig)
