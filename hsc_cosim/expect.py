"""What a study must show (``hsc-cosim study --expect``), and a JUnit XML report of it.

An expectation is ``GROUP:METRIC OP BOUND``: a condition (``automated``) or, in a highway
study, a share of equipped cars (``0.05``), one of the study's metrics, one of ``>= <= > <``
and a number, e.g. ``automated:jam_dissipated>=0.95``. It holds when the mean of the metric
over the group's complete sessions (a yes/no metric: the share of yes) passes the bound; a
group without a complete session, or a metric no session gives, fails. The study then exits
with status 1, so a controller's regression fails a CI job; ``--junit FILE`` writes one test
case per expectation, which CI systems read.
"""

from __future__ import annotations

import math
import operator
import re
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

OPS = {">=": operator.ge, "<=": operator.le, ">": operator.gt, "<": operator.lt}
PATTERN = re.compile(r"\s*([A-Za-z0-9_.]+)\s*:\s*([a-z0-9_]+)\s*(>=|<=|>|<)\s*(\S+)\s*")


@dataclass(frozen=True)
class Expectation:
    """``group:metric op bound`` (see the module docstring); ``column`` is the group's
    column of ``metrics.csv`` (``condition`` or ``penetration``)."""

    group: str
    column: str
    metric: str
    op: str
    bound: float
    text: str


def group_key(group: str) -> str:
    """A group as the study knows it: a number (a share) in one spelling, else as given."""
    try:
        return repr(float(group))
    except ValueError:
        return group


def parse_expect(text: str, groups: dict[str, str], metrics: Iterable[str]) -> Expectation:
    """Read one ``--expect``; ``groups`` maps each :func:`group_key` of the study to its
    column. ``ValueError`` (one line naming it) for an unknown group or metric, another
    operator or a bound that is not a finite number."""
    m = PATTERN.fullmatch(text)
    if m is None:
        raise ValueError(f"--expect {text!r}: GROUP:METRIC OP BOUND, e.g. "
                         "automated:jam_dissipated>=0.95 (OP one of >= <= > <)")  # fmt: skip
    group, metric, op, raw = m.groups()
    if group_key(group) not in groups:
        names = ", ".join(g.removesuffix(".0") if g[0].isdigit() else g for g in groups)
        raise ValueError(f"--expect {text!r}: {group!r} is not one of this study's "
                         f"conditions or shares ({names})")  # fmt: skip
    known = sorted(metrics)
    if metric not in known:
        raise ValueError(f"--expect {text!r}: {metric!r} is not a metric of this study "
                         f"(e.g. {', '.join(known[:4])})")  # fmt: skip
    try:
        bound = float(raw)
    except ValueError:
        bound = math.nan
    if not math.isfinite(bound):
        raise ValueError(f"--expect {text!r}: the bound {raw!r} is not a finite number")
    return Expectation(group, groups[group_key(group)], metric, op, bound, text.strip())


def check(expectations: Sequence[Expectation],
          metrics_csv: Path) -> list[tuple[Expectation, float | None, bool, int]]:  # fmt: skip
    """Each expectation's value (the group's mean over complete sessions), whether it holds
    and the sessions it covers, from the study's ``metrics.csv``."""
    import pandas as pd

    table = pd.read_csv(metrics_csv)
    ok = table[table["status"] == "ok"]
    out = []
    for e in expectations:
        if e.column == "penetration":
            key = ok["penetration"].astype(float) == float(e.group)
        else:
            key = ok[e.column].astype(str) == e.group
        col = ok.loc[key, e.metric] if e.metric in ok else pd.Series([], dtype=float)
        yes_no = col.map({True: 1.0, False: 0.0, "True": 1.0, "False": 0.0})
        values = pd.to_numeric(yes_no.fillna(col), errors="coerce").dropna()
        value = float(np.mean(values)) if len(values) else None
        out.append((e, value, value is not None and OPS[e.op](value, e.bound), len(values)))
    return out


def write_junit(results: Sequence[tuple[Expectation, float | None, bool, int]], path: Path,
                suite: str) -> None:  # fmt: skip
    """One ``<testcase>`` per expectation, a ``<failure>`` where it does not hold."""
    from hsc_cosim.files import write_text

    failed = sum(not held for _, _, held, _ in results)
    root = ET.Element("testsuite", name=suite, tests=str(len(results)), failures=str(failed))
    for e, value, held, n in results:
        case = ET.SubElement(root, "testcase", classname=suite, name=e.text)
        if not held:
            got = "no complete session" if value is None else f"{value:.6g}"
            ET.SubElement(case, "failure", message=f"{e.metric} of {e.group}: {got} over {n} "
                          f"sessions, expected {e.op} {e.bound:g}")  # fmt: skip
    write_text(ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n", path)
