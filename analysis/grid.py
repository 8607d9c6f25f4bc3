"""A study's parameter grid (``study --grid``): each metric against each grid key.

For every grid key the report gets a table (mean [95 % interval] and n per group and
value, over the sessions of that value: the other grid keys' values and the traffic
seeds pooled) and a figure per metric (``figures/grid-<key>-<metric>.png``): the mean
against the key's values, one line per group (a condition; on open roads a condition
at an equipped share), with its 95 % interval.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.stats import mean_ci
from hsc_cosim.analysis.style import CONDITION_COLOURS, plt, save_figure

from hsc_cosim.studies.plan import acts_at_zero, value_label


def _groups(ok: pd.DataFrame) -> list[tuple[str, pd.DataFrame]]:
    """The sessions by condition (and equipped share, on open roads)."""
    open_road = "penetration" in ok and ok["penetration"].notna().any()
    by = ["condition"] + (["penetration"] if open_road else [])
    out = []
    for keys, g in ok.groupby(by, sort=False):
        keys = keys if isinstance(keys, tuple) else (keys,)
        label = keys[0] + (f" {100 * keys[1]:g} %" if len(keys) > 1 else "")
        out.append((label, g))
    return out


def _of(column: pd.Series, value: object) -> pd.Series:
    """The sessions of grid ``value`` (by its label: 6 is 6.0), and those the key does
    not apply to (no value: an open road's shared 0 % baseline)."""
    label = value_label(value)
    return column.map(lambda v: v is None or v != v or value_label(v) == label).astype(bool)


def grid_section(
    study: Path, ok: pd.DataFrame, grid: dict[str, list], metrics: list[tuple[str, str]]
) -> tuple[list[str], list[Path], dict]:
    """Markdown lines, figures and captions of the grid (nothing without one)."""
    lines: list[str] = []
    figures: list[Path] = []
    captions: dict[Path, str] = {}
    metrics = [
        (k, lab)
        for k, lab in metrics
        if k in ok and pd.to_numeric(ok[k], errors="coerce").notna().any()
    ]
    for key, values in grid.items():
        if key not in ok or not metrics:
            continue
        labels = [value_label(v) for v in values]
        shared = (
            ""
            if acts_at_zero(key) or "penetration" not in ok
            else " The 0 % sessions do not depend on it (nobody is equipped): one baseline, "
            "shown under every value."
        )
        lines += [
            f"## Against `{key}`",
            "",
            "Mean [95 % interval] (n) over the sessions of "
            f"each value (other grid keys and traffic seeds pooled).{shared}",
            "",
            "| metric | group | " + " | ".join(f"`{key}` = {x}" for x in labels) + " |",
            "|---|---|" + "---|" * len(values),
        ]
        for metric, label in metrics:
            fig, ax = plt.subplots(figsize=(5.6, 3.4))
            for group, g in _groups(ok):
                cells, means, los, his = [], [], [], []
                for v in values:
                    x = pd.to_numeric(g.loc[_of(g[key], v), metric], errors="coerce").dropna()
                    lo, hi = mean_ci(x.to_numpy(), metric=metric)
                    mean = float(x.mean()) if len(x) else np.nan
                    ci = f" [{lo:.3g}, {hi:.3g}]" if np.isfinite(lo) else ""
                    cells.append(f"{mean:.3g}{ci} ({len(x)})" if len(x) else "-")
                    means, los, his = [*means, mean], [*los, lo], [*his, hi]
                lines.append(f"| {label} | {group} | " + " | ".join(cells) + " |")
                pos = np.arange(len(values))
                colour = CONDITION_COLOURS.get(group.split()[0])
                ax.plot(pos, means, marker="o", color=colour, label=group)
                ax.fill_between(pos, los, his, color=colour, alpha=0.15, lw=0)
            ax.set_xticks(np.arange(len(values)), labels)
            ax.set_xlabel(key)
            ax.set_ylabel(label)
            ax.legend(fontsize="small")
            path = save_figure(fig, study / "figures" / f"grid-{key}-{metric}.png")
            figures.append(path)
            captions[path] = f"{label} against {key}: mean with its 95 % interval"
        lines.append("")
    return lines, figures, captions
