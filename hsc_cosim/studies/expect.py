"""What a study must show (``hsc-cosim study --expect``), and a JUnit XML report of it.

An expectation is ``GROUP:METRIC OP BOUND``. ``GROUP`` is a condition (``automated``), in
an open-road study a share of equipped cars (``0.05`` or ``share=0.05``) or a controller
of ``--controllers`` (``controller=pi_saturation``: its sessions above 0 %); ``OP`` one
of ``>= <= > <``. ``BOUND`` is either

- a number: the mean of the metric over the group's complete sessions (a yes/no metric:
  the share of yes) must pass it, e.g. ``automated:jam_dissipated>=0.95``; or
- a baseline, a group of the same kind in the same study, with an optional change:
  ``BASELINE`` (the mean paired difference against it passes 0: ``<= idm``, no worse),
  ``BASELINE:+D`` (the difference passes ``D``, in the metric's unit) or
  ``BASELINE:-P%`` (the mean paired relative change ``x / x_0 - 1`` passes ``-P %``:
  ``0.05:stop_and_go_share<=0:-10%``, at least 10 % below 0 %). A share as the baseline
  is ``share=0``, or a number with its change (``0:-10%``): a bare number is a bound.

A baseline's expectation is checked on the pairs the study makes, once per line of the
study (:mod:`hsc_cosim.analysis.paired`), and holds when the whole 95 % interval passes
the bound. Any expectation fails when a session it covers failed, when it has no complete
session, or when no complete session defines the metric (null, with the warning saying
why). The study then exits with status 1, so a controller's regression fails a CI job;
``--junit FILE`` writes one test case per expectation (and line), which CI systems read.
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
PATTERN = re.compile(r"\s*([A-Za-z0-9_.=]+)\s*:\s*([a-z0-9_]+)\s*(>=|<=|>|<)\s*(\S+)\s*")
CHANGE = re.compile(r"([+-]?(?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)(%?)")
USAGE = (
    "GROUP:METRIC OP BOUND, e.g. automated:jam_dissipated>=0.95 or, against a "
    "baseline of the study, automated:platoon_speed_std_mps<=idm:-10% (OP one of >= <= > <)"
)


@dataclass(frozen=True)
class Expectation:
    """``group:metric op bound`` (see the module docstring). ``column`` is the group's
    column of ``metrics.csv`` (``condition``, ``penetration`` or ``controller``) and
    ``value`` what it holds there; a relative one names its ``baseline`` (a value of the
    same column), and ``relative`` says whether ``bound`` is a relative change (a
    fraction) rather than a difference in the metric's unit."""

    group: str
    column: str
    metric: str
    op: str
    bound: float
    text: str
    value: str = ""
    baseline: str | None = None
    relative: bool = False

    @property
    def wanted(self) -> str:
        """The bound in words: ``<= 0.05``, ``<= -10 % against share 0``."""
        if self.baseline is None:
            return f"{self.op} {self.bound:g}"
        base = f"share {self.baseline}" if self.column == "penetration" else self.baseline
        change = f"{100 * self.bound:+.4g} %" if self.relative else f"{self.bound:+.4g}"
        return f"{self.op} {change} against {base}"


def group_key(group: str) -> str:
    """A group as the study knows it: a share in one spelling (``share=0.05`` or ``0.05``),
    a controller as ``controller=KIND``, a condition (``condition=NAME`` or ``NAME``)."""
    name, eq, rest = group.partition("=")
    if eq and name.strip() in ("share", "condition"):
        group = rest.strip()
    try:
        return repr(float(group) + 0.0)
    except ValueError:
        return "controller=" + rest.strip() if eq and name.strip() == "controller" else group


def _value(key: str, column: str) -> str:
    """What ``metrics.csv``'s ``column`` holds for the group of :func:`group_key` ``key``."""
    if column == "penetration":
        return f"{float(key):g}"
    return key.removeprefix("controller=") if column == "controller" else key


def _baseline(text: str, raw: str) -> tuple[str, float, bool]:
    """``BASELINE[:CHANGE]`` -> the baseline, the bound and whether it is relative."""
    base, colon, change = raw.partition(":")
    if not colon:
        return base, 0.0, False
    m = CHANGE.fullmatch(change)
    bound = float(m.group(1)) / (100.0 if m.group(2) else 1.0) if m else math.nan
    if not math.isfinite(bound):
        raise ValueError(
            f"--expect {text!r}: the change {change!r} is not a finite number (+D, or -P%)"
        )
    return base, bound, bool(m.group(2))


def parse_expect(text: str, groups: dict[str, str], metrics: Iterable[str]) -> Expectation:
    """Read one ``--expect``; ``groups`` maps each :func:`group_key` of the study to its
    column. ``ValueError`` (one line naming it) for an unknown group, baseline or
    metric, a baseline of another kind or the group itself, another operator, or a
    bound that is not a finite number."""
    m = PATTERN.fullmatch(text)
    if m is None:
        raise ValueError(f"--expect {text!r}: {USAGE}")
    group, metric, op, raw = m.groups()
    names = ", ".join(_shown(g, c) for g, c in groups.items())
    if group_key(group) not in groups:
        raise ValueError(
            f"--expect {text!r}: {group!r} is not one of this study's conditions, shares "
            f"or controllers ({names})"
        )
    known = sorted(metrics)
    if metric not in known:
        raise ValueError(
            f"--expect {text!r}: {metric!r} is not a metric of this study "
            f"(e.g. {', '.join(known[:4])})"
        )
    column = groups[group_key(group)]
    value = _value(group_key(group), column)
    try:
        bound = float(raw)
    except ValueError:
        bound = None  # a baseline
    if bound is not None:
        if not math.isfinite(bound):
            raise ValueError(f"--expect {text!r}: the bound {raw!r} is not a finite number")
        return Expectation(group, column, metric, op, bound, text.strip(), value)
    base, bound, relative = _baseline(text, raw)
    key = group_key(base)
    if key not in groups:
        raise ValueError(
            f"--expect {text!r}: the baseline {base!r} is not one of this study's groups ({names})"
        )
    if groups[key] != column or key == group_key(group):
        raise ValueError(
            f"--expect {text!r}: the baseline {base!r} is not another "
            f"{column.replace('penetration', 'share')} of the study than {group!r}"
        )
    if column == "penetration" and float(value) == 0:
        raise ValueError(f"--expect {text!r}: share 0 is a baseline, not a group to check")
    baseline = _value(key, column)
    return Expectation(group, column, metric, op, bound, text.strip(), value, baseline, relative)


def _shown(key: str, column: str) -> str:
    """A group of :func:`group_key` as a user writes it (``0.05``, ``controller=idm``)."""
    return _value(key, column) if column == "penetration" else key


def members(table, column: str, value: str):
    """Which rows of a ``metrics.csv`` table are the group's sessions: a share's, a
    condition's, or a controller's above 0 % (at 0 % nobody runs it)."""
    import pandas as pd

    share = pd.to_numeric(table["penetration"], errors="coerce") if "penetration" in table else None
    if column == "penetration":
        return share == float(value)
    rows = table[column].astype(str) == value
    return rows & (share > 0) if column == "controller" else rows


def numeric(column) -> np.ndarray:
    """A metric's column as numbers (a yes/no metric as 1 and 0; undefined as NaN)."""
    import pandas as pd

    yes_no = column.map({True: 1.0, False: 0.0, "True": 1.0, "False": 0.0})
    return pd.to_numeric(yes_no.fillna(column), errors="coerce").to_numpy(dtype=float)


@dataclass(frozen=True)
class Result:
    """An expectation checked: ``value`` (the group's mean over the ``n`` complete
    sessions that define the metric; against a baseline, the mean paired change over
    ``n`` pairs with its 95 % interval ``ci``, on the study's ``line``), whether it
    ``held``, and the ``complete`` and ``failed`` sessions it covers."""

    expectation: Expectation
    value: float | None
    held: bool
    n: int
    complete: int
    failed: int
    ci: tuple[float, float] | None = None
    line: str = ""
    paired_by: str = ""

    @property
    def name(self) -> str:
        """The test case's name: the expectation, and its line if the study has several."""
        return f"{self.expectation.text} [{self.line}]" if self.line else self.expectation.text

    @property
    def text(self) -> str:
        """What was found, in words: ``0.25 over 4 sessions``, ``-12 % [-20 %, -4 %] over 3
        pairs (by seed)``, or why there is no value."""
        e = self.expectation
        if self.value is None:
            got = (
                "no complete session"
                if not self.complete
                else f"undefined in all {self.complete} complete sessions (their warnings in "
                "metrics.csv)"
            )
            if self.complete and e.baseline is not None:
                got = f"no pair of complete sessions defines it ({self.paired_by})"
        elif e.baseline is None:
            got = f"{self.value:.4g} over {self.n} sessions"
        else:
            lo, hi = self.ci or (math.nan, math.nan)
            cells = [
                f"{100 * x:+.3g} %" if e.relative else f"{x:+.4g}" for x in (self.value, lo, hi)
            ]
            interval = f" [{cells[1]}, {cells[2]}]" if math.isfinite(lo) else " (no interval)"
            got = f"{cells[0]}{interval} over {self.n} pairs ({self.paired_by})"
        if self.failed:
            total = self.complete + self.failed
            whose = (
                f"the group's {total} sessions"
                if e.baseline is None
                else f"the {total} sessions of the group and its baseline"
            )
            got += f", and {self.failed} of {whose} failed"
        return got


def check(expectations: Sequence[Expectation], metrics_csv: Path) -> list[Result]:
    """Each bound's value (the group's mean over complete sessions), whether it holds
    and the sessions it covers, from the study's ``metrics.csv``: a group with a failed
    session never passes. Expectations against a baseline are checked by
    :func:`hsc_cosim.analysis.paired.check_study`."""
    import pandas as pd

    table = pd.read_csv(metrics_csv)
    out = []
    for e in expectations:
        group = table[members(table, e.column, e.value)]
        ok = group[group["status"] == "ok"]
        values = numeric(ok[e.metric]) if e.metric in ok else np.array([])
        values = values[np.isfinite(values)]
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
    """One ``<testcase>`` per expectation (and line), a ``<failure>`` where it does not
    hold; its properties are the estimate, its interval (against a baseline) and the
    number of sessions or pairs."""
    from hsc_cosim.storage.atomic import write_text

    failed = sum(not r.held for r in results)
    root = ET.Element("testsuite", name=suite, tests=str(len(results)), failures=str(failed))
    for r in results:
        e = r.expectation
        case = ET.SubElement(root, "testcase", classname=suite, name=r.name)
        props = ET.SubElement(case, "properties")
        shown = {"estimate": r.value, "n": r.n}
        if e.baseline is not None:
            shown |= {"ci_low": r.ci[0] if r.ci else None, "ci_high": r.ci[1] if r.ci else None}
            shown |= {"baseline": e.baseline, "paired_by": r.paired_by}
            shown |= {"change": "relative" if e.relative else "difference"}
        for key, v in shown.items():
            text = "" if v is None or (isinstance(v, float) and not math.isfinite(v)) else str(v)
            ET.SubElement(props, "property", name=key, value=text)
        if not r.held:
            ET.SubElement(
                case,
                "failure",
                message=f"{e.metric} of {e.group}: {r.text}, expected {e.wanted}",
            )
        ET.SubElement(case, "system-out").text = f"{r.text}: expected {e.wanted}"
    write_text(ET.tostring(root, encoding="unicode", xml_declaration=True) + "\n", path)
