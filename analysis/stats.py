"""The paper's statistics (section IV): paired t-tests and McNemar tests between conditions.

Continuous metrics are compared with a paired t-test over participants; event metrics
(jam not dissipated, collision after the failure) with McNemar's test with continuity
correction, ``chi2 = (|b - c| - 1)^2 / (b + c)`` from the discordant pairs, as the paper
reports it. Significance at p < 0.05, and after Holm's correction over every test of
the table (:func:`holm`). Effect sizes: Cohen's d_z for paired t, the discordant-pair
odds ratio for McNemar.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np
import pandas as pd
from scipy import special  # the distributions' functions: scipy.stats costs 1 s to import

from hsc_cosim.metrics.registry import RING, Metric, of_kind
from hsc_cosim.metrics.registry import bounds as metric_bounds

ALPHA = 0.05


def t_two_sided_p(t: float, df: float) -> float:
    """Two-sided p-value of Student's ``t`` with ``df`` degrees of freedom."""
    return float(2.0 * special.stdtr(df, -abs(t)))


def t_quantile(q: float, df: float) -> float:
    """The ``q`` quantile of Student's t with ``df`` degrees of freedom."""
    return float(special.stdtrit(df, q))


#: (metric, condition a, condition b) -> (|statistic|, p) printed in the paper
PAPER: dict[tuple[str, str, str], tuple[float, float]] = {
    ("ego_speed_std_mps", "manual", "haptic"): (2.2028, 0.0379),
    ("ego_speed_std_mps", "manual", "automated"): (4.8916, 0.0001),
    ("ego_speed_std_mps", "haptic", "automated"): (3.3727, 0.0026),
    ("braking_instances", "manual", "haptic"): (2.7550, 0.0112),
    ("braking_instances", "manual", "automated"): (2.9061, 0.0079),
    ("braking_instances", "haptic", "automated"): (0.4123, 0.6839),
    ("platoon_speed_std_mps", "manual", "haptic"): (2.1128, 0.0456),
    ("platoon_speed_std_mps", "manual", "automated"): (4.9012, 0.0001),
    ("platoon_speed_std_mps", "haptic", "automated"): (3.5731, 0.0016),
    ("jam_lifetime_s", "manual", "haptic"): (2.116, 0.0453),
    ("jam_lifetime_s", "manual", "automated"): (4.1849, 0.0003),
    ("jam_lifetime_s", "haptic", "automated"): (2.5985, 0.0160),
    ("throughput_veh_per_min", "manual", "haptic"): (0.0853, 0.9327),
    ("throughput_veh_per_min", "manual", "automated"): (4.3711, 0.0002),
    ("throughput_veh_per_min", "haptic", "automated"): (4.8840, 0.0001),
    ("min_gap_after_failure_m", "haptic", "automated"): (5.3917, 0.0001),
    ("jam_not_dissipated", "manual", "haptic"): (5.143, 0.02334),
    ("jam_not_dissipated", "manual", "automated"): (7.111, 0.007661),
    ("jam_not_dissipated", "haptic", "automated"): (0.5, 0.4795),
    ("collision_after_failure", "haptic", "automated"): (3.2, 0.073638),
}


@dataclass(frozen=True)
class TestResult:
    """A test's statistic, p-value, the number of pairs it used and its effect size.

    Paired t: ``effect`` is Cohen's d_z, the mean difference over the standard deviation
    of the differences (Lakens 2013), and ``diff``, ``ci`` the mean difference with its
    95 % confidence interval. McNemar: ``effect`` the odds ratio of the discordant pairs
    ``b / c`` (inf when c = 0, NaN without discordant pairs; Agresti 2002, 10.1), and
    ``diff`` the number of discordant pairs.
    """

    statistic: float
    pvalue: float
    n: int
    effect: float = float("nan")
    diff: float = float("nan")
    ci: tuple[float, float] = (float("nan"), float("nan"))


def paired_t(a: Sequence[float], b: Sequence[float]) -> TestResult:
    """Paired t-test of ``a`` against ``b`` (pairs with a missing value are dropped).

    The statistic is ``mean(a - b) / (std(a - b) / sqrt(n))``, as ``scipy.stats.ttest_rel``.
    Identical differences (no spread) give statistic 0 and p-value 1 if they are all 0;
    otherwise the test is undefined (the statistic would be infinite): NaN for both, so no
    infinite number is recorded and no significance claimed.
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 2:
        return TestResult(float("nan"), float("nan"), int(x.size))
    d = x - y
    if np.all(d == d[0]):  # no spread: the t statistic degenerates
        if d[0] == 0:
            return TestResult(0.0, 1.0, int(x.size), 0.0, 0.0, (0.0, 0.0))
        return TestResult(float("nan"), float("nan"), int(x.size), diff=float(d[0]))
    sd = float(np.std(d, ddof=1))
    t = float(np.mean(d)) / (sd / np.sqrt(d.size))
    lo, hi = mean_ci(d)
    return TestResult(
        t,
        t_two_sided_p(t, d.size - 1),
        int(x.size),
        float(np.mean(d)) / sd,
        float(np.mean(d)),
        (lo, hi),
    )


SMALL_N = 10
"""Below this many values an interval or a test is fragile: the reports say so."""


def mean_ci(
    values: Sequence[float],
    level: float = 0.95,
    metric: str | None = None,
    bounds: tuple[float, float] | None = None,
) -> tuple[float, float]:
    """The ``level`` confidence interval of the mean (Student's t; NaN below two values),
    truncated to the values ``metric`` can take (its registered bounds,
    :func:`hsc_cosim.metrics.registry.bounds`: a speed's spread is not negative, a share not
    above 1) or to ``bounds``: a truncated t interval, as the reports state."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return float("nan"), float("nan")
    half = t_quantile(0.5 + level / 2, v.size - 1) * np.std(v, ddof=1) / np.sqrt(v.size)
    lo, hi = bounds if bounds is not None else metric_bounds(metric or "")
    return float(max(np.mean(v) - half, lo)), float(min(np.mean(v) + half, hi))


def binomial_ci(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a rate ``k / n``."""
    if n == 0:
        return float("nan"), float("nan")
    a = (1.0 - level) / 2.0
    lo = 0.0 if k == 0 else float(special.betaincinv(k, n - k + 1, a))
    hi = 1.0 if k == n else float(special.betaincinv(k + 1, n - k, 1.0 - a))
    return lo, hi


def poisson_ci(k: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Garwood 1936) interval of the mean of a Poisson count ``k``."""
    a = (1.0 - level) / 2.0
    lo = 0.0 if k == 0 else float(special.chdtri(2 * k, 1.0 - a) / 2.0)
    return lo, float(special.chdtri(2 * k + 2, a) / 2.0)


def kaplan_meier(times: Sequence[float], censored: Sequence[bool]) -> tuple[np.ndarray, np.ndarray]:
    """The Kaplan-Meier estimate of survival (Kaplan & Meier 1958): ``(t, S)`` with
    ``S[i]`` the share still alive just after ``t[i]`` (``t[0] = 0``, ``S[0] = 1``), each
    observed end multiplying by ``1 - d / n_at_risk``; a censored value (only known to
    exceed its time) leaves the risk set without an end."""
    t = np.asarray(times, dtype=float)
    c = np.asarray(censored, dtype=bool)
    ok = np.isfinite(t)
    t, c = t[ok], c[ok]
    out_t, out_s, s = [0.0], [1.0], 1.0
    for u in np.unique(t[~c]):
        at_risk = np.count_nonzero(t >= u)
        ended = np.count_nonzero((t == u) & ~c)
        s *= 1.0 - ended / at_risk
        out_t.append(float(u))
        out_s.append(s)
    return np.asarray(out_t), np.asarray(out_s)


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values (Holm 1979): family-wise error at most alpha.

    The k-th smallest of m p-values is multiplied by ``m - k + 1``, made monotone and
    capped at 1; NaN p-values (undefined tests) stay NaN and do not count in ``m``.
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(np.isfinite(p))
    order = ok[np.argsort(p[ok], kind="stable")]
    m = order.size
    adjusted = np.maximum.accumulate((m - np.arange(m)) * p[order]) if m else order
    out[order] = np.minimum(adjusted, 1.0)
    return out


def mcnemar(a: Sequence[bool], b: Sequence[bool]) -> TestResult:
    """McNemar's test with continuity correction for paired events.

    ``a[i]``, ``b[i]``: whether the event happened for participant ``i`` in condition A, B.
    With ``b_ = #(a and not b)`` and ``c_ = #(b and not a)``, the statistic is
    ``(|b_ - c_| - 1)^2 / (b_ + c_)``, chi-square with 1 dof. Without discordant pairs
    the test is undefined (no information on a difference): statistic and p-value NaN,
    so it is printed as such and never counted among the tests Holm adjusts.
    """
    x, y = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    b_ = int(np.count_nonzero(x & ~y))
    c_ = int(np.count_nonzero(~x & y))
    if b_ + c_ == 0:
        return TestResult(float("nan"), float("nan"), int(x.size), diff=0.0)
    chi2 = (abs(b_ - c_) - 1.0) ** 2 / (b_ + c_)
    odds = b_ / c_ if c_ else float("inf")
    return TestResult(
        float(chi2), float(special.chdtrc(1, chi2)), int(x.size), odds, float(b_ + c_)
    )


def _paired(table: pd.DataFrame, metric: str, a: str, b: str) -> tuple[np.ndarray, np.ndarray]:
    wide = table.pivot(index="participant", columns="condition", values=metric)
    both = wide[[a, b]].dropna()
    return both[a].to_numpy(), both[b].to_numpy()


def with_events(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with the events derived from its flags (``jam_not_dissipated`` from
    ``jam_dissipated``: :attr:`~hsc_cosim.metrics.registry.Metric.negates`), as nullable
    booleans (an undefined flag stays undefined)."""
    out = table.copy()
    for m in of_kind(RING):
        if m.negates is not None and m.negates in out:
            out[m.key] = ~out[m.negates].astype("boolean")
    return out


def compared() -> tuple[tuple[str, tuple[Metric, ...]], ...]:
    """The paper's comparisons by test: its continuous metrics and counts (paired t),
    then its events (McNemar), each between the conditions it names."""
    tested = [m for m in of_kind(RING) if m.compared]
    return (
        ("paired t", tuple(m for m in tested if m.scale != "flag")),
        ("McNemar", tuple(m for m in tested if m.scale == "flag")),
    )


def comparisons(table: pd.DataFrame) -> pd.DataFrame:
    """Every comparison the paper makes, from a per-session metrics table.

    ``table`` has one row per session with ``participant``, ``condition`` and the metric
    columns (the events derived by :func:`with_events`). Returns one row per metric and
    condition pair: the test, the means (or event counts), the statistic, the p-value,
    significance, and the paper's statistic and p-value.
    """
    t = with_events(table)
    present = set(t["condition"])
    rows = []
    for kind, metrics in compared():
        for m in metrics:
            metric = m.key
            if metric not in t:
                continue
            for a, b in combinations([c for c in m.compared if c in present], 2):
                x, y = _paired(t, metric, a, b)
                if kind == "paired t":
                    res = paired_t(x.astype(float), y.astype(float))
                    va, vb = (float(np.mean(v)) if v.size else np.nan for v in (x, y))
                else:
                    res = mcnemar(x.astype(bool), y.astype(bool))
                    va, vb = int(x.astype(bool).sum()), int(y.astype(bool).sum())
                paper = PAPER.get((metric, a, b), (np.nan, np.nan))
                rows.append(
                    {
                        "metric": metric,
                        "a": a,
                        "b": b,
                        "test": kind,
                        "n": res.n,
                        "value_a": va,
                        "value_b": vb,
                        "statistic": res.statistic,
                        "abs_statistic": abs(res.statistic),
                        "pvalue": res.pvalue,
                        "significant": bool(res.pvalue < ALPHA),  # NaN: False
                        "effect": res.effect,
                        "difference": res.diff,
                        "ci_low": res.ci[0],
                        "ci_high": res.ci[1],
                        "paper_statistic": paper[0],
                        "paper_pvalue": paper[1],
                    }
                )
    out = pd.DataFrame(rows)
    if len(out):
        out["pvalue_holm"] = holm(out["pvalue"])
        out["significant_holm"] = out["pvalue_holm"] < ALPHA
    return out
