"""The highway penetration study's results: tables over seeds, a figure per metric, a report.

Reads the run directories of ``DIR/runs/p<rate>-<condition>[-<controller>][-s<seed>]/``
(their ``metrics.json``, written by the study, or recomputed from the exported files)
without SUMO, through the ring study's :func:`hsc_cosim.analysis.report.collect_metrics`.

A *line* is one condition with one ``controller.kind`` and one cell of the study's grid
(``--grid``: different values are never pooled into one line); every line starts at 0 %,
the study's sessions without equipped cars (the same traffic seeds, and the same values of
the grid keys that act without equipped cars: :func:`hsc_cosim.studies.plan.acts_at_zero`). Per
line and rate, over the traffic seeds: the mean with its 95 % confidence interval
(Student's t, truncated to the metric's bounds) and, paired by seed, the relative change
against 0 % with its 95 % interval (``summary.csv``).
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.document import fmt_cell, small_n_lines, warning_lines, write_report
from hsc_cosim.analysis.grid import grid_section
from hsc_cosim.analysis.paired import change_ci, matches, relative_change, zero_baseline
from hsc_cosim.analysis.provenance import appendix, provenance
from hsc_cosim.analysis.report import collect_metrics
from hsc_cosim.analysis.rules import rules_section
from hsc_cosim.analysis.stats import mean_ci, poisson_ci
from hsc_cosim.analysis.style import (
    CONDITION_COLOURS,
    CONDITION_LINES,
    CONTROLLER_COLOURS,
    plt,
    save_figure,
)

from hsc_cosim.metrics.open_road import open_road_metrics
from hsc_cosim.metrics.registry import CHANGE, SAFETY, TRAFFIC, Metric, of_kind, scale
from hsc_cosim.storage.atomic import read_json, write_csv
from hsc_cosim.storage.rundir import locked
from hsc_cosim.studies.plan import read_plan, remove_derived, value_label

TRIPS_NOTE = (
    "Travel time and time loss are of completed trips: cars that departed after "
    "the warm-up and arrived before the session's end (SUMO's tripinfo, written on "
    "arrival); a car still on the road at the end is not counted."
)


def reported(kind: str) -> tuple[Metric, ...]:
    """The metrics an open-road study of ``kind`` reports (traffic, then safety), each
    with a figure of its own: the registry's, in its order."""
    return tuple(m for m in of_kind(kind) if TRAFFIC in m.tables or SAFETY in m.tables)


def analyze_open_road(study: str | Path, recompute: bool = False) -> Path:
    """Write ``metrics.csv``, ``summary.csv``, ``figures/<metric>.png`` and the report."""
    study = Path(study)
    with locked(study, "study"):
        remove_derived(study)
        metrics = collect_metrics(study, recompute, open_road_metrics)
        kind = read_plan(study)["scenario"]["controller"]["kind"]
        return _analyze_open_road(study, metrics, kind)


def summarize(ok: pd.DataFrame, keys: list[str], grid: Sequence[str] = ()) -> pd.DataFrame:
    """Per line (condition, controller, grid cell) and rate, over seeds: mean, 95 % CI, n,
    and the change against 0 % paired by seed (mean and 95 % CI of ``x / x_0 - 1``).
    Event counts (the registry's ``count`` scale) get the exact Poisson interval of their
    total over seeds, divided by the number of seeds. A line's 0 % sessions are those with its
    values of the grid keys that act without equipped cars."""
    grid = [k for k in grid if k in ok]
    zero = ok[ok["penetration"] == 0]
    rows = []
    lines = ok[ok["penetration"] > 0][["condition", "controller", *grid]].drop_duplicates()
    for cond, ctrl, *cell in lines.itertuples(index=False):
        mine = ok[(ok["penetration"] > 0) & (ok["condition"] == cond) & (ok["controller"] == ctrl)]
        for key, value in zip(grid, cell, strict=True):
            mine = mine.loc[matches(mine, key, value)]
        base = zero_baseline(zero, grid, cell)
        for pen, d in pd.concat([base.reset_index(), mine]).groupby("penetration"):
            for key in keys:
                v = pd.to_numeric(d[key], errors="coerce").to_numpy(dtype=float)
                b = pd.to_numeric(base[key], errors="coerce").reindex(d["seed"]).to_numpy(float)
                rel = relative_change(v, b)
                finite = v[np.isfinite(v)]
                lo, hi = mean_ci(finite, metric=key)
                if scale(key) == "count" and finite.size:
                    lo, hi = (x / finite.size for x in poisson_ci(int(finite.sum())))
                clo, chi = change_ci(rel, key)
                rows.append(
                    {
                        "condition": cond,
                        "controller": ctrl,
                        **dict(zip(grid, cell, strict=True)),
                        "penetration": pen,
                        "metric": key,
                        "n": finite.size,
                        "mean": np.mean(finite) if finite.size else np.nan,
                        "ci_low": lo,
                        "ci_high": hi,
                        "change": np.nanmean(rel) if np.isfinite(rel).any() else np.nan,
                        "change_ci_low": clo,
                        "change_ci_high": chi,
                    }
                )
    columns = [
        "condition",
        "controller",
        *grid,
        "penetration",
        "metric",
        "n",
        "mean",
        "ci_low",
        "ci_high",
        "change",
        "change_ci_low",
        "change_ci_high",
    ]
    return pd.DataFrame(rows, columns=columns)


def _cell(r: pd.Series, pct: bool = False) -> str:
    """``mean [low, high]`` of a summary row (``pct``: its change against 0 %)."""
    cols = ("change", "change_ci_low", "change_ci_high") if pct else ("mean", "ci_low", "ci_high")
    m, lo, hi = (float(r[c]) for c in cols)
    if not np.isfinite(m):
        return "-"
    if pct:
        return f"{m:+.0%}" + (f" [{lo:+.0%}, {hi:+.0%}]" if np.isfinite(lo) else "")
    digits = 3 if abs(m) < 1 else 1 if abs(m) >= 100 else 2
    ci = f" [{fmt_cell(lo, digits)}, {fmt_cell(hi, digits)}]" if np.isfinite(lo) else ""
    return fmt_cell(m, digits) + ci


def _cell_label(grid: Sequence[str], cell: Sequence[object]) -> str:
    """A grid cell in a legend: ``u_mps=6, window_s=30`` (the keys' last parts)."""
    return ", ".join(
        f"{k.rsplit('.', 1)[-1]}={value_label(v)}" for k, v in zip(grid, cell, strict=True)
    )


def _figure(
    summary: pd.DataFrame, key: str, label: str, out: Path, grid: Sequence[str] = ()
) -> Path:
    fig, ax = plt.subplots(figsize=(4.8, 3.4))
    d = summary[summary["metric"] == key]
    several = d["controller"].nunique() > 1
    groups = list(d.groupby(["condition", "controller", *grid], sort=True))
    rates = np.unique(100 * d["penetration"])
    gap = np.min(np.diff(rates)) if rates.size > 1 else 1.0
    for j, ((cond, ctrl, *cell), line) in enumerate(groups):
        line = line.sort_values("penetration")
        colour = CONTROLLER_COLOURS.get(ctrl) if several else CONDITION_COLOURS.get(cond)
        err = np.vstack([line["mean"] - line["ci_low"], line["ci_high"] - line["mean"]])
        dodge = (j - (len(groups) - 1) / 2) * 0.12 * gap  # the lines' bars side by side
        name = f"{ctrl}, {cond}" if several else cond
        if grid:
            name += f" ({_cell_label(grid, cell)})"
        ax.errorbar(
            100 * line["penetration"] + dodge,
            line["mean"],
            yerr=np.nan_to_num(err),
            color=colour,
            ls=CONDITION_LINES.get(cond, "-"),
            marker="o",
            ms=3,
            capsize=2,
            label=name,
        )
    ax.set_xlabel("equipped cars [%] (the lines' points set apart to show their bars)")
    ax.set_ylabel(label)
    if ax.lines:
        ax.legend(fontsize=6)
    return save_figure(fig, out)


def _table_lines(summary: pd.DataFrame, shown: dict[str, Metric], grid: Sequence[str]) -> list[str]:
    """The traffic, safety and change tables: per line and rate, each metric's cell."""
    keys = list(shown)
    labels = {k: m.heading for k, m in shown.items()}
    out: list[str] = []
    tables = (
        ("Traffic", [k for k in keys if TRAFFIC in shown[k].tables], False),
        ("Safety (counts per session)", [k for k in keys if SAFETY in shown[k].tables], False),
        (
            "Change against 0 % (paired by seed)",
            [k for k in keys if CHANGE in shown[k].tables],
            True,
        ),
    )
    for heading, cols, pct in tables:
        if not cols:
            continue
        lines = [
            f"## {heading}",
            "",
            "| controller | condition | "
            + "".join(f"`{k}` | " for k in grid)
            + "equipped [%] | n | "
            + " | ".join(labels[k] for k in cols)
            + " |",
            "|---|---|" + "---|" * len(grid) + "---|---|" + "---|" * len(cols),
        ]
        wide = summary[summary["metric"].isin(cols)]
        for (ctrl, cond, *cell, pen), g in wide.groupby(
            ["controller", "condition", *grid, "penetration"]
        ):
            if pct and pen == 0:
                continue
            by = g.set_index("metric")
            values = "".join(f"{value_label(v)} | " for v in cell)
            row = " | ".join(_cell(by.loc[k], pct=pct) for k in cols)
            lines.append(
                f"| {ctrl} | {cond} | {values}{100 * pen:g} | {int(by['n'].max())} | {row} |"
            )
        if {"travel_time_s", "time_loss_s"} & set(cols):
            lines += ["", TRIPS_NOTE]
        out += [*lines, ""]
    return out


def _analyze_open_road(study: Path, metrics: pd.DataFrame, kind: str) -> Path:
    for col in ("controller", "seed"):
        if col not in metrics:
            metrics[col] = None
    metrics["controller"] = metrics["controller"].fillna(kind)
    write_csv(metrics, study / "metrics.csv")
    plan = read_plan(study)
    grid = list(plan["grid"])
    ok = metrics[metrics["status"] == "ok"]
    shown = {m.key: m for m in reported(plan["kind"]) if m.key in ok and ok[m.key].notna().any()}
    keys = list(shown)
    summary = summarize(ok, keys, grid)
    write_csv(summary, study / "summary.csv")
    labels = {k: m.heading for k, m in shown.items()}
    figures = [
        _figure(summary, k, labels[k], study / "figures" / f"{shown[k].figure}.png", grid)
        for k in keys
    ]
    caption = "against the share of equipped cars: mean over traffic seeds with 95 % intervals"
    captions = {f: f"{labels[k]} {caption}" for f, k in zip(figures, keys, strict=True)}
    title, prov = provenance(study, plan, ok)
    cells = (
        " Each cell of the grid is a line of its own (different values are never "
        "pooled); grid keys that do not act without equipped cars share one 0 % "
        "baseline."
        if grid
        else ""
    )
    parts = [
        f"# {title}",
        "",
        f"{len(ok)} sessions complete, {len(metrics) - len(ok)} failed; mean over "
        "traffic seeds [95 % confidence interval]. Every line starts at 0 %, the "
        f"sessions without equipped cars.{cells}",
        "",
        "## Provenance",
        "",
        *prov,
        "",
        *small_n_lines(ok, ("condition", "controller", "penetration")),
        *warning_lines(ok),
    ]
    rules, broken = rules_section(ok)
    parts += broken
    if len(ok) and not (ok["penetration"] > 0).any():
        parts += [
            "> **Only the 0 % sessions are complete**: no line has an equipped rate, "
            "so the tables below are empty (see the failed sessions).",
            "",
        ]
    parts += _table_lines(summary, shown, grid)
    parts += rules
    lines, grid_figs, grid_caps = grid_section(
        study, ok, plan["grid"], [(m.key, m.heading) for m in reported(plan["kind"])]
    )
    parts += lines
    figures += grid_figs
    captions |= grid_caps
    lane = _time_space(study, ok)
    if lane:
        where = (
            "every lane along the scenario's route"
            if plan["kind"] == "sumocfg"
            else "the rightmost lane"
        )
        captions[lane[0]] = (
            f"Speed along {where} in the session at the highest rate; thin black: the equipped cars"
        )
    figures += lane
    parts += ["## Definitions", "", *_definitions(plan["kind"]), ""]
    failed = metrics[metrics["status"] == "failed"]
    return write_report(study, parts, figures, failed, captions, title, appendix(plan))


def _definitions(kind: str = "highway") -> list[str]:
    """The metrics' definitions, from :mod:`hsc_cosim.metrics.open_road` (one source: the
    module's docstring, or :func:`~hsc_cosim.metrics.open_road.network_metrics`' on a
    configuration's network)."""
    import hsc_cosim.metrics.open_road as hm

    doc = hm.network_metrics.__doc__ if kind == "sumocfg" else hm.__doc__
    text = inspect.cleandoc(doc).split("\n\n", 1)[1]
    items, current = [], ""
    for line in text.splitlines():
        if line.startswith("- "):
            if current:
                items.append(current)
            current = line
        elif line.strip() and current:
            current += " " + line.strip()
    return [*items, current] if current else items


def _time_space(study: Path, ok: pd.DataFrame) -> list[Path]:
    """The rightmost lane of one session at the study's highest rate (any layout)."""
    from hsc_cosim.analysis.figures import lane_time_space

    equipped = ok[ok["penetration"] > 0].sort_values(["penetration", "session"])
    if not len(equipped):
        return []
    run = study / "runs" / equipped.iloc[-1]["session"]
    info = read_json(run / "run.json")
    if info.get("kind") == "sumocfg" and not info.get("route_offsets_m"):
        return []  # a configuration's network: only along the route it names
    if info.get("kept") == "metrics":
        return []  # no trajectories kept (output.keep: metrics)
    start = info["scenario"]["controller"].get("start_s") or None
    return [lane_time_space(run, study / "figures" / "lane_time_space.png", 0, start)]
