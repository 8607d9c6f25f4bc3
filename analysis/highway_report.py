"""The highway penetration study's results: ``metrics.csv``, one figure per metric, a report.

Reads the run directories of ``DIR/runs/p<rate>-<condition>/`` (their ``metrics.json``,
written by the study, or recomputed from the exported files) without SUMO, through the
ring study's :func:`analysis.report.collect_metrics`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from analysis.highway_metrics import highway_metrics
from analysis.report import collect_metrics, fmt_cell, remove_derived, write_csv, write_report
from analysis.style import CONDITION_COLOURS, plt, save_figure
from hsc_cosim.files import locked

METRICS = (
    ("speed_std_mps", "speed std [m/s]"),
    ("mean_speed_mps", "mean speed [m/s]"),
    ("flow_veh_per_h", "flow at the detector [veh/h]"),
    ("travel_time_s", "travel time [s]"),
    ("stop_and_go_share", "share of time in stop-and-go [-]"),
    ("fuel_ml_per_km", "fuel [ml/km]"),
)


def analyze_highway(study: str | Path, recompute: bool = False) -> Path:
    """Write ``metrics.csv``, ``figures/<metric>.png`` and ``report.md``; return the report."""
    study = Path(study)
    with locked(study, "study"):
        remove_derived(study)
        return _analyze_highway(study, collect_metrics(study, recompute, highway_metrics))


def _analyze_highway(study: Path, metrics: pd.DataFrame) -> Path:
    for key, _ in METRICS:  # a study without a complete session has none
        if key not in metrics:
            metrics[key] = np.nan
    write_csv(metrics, study / "metrics.csv")
    ok = metrics[metrics["status"] == "ok"].sort_values("penetration")
    figures = []
    for key, label in METRICS:
        fig, ax = plt.subplots(figsize=(4.8, 3.4))
        for cond, d in ok.groupby("condition"):
            ax.plot(
                100 * d["penetration"], d[key], "o-", color=CONDITION_COLOURS.get(cond), label=cond
            )
        ax.set_xlabel("equipped cars [%]")
        ax.set_ylabel(label)
        if ax.lines:
            ax.legend(fontsize=7)
        figures.append(save_figure(fig, study / "figures" / f"{key}.png"))
    header = "| condition | equipped [%] | " + " | ".join(lbl for _, lbl in METRICS) + " |"
    lines = [header, "|---|---|" + "---|" * len(METRICS)]
    for r in ok.to_dict("records"):
        cells = " | ".join(fmt_cell(r.get(k)) for k, _ in METRICS)
        lines.append(f"| {r['condition']} | {100 * r['penetration']:g} | {cells} |")
    failed = metrics[metrics["status"] == "failed"]
    parts = [f"# Highway study: {study.name}", "", "\n".join(lines), ""]
    return write_report(study, parts, figures, failed)
