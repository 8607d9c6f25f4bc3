"""Several synthetic populations, one study each, pooled: rates and means with 95 % intervals.

A validation directory (``hsc-cosim study ... --population-seeds 11-20``) holds one study per
population seed (``pop<seed>/``, each a whole study directory with its own report) and, here,
``populations.csv`` (a row per population), ``pooled.csv`` (every metric pooled over all
participants, with its interval, beside the paper) and ``report.md``.

- Counts (jam not dissipated, collision after the failure) are pooled rates with the exact
  (Clopper-Pearson) 95 % binomial interval; the paper's 9/24 (manual), 2/24 (haptic), 0/24
  (automated) and 0/24, 5/24 have theirs beside them.
- Means come with the 95 % t interval over participants.
- The paper's tests are repeated on the pooled participants (paired over each population's
  participant), and per population the number of the paper's 20 comparisons whose
  significance at 0.05 agrees with the paper's.
- The predictive check (:func:`predictive_check`): is the paper's experiment one draw of
  ours? For each of the paper's 20 statistics (|t| of its paired t-tests, McNemar's
  chi-square) and its five event rates, the 5th, 50th and 95th percentile of the
  populations' studies' values, the paper's value, its percentile among them and whether it
  lies inside their central 90 % (``predictive.csv``, ``predictive_check.png``). The paper
  gives its means only as box plots, so they are not checked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.document import fmt_cell
from hsc_cosim.analysis.report import stats_table
from hsc_cosim.analysis.stats import (
    ALPHA,
    PAPER,
    binomial_ci,
    comparisons,
    mean_ci,
    with_events,
)

from hsc_cosim.metrics.registry import POOLED as POOLED_TABLE
from hsc_cosim.metrics.registry import RING, of_kind
from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
from hsc_cosim.storage.atomic import write_csv, write_text

POOLED_METRICS = of_kind(RING, POOLED_TABLE)
"""The pooled metrics, in the registry's order."""
PAPER_EVENTS = {m.key: dict(m.paper_counts) for m in POOLED_METRICS if m.paper_counts}
"""The paper's event counts per condition (section IV, of 24)."""
ORDERED = tuple(m.key for m in of_kind(RING) if m.paper_ordered)
"""The paper's order automated < haptic < manual (each population is checked against it)."""
MEANS = (*ORDERED, *(m.key for m in POOLED_METRICS if m.scale != "flag" and m.key not in ORDERED))
"""The pooled means: the ordered metrics first (the paper's headline), then the others."""


def agreement(stats: pd.DataFrame) -> int:
    """How many of the paper's comparisons have the paper's significance at 0.05."""
    n = 0
    for r in stats.to_dict("records"):
        paper = PAPER.get((r["metric"], r["a"], r["b"]))
        if paper is not None and np.isfinite(r["pvalue"]):
            n += bool(r["pvalue"] < ALPHA) == bool(paper[1] < ALPHA)
    return n


def population_row(seed: int, ok: pd.DataFrame) -> dict:
    """One population's headline: undissipated and collision counts, order, agreement."""
    ev = with_events(ok)
    row: dict = {"population_seed": seed, "sessions": len(ok)}
    for metric, conds in PAPER_EVENTS.items():
        for c in conds:
            d = ev.loc[ev["condition"] == c, metric].dropna()
            row[f"{metric}_{c}"] = f"{int(d.astype(bool).sum())}/{len(d)}"
    driven = ok[ok["condition"] != "automated"]  # a driver's own contact, not the failure's
    row["driver_contacts"] = int(
        ((driven["collisions"].fillna(0) > 0) & ~driven["collision_after_failure"].eq(True)).sum()
    )
    means = ok.groupby("condition")[list(ORDERED)].mean(numeric_only=True)
    row["ordered_as_paper"] = int(
        sum(
            all(c in means.index for c in PAPER_CONDITIONS)
            and means.loc["automated", k] < means.loc["haptic", k] < means.loc["manual", k]
            for k in ORDERED
        )
    )
    row["agree_with_paper"] = agreement(comparisons(ok))
    return row


def pooled_table(ok: pd.DataFrame) -> pd.DataFrame:
    """Every event rate and mean per condition, pooled, with its 95 % interval and the paper's."""
    ev = with_events(ok)
    rows = []
    for metric, conds in PAPER_EVENTS.items():
        for c in conds:
            d = ev.loc[ev["condition"] == c, metric].dropna().astype(bool)
            k, n = int(d.sum()), len(d)
            lo, hi = binomial_ci(k, n)
            pk = PAPER_EVENTS[metric][c]
            plo, phi = binomial_ci(pk, 24)
            rows.append(
                {
                    "metric": metric,
                    "condition": c,
                    "value": k / n if n else np.nan,
                    "ci_low": lo,
                    "ci_high": hi,
                    "count": f"{k}/{n}",
                    "paper": pk / 24,
                    "paper_ci_low": plo,
                    "paper_ci_high": phi,
                }
            )
    for metric in MEANS:
        if metric not in ok:
            continue
        for c in PAPER_CONDITIONS:
            v = pd.to_numeric(ok.loc[ok["condition"] == c, metric], errors="coerce").to_numpy()
            v = v[np.isfinite(v)]
            m = float(v.mean()) if v.size else float("nan")
            lo, hi = mean_ci(v, metric=metric)
            rows.append(
                {
                    "metric": metric,
                    "condition": c,
                    "value": m,
                    "ci_low": lo,
                    "ci_high": hi,
                    "count": "",
                }
            )
    return pd.DataFrame(rows)


def load(study: Path) -> pd.DataFrame:
    """The complete sessions of one population's study (its ``metrics.csv``)."""
    metrics = pd.read_csv(study / "metrics.csv")
    return metrics[metrics["status"] == "ok"]


def planned(study: Path) -> tuple[int, int]:
    """``(participants, sessions)`` of one population's study, as planned (``study.json``)."""
    from hsc_cosim.studies.plan import plan_sessions, read_plan

    todo = plan_sessions(read_plan(study))
    return len({s.participant for s in todo}), len(todo)


def participants_text(counts: list[int]) -> str:
    """``24 participants``, or ``3-24 participants`` when the studies differ."""
    lo, hi = min(counts, default=0), max(counts, default=0)
    return f"{lo} participants" if lo == hi else f"{lo}-{hi} participants"


POOLED = (
    "populations.csv",
    "pooled.csv",
    "pooled_stats.csv",
    "predictive.csv",
    "predictive_check.png",
    "predictive_check.pdf",
    "report.md",
)
"""A validation directory's pooled files (rebuilt, never left stale)."""


def remove_pooled(out: Path) -> None:
    """Delete the pooled files first, so a failed pooling never leaves an old report."""
    for name in POOLED:
        (Path(out) / name).unlink(missing_ok=True)


def analyze_populations(out: Path, seeds: list[int]) -> Path:
    """``populations.csv``, ``pooled.csv``, ``pooled_stats.csv``, ``report.md`` of ``out``."""
    out = Path(out)
    remove_pooled(out)
    per, frames, studies, people, incomplete = [], [], [], [], []
    for seed in seeds:
        ok = load(out / f"pop{seed}")
        n_people, n_sessions = planned(out / f"pop{seed}")
        people.append(n_people)
        if len(ok) < n_sessions:
            incomplete.append(f"pop{seed} ({n_sessions - len(ok)} of {n_sessions} failed)")
        studies.append(ok)
        per.append(population_row(seed, ok) | {"failed": n_sessions - len(ok)})
        frames.append(
            ok.assign(participant=ok["participant"] + 100_000 * seed, population_seed=seed)
        )
    table = pd.DataFrame(per)
    write_csv(table, out / "populations.csv")
    pooled = pd.concat(frames, ignore_index=True)
    summary = pooled_table(pooled)
    write_csv(summary, out / "pooled.csv")
    tests = comparisons(pooled)
    write_csv(tests, out / "pooled_stats.csv")
    check = predictive_check(studies)
    write_csv(check, out / "predictive.csv")
    strips(check, out / "predictive_check.png", participants_text(people))
    n = pooled["participant"].nunique()
    warn = (
        [
            f"> **Incomplete populations**: {', '.join(incomplete)}: their failed "
            "sessions are left out of every table below (see each population's report; "
            "`--resume` runs them again).",
            "",
        ]
        if incomplete
        else []
    )
    lines = [
        f"# Validation: {len(seeds)} populations of synthetic participants",
        "",
        f"Population seeds {', '.join(map(str, seeds))}: {n} participants, {len(pooled)} "
        "complete sessions. Rates with exact 95 % binomial intervals, means with 95 % t "
        "intervals; the paper's counts are of 24.",
        "",
        *warn,
        "## Per population",
        "",
        _markdown(table),
        "",
        "## Pooled",
        "",
        _pooled_markdown(summary),
        "",
        "## The paper's tests on the pooled participants",
        "",
        stats_table(tests),
        "",
        *_predictive_markdown(check, len(seeds), participants_text(people)),
    ]
    report = out / "report.md"
    write_text("\n".join(lines) + "\n", report)
    return report


def _markdown(df: pd.DataFrame) -> str:
    head = "| " + " | ".join(df.columns) + " |"
    rows = ["| " + " | ".join(str(v) for v in r) + " |" for r in df.itertuples(index=False)]
    return "\n".join([head, "|" + "---|" * len(df.columns), *rows])


def _pooled_markdown(summary: pd.DataFrame) -> str:
    lines = [
        "| metric | condition | pooled | 95 % interval | paper | paper's 95 % interval |",
        "|---|---|---|---|---|---|",
    ]
    for r in summary.to_dict("records"):
        rate = bool(r["count"])
        if rate and r["count"].endswith("/0"):  # no session defines it: nothing to pool
            value = ci = "- (no sessions)"
        elif rate:
            value = f"{r['count']} ({100 * r['value']:.0f} %)"
            ci = f"{100 * r['ci_low']:.0f}-{100 * r['ci_high']:.0f} %"
        else:
            value = fmt_cell(r["value"], 3)
            ci = (
                f"{fmt_cell(r['ci_low'], 3)} to {fmt_cell(r['ci_high'], 3)}"
                if np.isfinite(r["ci_low"])
                else "-"
            )
        paper = f"{100 * r['paper']:.0f} %" if rate else "-"
        pci = f"{100 * r['paper_ci_low']:.0f}-{100 * r['paper_ci_high']:.0f} %" if rate else "-"
        lines.append(f"| {r['metric']} | {r['condition']} | {value} | {ci} | {paper} | {pci} |")
    return "\n".join(lines)


def percentile_of(value: float, values: np.ndarray) -> float:
    """Where ``value`` falls among ``values``, in percent: the share below it, ties
    counted half (the mid-rank)."""
    v = np.asarray(values, dtype=float)
    return float(100.0 * (np.sum(v < value) + 0.5 * np.sum(v == value)) / v.size)


def predictive_check(studies: list[pd.DataFrame]) -> pd.DataFrame:
    """The paper's 20 statistics and five rates among those of our studies (one per
    population), each: the 5th, 50th and 95th percentile of ours, the paper's value, its
    percentile among ours and whether it lies inside our central 90 % (the 5th to 95th
    percentile, bounds included)."""
    values: dict[tuple[str, str, str, str], list[float]] = {}
    paper: dict[tuple[str, str, str, str], float] = {}
    for ok in studies:
        for r in comparisons(ok).to_dict("records"):
            key = ("statistic", r["metric"], r["a"], r["b"])
            if (r["metric"], r["a"], r["b"]) in PAPER and np.isfinite(r["abs_statistic"]):
                values.setdefault(key, []).append(float(r["abs_statistic"]))
                paper[key] = abs(PAPER[r["metric"], r["a"], r["b"]][0])
        ev = with_events(ok)
        for metric, conds in PAPER_EVENTS.items():
            for c, k in conds.items():
                d = ev.loc[ev["condition"] == c, metric].dropna().astype(bool)
                if len(d):
                    key = ("rate", metric, c, "")
                    values.setdefault(key, []).append(float(d.mean()))
                    paper[key] = k / 24
    rows = []
    for key, vs in values.items():
        v = np.array(vs)
        p5, p50, p95 = np.percentile(v, [5, 50, 95])
        rows.append(
            {
                "kind": key[0],
                "metric": key[1],
                "a": key[2],
                "b": key[3],
                "studies": v.size,
                "p5": p5,
                "p50": p50,
                "p95": p95,
                "paper": paper[key],
                "paper_percentile": percentile_of(paper[key], v),
                "inside": bool(p5 <= paper[key] <= p95),
            }
        )
    return pd.DataFrame(
        rows,
        columns=[
            "kind",
            "metric",
            "a",
            "b",
            "studies",
            "p5",
            "p50",
            "p95",
            "paper",
            "paper_percentile",
            "inside",
        ],
    )


def strips(check: pd.DataFrame, png: Path, people: str = "24 participants") -> Path:
    """One strip per statistic and rate: our studies' central 90 % (a bar), their median
    (a tick) and the paper's value (a diamond, filled when inside)."""
    from hsc_cosim.analysis.style import OKABE_ITO, plt, save_figure

    fig, axes = plt.subplots(1, 2, figsize=(9.0, 6.4), width_ratios=(3, 1.3))
    for ax, kind, label in (
        (axes[0], "statistic", "|t| or McNemar chi-square"),
        (axes[1], "rate", "rate"),
    ):
        rows = check[check["kind"] == kind].reset_index(drop=True)
        y = np.arange(len(rows))[::-1]
        ax.hlines(y, rows["p5"], rows["p95"], color=OKABE_ITO["sky"], lw=5, label="ours: 5-95 %")
        ax.plot(rows["p50"], y, "|", color=OKABE_ITO["blue"], ms=10, label="ours: median")
        for yi, r in zip(y, rows.to_dict("records"), strict=True):
            ax.plot(
                r["paper"],
                yi,
                "D",
                ms=6,
                color=OKABE_ITO["vermillion"],
                mfc=OKABE_ITO["vermillion"] if r["inside"] else "white",
            )
        names = [
            f"{r['metric']} {r['a'][0].upper()}{'-' + r['b'][0].upper() if r['b'] else ''}"
            for r in rows.to_dict("records")
        ]
        ax.set_yticks(y, names, fontsize=7)
        ax.set_xlabel(label)
        ax.grid(axis="y", visible=False)
    axes[0].plot([], [], "D", color=OKABE_ITO["vermillion"], label="paper (open: outside)")
    axes[0].legend(fontsize=7, loc="lower right")
    n = int(check["studies"].max()) if len(check) else 0
    fig.suptitle(f"Is the paper one draw of ours? {n} studies of {people}")
    return save_figure(fig, png)


def _predictive_markdown(check: pd.DataFrame, n: int, people: str = "24 participants") -> list[str]:
    stats, rates = check[check["kind"] == "statistic"], check[check["kind"] == "rate"]
    lines = [
        "## Predictive check: is the paper one draw of ours?",
        "",
        f"Over {n} studies of {people}, one per population: the paper's value "
        f"lies inside our central 90 % for **{int(stats['inside'].sum())} of "
        f"{len(stats)}** statistics and {int(rates['inside'].sum())} of {len(rates)} "
        "rates (`predictive.csv`, `predictive_check.png`).",
        "",
        "| kind | metric | conditions | ours: 5 % | 50 % | 95 % | paper | paper's percentile "
        "| inside |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in check.to_dict("records"):
        conds = f"{r['a']} vs {r['b']}" if r["b"] else r["a"]
        lines.append(
            f"| {r['kind']} | {r['metric']} | {conds} | {r['p5']:.3g} | {r['p50']:.3g}"
            f" | {r['p95']:.3g} | {r['paper']:.3g} | {r['paper_percentile']:.0f} | "
            f"{'yes' if r['inside'] else 'no'} |"
        )
    return [*lines, "", "![predictive check](predictive_check.png)", ""]
