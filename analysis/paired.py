"""Sessions paired as a study pairs them, and the expectations checked on their change.

A ring study pairs one participant's drives across conditions (the participant seeds the
traffic: the same in each of their conditions), within a cell of the grid; ``idm``
(nobody's drive) runs once per cell, so each session of the cell is set against that one.
An open road pairs the sessions of one traffic seed on a *line* (a condition, a
controller, a cell of the grid): a share against the line's 0 % session of the seed
(:func:`zero_baseline`, as the report's change table pairs them:
:func:`hsc_cosim.analysis.open_road_report.summarize`), or two shares, two conditions or
two controllers with everything else the same. A change is the mean of the paired
differences ``x - x_0`` or relative changes ``x / x_0 - 1`` with its 95 % Student's t
interval over the pairs (:func:`hsc_cosim.analysis.stats.mean_ci`; a relative change of a
metric that is never negative is not below -100 %).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.stats import mean_ci

from hsc_cosim.metrics.registry import bounds
from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.studies.expect import OPS, Expectation, Result, check, members, numeric
from hsc_cosim.studies.plan import acts_at_zero, read_plan, value_label


def matches(d: pd.DataFrame, key: str, value: object) -> pd.Series:
    """Rows of ``d`` whose ``key`` is ``value`` (by the value's label: 6 is 6.0)."""
    label = value_label(value)
    return d[key].map(lambda v: v is not None and v == v and value_label(v) == label).astype(bool)


def zero_baseline(zero: pd.DataFrame, grid: Sequence[str], cell: Sequence[object]) -> pd.DataFrame:
    """A line's 0 % sessions, one per traffic seed and indexed by it: those with the
    line's values (``cell``) of the grid keys that act without equipped cars."""
    own = zero
    for key, value in zip(grid, cell, strict=True):
        if acts_at_zero(key):
            own = own.loc[matches(own, key, value)]
    return own.drop_duplicates("seed").set_index("seed")


def relative_change(v: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``v / b - 1`` per pair; NaN where the baseline is 0 or undefined."""
    return np.where(np.isfinite(b) & (b != 0), v / np.where(b != 0, b, 1.0) - 1.0, np.nan)


def change_ci(rel: np.ndarray, key: str) -> tuple[float, float]:
    """The 95 % t interval of the mean relative change of metric ``key``: never below
    -100 % for a metric that is never negative."""
    lo, hi = mean_ci(rel)
    if bounds(key)[0] == 0 and np.isfinite(lo):
        lo = max(lo, -1.0)
    return lo, hi


def check_study(expectations: Sequence[Expectation], study: Path) -> list[Result]:
    """Every expectation of a study, in order, from its ``metrics.csv`` and plan: bounds
    on a group's mean (:func:`hsc_cosim.studies.expect.check`), changes against a
    baseline per line of the study (:func:`check_change`)."""
    from hsc_cosim.scenario.kinds import KINDS

    table = pd.read_csv(study / "metrics.csv")
    plan = read_plan(study)
    grid = [k for k in plan["grid"] if k in table]
    means = iter(check([e for e in expectations if e.baseline is None], study / "metrics.csv"))
    out: list[Result] = []
    for e in expectations:
        if e.baseline is None:
            out.append(next(means))
        else:
            out += check_change(e, table, KINDS[plan["kind"]].open_road, grid)
    return out


def _line_keys(e: Expectation, open_road: bool, grid: Sequence[str]) -> list[str]:
    """The columns a pair shares besides its unit: the study's other dimensions and its
    grid (a grid of controllers is the controller column itself)."""
    dims = ("condition", "controller", "penetration") if open_road else ()
    skip = {e.column, "controller.kind"} if e.column == "controller" else {e.column}
    return [k for k in (*dims, *grid) if k not in skip]


def check_change(
    e: Expectation, table: pd.DataFrame, open_road: bool, grid: Sequence[str]
) -> list[Result]:
    """An expectation against a baseline, one :class:`Result` per line of the study:
    the group's sessions of the line paired with the baseline's (see the module
    docstring). It holds on a line when no session of the line's group or baseline
    failed and the whole 95 % interval of the change passes the bound."""
    mine = table[members(table, e.column, e.value)]
    base = table[members(table, e.column, str(e.baseline))]
    if open_road and e.column != "penetration":  # at 0 % nobody runs a condition or controller
        mine, base = (t[pd.to_numeric(t["penetration"]) > 0] for t in (mine, base))
    keys = _line_keys(e, open_road, grid)
    zero = e.column == "penetration" and float(str(e.baseline)) == 0
    conds = (e.value, str(e.baseline)) if e.column == "condition" and not open_road else ()
    unit = "seed" if open_road else "participant"
    by_unit = all(CONDITIONS[c].participant for c in conds if c in CONDITIONS)
    out = []
    cells = mine[keys].drop_duplicates().itertuples(index=False) if keys else [()] * bool(len(mine))
    for cell in cells:
        line = dict(zip(keys, cell, strict=True))
        m, b = mine, base
        for key, value in line.items():
            m = m.loc[matches(m, key, value)]
            b = b if zero else b.loc[matches(b, key, value)]
        if zero:  # the line's 0 % sessions, as the change table has them
            b = zero_baseline(base, grid, [line[k] for k in grid]).reset_index()
        label = ", ".join(f"{k}={value_label(v)}" for k, v in line.items())
        out.append(_line_result(e, m, b, unit if by_unit else None, label))
    if not out:  # the group has no session at all (a resumed study, an edited plan)
        out.append(Result(e, None, False, 0, 0, 0, paired_by=f"by {unit}"))
    return out if len(out) > 1 else [replace(out[0], line="")]


def _line_result(
    e: Expectation, m: pd.DataFrame, b: pd.DataFrame, unit: str | None, line: str
) -> Result:
    """One line's pairs, their mean change with its interval, and whether it holds."""
    failed = int((m["status"] != "ok").sum() + (b["status"] != "ok").sum())
    m, b = m[m["status"] == "ok"], b[b["status"] == "ok"]
    complete = len(m) + len(b)
    how = f"by {unit}" if unit else "each against idm's one session"
    if e.metric not in m or e.metric not in b:
        return Result(e, None, False, 0, complete, failed, line=line, paired_by=how)
    if unit is None:  # one side is idm, one session per cell: every other one against it
        v, x0 = np.meshgrid(numeric(m[e.metric]), numeric(b[e.metric]), indexing="ij")
        v, x0 = v.ravel(), x0.ravel()
    else:
        v = numeric(m[e.metric])
        x0 = numeric(b.drop_duplicates(unit).set_index(unit)[e.metric].reindex(m[unit]))
    change = relative_change(v, x0) if e.relative else v - x0
    change = change[np.isfinite(change)]
    if not change.size:
        return Result(e, None, False, 0, complete, failed, line=line, paired_by=how)
    lo, hi = change_ci(change, e.metric) if e.relative else mean_ci(change)
    edge = hi if e.op in ("<=", "<") else lo  # the whole interval must pass: its far end
    held = not failed and bool(np.isfinite(edge)) and bool(OPS[e.op](edge, e.bound))
    value = float(np.mean(change))
    return Result(e, value, held, int(change.size), complete, failed, (lo, hi), line, how)
