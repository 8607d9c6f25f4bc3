"""A study's results section: ``metrics.csv``, ``stats.csv``, ``figures/`` and ``report.md``.

``python -m analysis.report DIR`` (or ``hsc-cosim analyze DIR``) rebuilds all of them from
the run directories in ``DIR/runs`` without SUMO.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.figures import all_figures, representative
from analysis.metrics import compute_metrics
from analysis.stats import comparisons

PAPER_COUNTS = {  # section IV: out of 24 participants
    "jam not dissipated": {"manual": 9, "haptic": 2, "automated": 0},
    "collision after the failure": {"haptic": 0, "automated": 5},
}
SUMMARY = (
    ("ego_speed_std_mps", "ego speed std [m/s]"),
    ("braking_instances", "braking instances"),
    ("platoon_speed_std_mps", "platoon speed std [m/s]"),
    ("jam_lifetime_s", "jam lifetime [s]"),
    ("throughput_veh_per_min", "throughput [veh/min]"),
    ("mean_speed_mps", "mean speed [m/s]"),
    ("min_gap_after_failure_m", "min gap after failure [m]"),
    ("reaction_time_s", "reaction time after failure [s]"),
)


def write_csv(df: pd.DataFrame, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    df.to_csv(tmp, index=False)
    tmp.replace(path)


def collect_metrics(
    study: Path, recompute: bool = False, compute: Callable[[Path], dict] = compute_metrics
) -> pd.DataFrame:
    """One row per session of ``study/sessions.csv`` (or per complete run directory).

    Metrics come from each run's ``metrics.json``, or are recomputed from its exported
    files by ``compute`` with ``recompute`` (or when the file is missing). Failed
    sessions keep their row, with their reason.
    """
    study = Path(study)
    listing = study / "sessions.csv"
    if listing.exists():
        sessions = pd.read_csv(listing, keep_default_na=False, na_values=[""])
    else:
        names = sorted(p.name for p in (study / "runs").iterdir() if (p / "run.json").exists())
        sessions = pd.DataFrame(
            {
                "session": names,
                "participant": [int(n.split("-")[0]) for n in names],
                "condition": [n.split("-", 1)[1] for n in names],
                "status": "ok",
                "reason": "",
            }
        )
    rows = []
    for rec in sessions.to_dict("records"):
        run = study / "runs" / rec["session"]
        row = dict(rec)
        if (run / "run.json").exists():
            if rec.get("status") == "skipped":
                row["status"] = "ok"
            if recompute or not (run / "metrics.json").exists():
                row |= compute(run)
            else:
                row |= json.loads((run / "metrics.json").read_text(encoding="utf-8"))
        rows.append(row)
    return pd.DataFrame(rows)


def fmt_cell(x: object, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return f"{float(x):.{digits}f}"


def _p(p: float) -> str:
    if not np.isfinite(p):
        return "-"
    return "<0.0001" if p < 1e-4 else f"{p:.4f}"


def metric_table(metrics: pd.DataFrame) -> str:
    """Markdown: mean ± sd per condition, and the event counts beside the paper's."""
    ok = metrics[metrics["status"] == "ok"]
    conds = [c for c in ("manual", "haptic", "automated") if c in set(ok["condition"])]
    lines = ["| metric | " + " | ".join(conds) + " |", "|---|" + "---|" * len(conds)]
    for key, label in SUMMARY:
        cells = []
        for c in conds:
            v = pd.to_numeric(ok.loc[ok["condition"] == c, key], errors="coerce").dropna()
            cells.append(f"{v.mean():.2f} ± {v.std(ddof=1):.2f}" if len(v) > 1 else fmt_cell(
                v.mean() if len(v) else None))  # fmt: skip
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    events = (
        ("jam not dissipated", lambda d: int((~d["jam_dissipated"].astype(bool)).sum())),
        ("collision after the failure", lambda d: int(d["collision_after_failure"].eq(True).sum())),
    )
    for label, count in events:
        cells = []
        for c in conds:
            d = ok[ok["condition"] == c]
            paper = PAPER_COUNTS[label].get(c)
            if paper is None:  # no failure in manual
                cells.append("-")
            else:
                cells.append(f"{count(d)}/{len(d)} (paper {paper}/24)")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def stats_table(stats: pd.DataFrame) -> str:
    """Markdown: every comparison with our statistic and p beside the paper's."""
    lines = [
        "| metric | A vs B | test | n | A | B | statistic | p | paper statistic | paper p |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in stats.to_dict("records"):
        sig = " *" if r["significant"] else ""
        cells = [
            r["metric"], f"{r['a']} vs {r['b']}", r["test"], str(r["n"]),
            fmt_cell(r["value_a"]), fmt_cell(r["value_b"]), fmt_cell(r["statistic"], 3),
            _p(r["pvalue"]) + sig, fmt_cell(r["paper_statistic"], 3), _p(r["paper_pvalue"]),
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def analyze(study: str | Path, recompute: bool = False) -> Path:
    """Write ``metrics.csv``, ``stats.csv``, ``figures/*.png``, ``report.md``; return its path."""
    study = Path(study)
    metrics = collect_metrics(study, recompute)
    write_csv(metrics, study / "metrics.csv")
    ok = metrics[metrics["status"] == "ok"]
    stats = comparisons(ok)
    write_csv(stats, study / "stats.csv")
    figures = all_figures(study, metrics)
    failed = metrics[metrics["status"] == "failed"]
    parts = [
        f"# Study report: {study.name}",
        "",
        f"{ok['participant'].nunique()} participants, {len(ok)} sessions complete, "
        f"{len(failed)} failed. Paired t-tests for continuous metrics, McNemar (continuity "
        "corrected) for events; * marks p < 0.05. The paper's values are from its section IV "
        "(|t| or chi-square).",
        "",
        "## Metrics per condition",
        "",
        metric_table(metrics),
        "",
        "## Statistics",
        "",
        stats_table(stats),
        "",
        "## Figures",
        "",
        f"Representative participant: {representative(ok)} (median manual platoon speed std).",
        "",
    ]
    return write_report(study, parts, figures.values(), failed)


def write_report(
    study: Path, parts: list[str], figures: Iterable[Path], failed: pd.DataFrame
) -> Path:
    """``study/report.md``: the text, the figures embedded, the failed sessions listed."""
    parts = [*parts, *(f"![{p.stem}](figures/{p.name})\n" for p in figures)]
    if len(failed):
        parts += ["## Failed sessions", ""]
        parts += [f"- {r['session']}: {r['reason']}" for r in failed.to_dict("records")]
    report = study / "report.md"
    tmp = study / "report.md.tmp"
    tmp.write_text("\n".join(parts) + "\n", encoding="utf-8")
    tmp.replace(report)
    return report


if __name__ == "__main__":
    print(analyze(sys.argv[1], recompute=True))
