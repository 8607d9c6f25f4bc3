"""What a study must show (``hsc-cosim study --expect``), and a JUnit XML report of it.

An expectation is ``GROUP:METRIC OP BOUND``: a condition (``automated``) or, in a highway
study, a share of equipped cars (``0.05``), one of the study's metrics, one of ``>= <= > <``
and a number, e.g. ``automated:jam_dissipated>=0.95``. It holds when the mean of the metric
over the group's complete sessions (a yes/no metric: the share of yes) passes the bound. It
fails when a session of the group failed (its value would be missing), when the group has
no complete session, or when no complete session defines the metric (null, with the
warning saying why). The study then exits with status 1, so a controller's regression
fails a CI job; ``--junit FILE`` writes one test case per expectation, which CI systems
read.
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
        raise ValueError(
            f"--expect {text!r}: GROUP:METRIC OP BOUND, e.g. "
            "automated:jam_dissipated>=0.95 (OP one of >= <= > <)"
        )
    group, metric, op, raw = m.groups()
    if group_key(group) not in groups:
        names = ", ".join(g.removesuffix(".0") if g[0].isdigit() else g for g in groups)
        raise ValueError(
            f"--expect {text!r}: {group!r} is not one of this study's "
            f"conditions or shares ({names})"
        )
    known = sorted(metrics)
    if metric not in known:
        raise ValueError(
            f"--expect {text!r}: {metric!r} is not a metric of this study "
            f"(e.g. {', '.join(known[:4])})"
        )
    try:
        bound = float(raw)
    except ValueError:
        bound = math.nan
    if not math.isfinite(bound):
        raise ValueError(f"--expect {text!r}: the bound {raw!r} is not a finite number")
    return Expectation(group, groups[group_key(group)], metric, op, bound, text.strip())


@dataclass(frozen=True)
class Result:
    """An expectation checked: the group's mean ``value`` over the ``n`` complete sessions
    that define the metric, whether it ``held``, and the group's ``complete`` and
    ``failed`` sessions."""

    expectation: Expectation
    value: float | None
    held: bool
    n: int
    complete: int
    failed: int

    @property
    def text(self) -> str:
        """What was found, in words: ``0.25 over 4 sessions``, or why there is no value."""
        if self.value is None:
            got = (
                "no complete session"
                if not self.complete
                else f"undefined in all {self.complete} complete sessions (their warnings in "
                "metrics.csv)"
            )
        else:
            got = f"{self.value:.4g} over {self.n} sessions"
        if self.failed:
            total = self.complete + self.failed
            got += f", and {self.failed} of the group's {total} sessions failed"
        return got


def check(expectations: Sequence[Expectation], metrics_csv: Path) -> list[Result]:
    """Each expectation's value (the group's mean over complete sessions), whether it holds
    and the sessions it covers, from the study's ``metrics.csv``: a group with a failed
    session never passes."""
    import pandas as pd

    table = pd.read_csv(metrics_csv)
    out = []
    for e in expectations:
        if e.column == "penetration":
            key = pd.to_numeric(table["penetration"], errors="coerce") == float(e.group)
        else:
            key = table[e.column].astype(str) == e.group
        group = table[key]
        ok = group[group["status"] == "ok"]
        col = ok[e.metric] if e.metric in ok else pd.Series([], dtype=float)
        yes_no = col.map({True: 1.0, False: 0.0, "True": 1.0, "False": 0.0})
        values = pd.to_numeric(yes_no.fillna(col), errors="coerce").dropna()
        value = float(np.mean(values)) if len(values) else None
        failed = len(group) - len(ok)
        held = value is not None and not failed and bool(OPS[e.op](value, e.bound))
        out.append(Result(e, value, held, len(values), len(ok), failed))
    return out


def is_junit_report(path: Path) -> bool:
    """Whether ``path`` holds a JUnit report :func:`write_junit` wrote (``--junit`` may
    replace it, and nothing else)."""
    try:
        if path.stat().st_size > 10_000_000:
            return False
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return False
    return root.tag == "testsuite" and root.get("name", "").startswith("hsc-cosim study ")


def write_junit(results: Sequence[Result], path: Path, suite: str) -> None:
    """One ``<testcase>`` per expectation, a ``<failure>`` where it does not hold."""
    from hsc_cosim.storage.atomic import write_text

    failed = sum(not r.held for r in results)
    root = ET.Element("testsuite", name=suite, tests=str(len(results)), failures=str(failed))
    for r in results:
        e = r.expectation
        case = ET.SubElement(root, "testcase", classname=suite, name=e.text)
        if not r.held:
            ET.SubElement(
                case,
                "failure",
                message=f"{e.metric} of {e.group}: {r.text}, expected {e.op} {e.bound:g}",
            )
    write_text(ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n", path)
