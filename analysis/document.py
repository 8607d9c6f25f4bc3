"""The reports' common parts: table cells, notices on the sessions, and the report as
Markdown (figures linked) and as one self-contained HTML page (figures embedded)."""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from hsc_cosim.storage.atomic import write_text


def fmt_cell(x: object, digits: int = 2) -> str:
    """A table cell: ``-`` for a missing value, yes/no, an integer, or ``digits`` decimals."""
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, float) and np.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{float(x):.{digits}f}"


def format_p(p: float) -> str:
    """A p-value as the tables print it (``-`` when undefined, ``<0.0001`` below that)."""
    if not np.isfinite(p):
        return "-"
    return "<0.0001" if p < 1e-4 else f"{p:.4f}"


def small_n_lines(ok: pd.DataFrame, by: tuple[str, ...] = ("condition",)) -> list[str]:
    """A warning when a group (a condition; a highway's line and rate) has fewer than
    :data:`hsc_cosim.analysis.stats.SMALL_N` sessions."""
    from hsc_cosim.analysis.stats import SMALL_N

    counts = ok.groupby(list(by)).size() if len(ok) else pd.Series(dtype=int)
    few = {c: int(n) for c, n in counts.items() if n < SMALL_N}
    if not few:
        return []
    name = (lambda c: c) if len(by) == 1 else (lambda c: " ".join(map(str, c)))
    listing = ", ".join(f"{name(c)} {n}" for c, n in list(few.items())[:6])
    listing += f" and {len(few) - 6} more" if len(few) > 6 else ""
    return [
        f"> **Few sessions** ({listing}; fewer than {SMALL_N}): the intervals and tests "
        "below are fragile; read them as a check that the study runs, not as results.",
        "",
    ]


def warning_lines(ok: pd.DataFrame) -> list[str]:
    """The metrics' warnings (undefined metrics and why), one line per distinct warning."""
    if "warnings" not in ok:
        return []
    notes = ok.loc[ok["warnings"].fillna("").astype(str) != "", ["session", "warnings"]]
    if notes.empty:
        return []
    lines = ["**Warnings** (metrics left undefined, and why):", ""]
    for text, group in notes.groupby("warnings", sort=False):
        names = list(group["session"])
        more = f" and {len(names) - 3} more" if len(names) > 3 else ""
        lines.append(f"- {', '.join(names[:3])}{more}: {text}")
    return [*lines, ""]


HTML_STYLE = """body{font-family:system-ui,sans-serif;max-width:70rem;margin:2rem auto;
padding:0 1rem;line-height:1.45;color:#222}
table{border-collapse:collapse;margin:1rem 0;font-size:.85rem}
th,td{border:1px solid #ccc;padding:.25rem .5rem;text-align:left}th{background:#f3f3f3}
img{max-width:100%;border:1px solid #eee}code,pre{background:#f6f6f6}pre{padding:.5rem;
overflow-x:auto;font-size:.8rem}figure{margin:1.5rem 0}figcaption{font-size:.85rem;color:#444}"""


def write_report(
    study: Path,
    parts: list[str],
    figures: Iterable[Path],
    failed: pd.DataFrame,
    captions: dict[Path, str] | None = None,
    title: str | None = None,
    tail: list[str] = (),
) -> Path:
    """``study/report.md`` (figures linked) and ``study/report.html`` (the same content,
    figures embedded: one file that opens in a browser); return the Markdown path."""
    import markdown

    captions = captions or {}
    figures = list(figures)
    md_figs = [
        f"![{p.stem}](figures/{p.name})\n\n*{captions.get(p, '')}* "
        f"([PDF](figures/{p.with_suffix('.pdf').name}))\n"
        for p in figures
    ]
    failures = []
    if len(failed):
        failures = ["## Failed sessions", ""]
        failures += [f"- {r['session']}: {r['reason']}" for r in failed.to_dict("records")]
        failures.append("")
    text = "\n".join([*parts, *md_figs, *tail, *failures]) + "\n"
    write_text(text, study / "report.md")
    placeholder = {p: f"@@FIGURE{i}@@" for i, p in enumerate(figures)}
    source = "\n".join([*parts, *(placeholder[p] + "\n" for p in figures), *tail, *failures])
    body = markdown.markdown(source, extensions=["tables", "fenced_code"])
    for p, mark in placeholder.items():
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        body = body.replace(
            f"<p>{mark}</p>",
            f'<figure><img alt="{p.stem}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(captions.get(p, ''))} "
            f'<a href="figures/{p.with_suffix(".pdf").name}">PDF</a></figcaption></figure>',
        )
    name = html.escape(title or study.name)
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{name}</title>'
        f"<style>{HTML_STYLE}</style></head><body>\n{body}\n</body></html>\n"
    )
    write_text(page, study / "report.html")
    return study / "report.md"
