"""A study's results section: ``metrics.csv``, ``stats.csv``, ``figures/``, ``report.md``
and the same report as a self-contained ``report.html``.

``python -m hsc_cosim.analysis.report DIR`` (or ``hsc-cosim analyze DIR``) rebuilds all of them from
the exported files in ``DIR`` (``study.json``, ``provenance.json``, the run directories
in ``DIR/runs``) without SUMO. The report says how to rerun the study from it alone: the
command, the seeds, the build, the machine and, in its appendix, the resolved scenario.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.acceptance import acceptance_section
from hsc_cosim.analysis.document import (
    fmt_cell,
    format_p,
    small_n_lines,
    warning_lines,
    write_report,
)
from hsc_cosim.analysis.figures import all_figures, representative
from hsc_cosim.analysis.grid import grid_section
from hsc_cosim.analysis.parallel import forked_map
from hsc_cosim.analysis.provenance import appendix, live_lines, provenance
from hsc_cosim.analysis.stats import ALPHA, comparisons, mean_ci, paired_t, with_events
from hsc_cosim.analysis.stern import stern_section

from hsc_cosim.metrics.registry import RING, SUMMARY, metric, of_kind
from hsc_cosim.metrics.ring import EXTRA_KEYS, METRIC_KEYS, compute_metrics
from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.storage.atomic import read_json, write_csv
from hsc_cosim.storage.rundir import locked
from hsc_cosim.studies.plan import (
    Session,
    check_session,
    plan_sessions,
    read_plan,
    remove_derived,
    session_scenario,
)

SUMMARY_METRICS = of_kind(RING, SUMMARY)
"""The metrics of the report's tables and definitions, in order (the registry's)."""
QUANTITIES = tuple(m for m in SUMMARY_METRICS if m.scale != "flag")
"""Its quantities (mean, SD, interval per condition), the events (counts) apart."""
WINDOW = (
    "analysis window",
    "from the transient ({transient_s:g} s) to the silent failure "
    "(haptic, automated) or the end of the session (manual)",
)
"""The window every metric but the failure's is measured in (first of the definitions)."""
STATISTICS = (
    "**mean ± SD** is the mean and the sample standard deviation (n - 1) over sessions; the "
    "**95 % CI** is Student's t interval of the mean, truncated to the values the quantity "
    "can take (a spread, a count, a time or a speed is not negative). With fewer than 10 "
    "sessions per condition the intervals and tests are fragile: the report says so.",
    "Continuous metrics: **paired t-test** over participants (each in every condition). "
    "The statistic is given as |t|, the paper's convention; its sign is that of the "
    "difference A - B, shown with its 95 % CI. **Effect size**: Cohen's d_z, the mean "
    "difference over the SD of the differences.",
    "Events: **McNemar's test** with continuity correction, chi-square = "
    "(|b - c| - 1)^2 / (b + c) from the discordant pairs (b: event in A only, c: in B "
    "only). **Effect size**: the odds ratio b / c of the discordant pairs (inf when c = 0). "
    "Without discordant pairs (b = c = 0) the test is undefined: shown as -, and not "
    "counted among the tests Holm adjusts.",
    "**Multiple comparisons**: the table makes {m} tests at alpha = {alpha:g}; were every "
    "null hypothesis true, about {expected:.1f} would still come out significant. The "
    "**Holm** column adjusts the p-values step-down (Holm 1979) so that the chance of any "
    "false positive among them stays below alpha; * marks p < alpha, ** a Holm-adjusted "
    "p < alpha.",
)


def collect_metrics(
    study: Path, recompute: bool = False, compute: Callable[..., dict] = compute_metrics
) -> pd.DataFrame:
    """One row per session of the study's ``study.json``, verified on disk.

    A session is ``ok`` only if its run directory is complete and the study's own
    (:func:`hsc_cosim.studies.plan.check_session`); its metrics come from its ``metrics.json``
    or, with ``recompute``, from its exported files by ``compute``. Every other session
    is ``failed`` with a reason naming the file (the failure recorded in
    ``sessions.csv``, if any, else what the check found), and a run whose files cannot
    be analysed fails alone: it never sinks the analysis.
    """
    study = Path(study)
    plan = read_plan(study)
    recorded = {}
    listing = study / "sessions.csv"
    if listing.exists():
        try:
            old = pd.read_csv(listing, keep_default_na=False, na_values=[""])
            recorded = {r["session"]: r for r in old.to_dict("records")}
        except (OSError, ValueError, KeyError):
            recorded = {}  # a damaged listing: the run directories are the truth
    sessions = plan_sessions(plan)
    jobs = [(study, plan, s, recorded.get(s.name, {}), recompute, compute) for s in sessions]
    # each session's files hashed (and its metrics recomputed): 20-50 ms, on two processes
    rows = forked_map(_session_row, jobs, 2 if len(jobs) >= 8 else 1)
    table = pd.DataFrame(rows)
    return table.drop(
        columns=[c for c in ("penetration", "controller", "seed") if table[c].isna().all()]
    )


def _session_row(
    study: Path, plan: dict, s: Session, rec: dict, recompute: bool, compute: Callable[..., dict]
) -> dict:
    """One session's row of :func:`collect_metrics` (``rec``: its row of ``sessions.csv``)."""
    controller, seed = s.controller, s.seed
    if s.penetration is not None:  # an open road's: the session's own, as it ran
        mine = session_scenario(plan["scenario"], s)
        controller, seed = mine["controller"]["kind"], mine["seed"]
    row = {
        "session": s.name,
        "participant": s.participant,
        "condition": s.condition,
        "penetration": s.penetration,
        "controller": controller,
        "seed": seed,
        "wall_time_s": rec.get("wall_time_s"),
        **(s.grid or {}),
    }
    info, reason = check_session(study, plan, s)
    if reason is None:
        run = study / "runs" / s.name
        try:
            metrics = (
                compute(run, info)
                if recompute or "metrics.json" not in info["files"]
                else read_json(run / "metrics.json")
            )
            flat = {k: v for k, v in metrics.items() if not isinstance(v, dict)}
            row |= {"status": "ok", "reason": ""} | flat  # per_edge: in the run's files
        except Exception as err:  # one bad run is reported, never fatal
            reason = f"{run}: cannot be analysed ({type(err).__name__}: {err})"
    if reason is not None:
        if rec.get("status") == "failed" and rec.get("reason"):
            reason = str(rec["reason"])
        row |= {"status": "failed", "reason": reason}
    if isinstance(row.get("warnings"), list):
        row["warnings"] = "; ".join(row["warnings"])
    return row


def _conds(ok: pd.DataFrame) -> list[str]:
    return [c for c in CONDITIONS if c in set(ok["condition"])]


def metric_table(metrics: pd.DataFrame) -> tuple[str, list[str]]:
    """Markdown: mean, SD, n and 95 % CI per metric and condition, the event counts beside
    the paper's; and notes on metrics without spread."""
    ok = metrics[metrics["status"] == "ok"]
    lines = ["| metric | condition | n | mean | SD | 95 % CI |", "|---|---|---|---|---|---|"]
    notes = []
    for m in QUANTITIES:
        for c in _conds(ok):
            v = pd.to_numeric(ok.loc[ok["condition"] == c, m.key], errors="coerce").dropna()
            sd = v.std(ddof=1) if len(v) > 1 else np.nan
            lo, hi = mean_ci(v, metric=m.key)
            ci = f"[{fmt_cell(lo)}, {fmt_cell(hi)}]" if np.isfinite(lo) else "-"
            lines.append(
                f"| {m.heading} | {c} | {len(v)} | {fmt_cell(v.mean() if len(v) else None)}"
                f" | {fmt_cell(sd)} | {ci} |"
            )
            if len(v) > 1 and sd == 0:
                notes.append(
                    f"{m.heading}, {c}: every one of the {len(v)} sessions gave "
                    f"{fmt_cell(v.iloc[0])} (no spread, no interval)."
                )
    events = with_events(ok)
    lines += ["", "| event | " + " | ".join(_conds(ok)) + " |", "|---|" + "---|" * len(_conds(ok))]
    for m in SUMMARY_METRICS:
        if m.scale != "flag":
            continue
        cells = []
        for c in _conds(ok):
            # undefined (NA): not counted, not in n
            flags = events.loc[events["condition"] == c, m.key].astype("boolean")
            paper = dict(m.paper_counts).get(c)
            paper_text = "" if paper is None else f" (paper {paper}/24)"
            count, n = int(flags.eq(True).sum()), int(flags.notna().sum())
            cells.append(f"{count}/{n}{paper_text}")
        lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
    return "\n".join(lines), notes


def compare_section(study: Path, other: Path, ok: pd.DataFrame) -> list[str]:
    """Markdown: this study's participants beside another study's (human beside synthetic,
    say), per metric and condition: mean [95 % CI] (n) and Welch's t-test; the scenario
    keys in which the studies differ are listed first."""
    from scipy import stats as sps

    from hsc_cosim.studies.plan import scenario_differences

    theirs = collect_metrics(Path(other))
    theirs = theirs[theirs["status"] == "ok"]
    mine_plan, their_plan = read_plan(study), read_plan(Path(other))
    diff = scenario_differences(mine_plan["scenario"], their_plan["scenario"])
    paired = same_people(mine_plan, their_plan)
    how = (
        "paired t-test per metric and condition over the participants both have (the "
        "same synthetic people and traffic: the studies differ only in their settings)"
        if paired
        else "Welch's t-test per metric and condition (unpaired: different people)"
    )
    lines = [
        f"## Compared with `{Path(other).name}`",
        "",
        f"This study ({ok['participant'].nunique()} participants) beside `{other}` "
        f"({theirs['participant'].nunique()} participants); {how}.",
        "",
    ]
    if diff:
        lines += [
            f"The scenarios differ in: {'; '.join(diff[:5])}"
            + (f" (+{len(diff) - 5} more)" if len(diff) > 5 else "")
            + ".",
            "",
        ]
    lines += [
        f"| metric | condition | this study | `{Path(other).name}` | t | p |",
        "|---|---|---|---|---|---|",
    ]

    def cell(v: pd.Series) -> str:
        lo, hi = mean_ci(v, metric=key)
        ci = f" [{fmt_cell(lo)}, {fmt_cell(hi)}]" if np.isfinite(lo) else ""
        return f"{fmt_cell(v.mean() if len(v) else None)}{ci} ({len(v)})"

    for m in QUANTITIES:
        key = m.key
        if key not in ok or key not in theirs:
            continue
        for c in _conds(ok):
            a, b = (
                pd.to_numeric(
                    d[d["condition"] == c].set_index("participant")[key], errors="coerce"
                ).dropna()
                for d in (ok, theirs)
            )
            t = p = np.nan
            if paired:
                both = a.index.intersection(b.index)
                res = paired_t(a[both].to_numpy(), b[both].to_numpy())
                t, p = res.statistic, res.pvalue
            elif len(a) > 1 and len(b) > 1 and (a.std() > 0 or b.std() > 0):
                t, p = sps.ttest_ind(a, b, equal_var=False)
            lines.append(
                f"| {m.heading} | {c} | {cell(a)} | {cell(b)} | {fmt_cell(t)} | "
                f"{format_p(p) if np.isfinite(p) else '-'} |"
            )
    return [*lines, ""]


def same_people(a: dict, b: dict) -> bool:
    """Whether two study plans drive the same people in the same traffic: both synthetic,
    the same population and traffic seeds, some participant in common (then a comparison
    is paired by participant)."""

    def key(plan: dict) -> tuple:
        scn = plan["scenario"]
        return plan["drivers"], scn["population"]["seed"], scn["seed"]

    people = {s.participant for s in plan_sessions(a)} & {s.participant for s in plan_sessions(b)}
    return a["drivers"] == "synthetic" and key(a) == key(b) and bool(people)


def stats_table(stats: pd.DataFrame) -> str:
    """Markdown: every comparison, in the paper's sign convention, with effect sizes, the
    Holm-adjusted p-value and the paper's values beside."""
    lines = [
        "| metric | A vs B | test | n | A | B | A - B [95 % CI] | abs. t or chi-square | p "
        "| Holm p | effect size | paper statistic | paper p |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in stats.to_dict("records"):
        t_test = r["test"] == "paired t"
        diff = (
            f"{fmt_cell(r['difference'])} [{fmt_cell(r['ci_low'])}, {fmt_cell(r['ci_high'])}]"
            if t_test
            else f"{fmt_cell(r['difference'], 0)} discordant"
        )
        effect = f"d_z {fmt_cell(r['effect'])}" if t_test else f"OR {fmt_cell(r['effect'])}"
        cells = [
            metric(r["metric"], RING).heading,
            f"{r['a']} vs {r['b']}",
            r["test"],
            str(r["n"]),
            fmt_cell(r["value_a"], 2 if t_test else 0),
            fmt_cell(r["value_b"], 2 if t_test else 0),
            diff,
            fmt_cell(r["abs_statistic"], 3),
            format_p(r["pvalue"]) + (" *" if r["significant"] else ""),
            format_p(r["pvalue_holm"]) + (" **" if r["significant_holm"] else ""),
            effect,
            fmt_cell(r["paper_statistic"], 3),
            format_p(r["paper_pvalue"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def analyze_ring(study: str | Path, recompute: bool = False, compare: Path | None = None) -> Path:
    """Write ``metrics.csv``, ``stats.csv``, ``figures/``, ``report.md`` and ``report.html``;
    return the Markdown report's path. With ``compare`` (another ring study) the report
    puts this study's participants beside that study's (:func:`compare_section`).

    Holds the study's lock: a study directory that is being written is refused.
    """
    study = Path(study)
    with locked(study, "study"):
        return _analyze(study, recompute, compare)


FIGURE_CAPTIONS = {
    "participant_signals": "The representative participant's gap, speed and pedals in each "
    "condition (paper figs. 4-6); dashed: the silent failure.",
    "neighbour_speeds": "The representative participant's following car, ego and leading car "
    "(paper fig. 7).",
    "boxplots": "Stability and efficiency per condition (paper figs. 8-12): boxes (median, "
    "quartiles, whiskers to 1.5 IQR) with every participant's value; open triangles: jams "
    "alive at the window's end, whose lifetime is censored (left out of the box); last "
    "panel: the Kaplan-Meier share of jams still alive against time, censored lifetimes "
    "included (crosses).",
    "gap_after_failure": "Every participant's gap around the silent failure (paper fig. 13); "
    "crosses: collisions; rings: gaps below 3 m before the failure.",
    "min_gap_after_failure": "Minimum gap in the {observe_s:g} s after the failure (paper fig. "
    "14); crosses: collisions.",
    "time_space": "Time-space diagram of the representative participant's ring: at each "
    "place and second, the speed of the next car to drive over it; black: the ego.",
}


ACCEPTANCE_CAPTION = (
    "Acceptance (paper fig. 15): every participant's score per "
    "system; diamonds: means with 95 % intervals."
)


def _tables(study: Path, plan: dict, recompute: bool) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Write ``metrics.csv`` (every session) and ``stats.csv`` (the paper's comparisons of
    the complete ones, paired within a grid cell); return both tables."""
    metrics = collect_metrics(study, recompute)
    for key in (*METRIC_KEYS, *EXTRA_KEYS):  # a study without a complete session has none
        if key not in metrics:
            metrics[key] = np.nan
    write_csv(metrics, study / "metrics.csv")
    ok = metrics[metrics["status"] == "ok"]
    grid = plan["grid"]
    paired = ok
    if grid:  # a pair: one participant in two conditions at the same grid values
        paired = ok.assign(
            participant=ok["participant"].astype(str)
            + "|"
            + ok[list(grid)].astype(str).agg("|".join, axis=1)
        )
    stats = comparisons(paired)
    write_csv(stats, study / "stats.csv")
    return metrics, stats


def _definition_lines(settings: dict, n_tests: int) -> list[str]:
    """The window's and the metrics' definitions (the registry's), then the statistics."""
    named = (WINDOW, *((q.label, q.definition) for q in SUMMARY_METRICS))
    return [
        *(f"- **{name}**: {text.format(**settings)}" for name, text in named),
        "",
        *(
            f"{text.format(m=n_tests, alpha=ALPHA, expected=n_tests * ALPHA)}\n"
            for text in STATISTICS
        ),
    ]


def _analyze(study: Path, recompute: bool, compare: Path | None = None) -> Path:
    remove_derived(study)
    plan = read_plan(study)
    metrics, stats = _tables(study, plan, recompute)
    ok = metrics[metrics["status"] == "ok"]
    grid = plan["grid"]
    first = (
        np.logical_and.reduce([metrics[k] == v[0] for k, v in grid.items()])
        if grid
        else (np.ones(len(metrics), dtype=bool))
    )  # the figures: the grid's first cell
    figures, figure_notes = all_figures(study, metrics[first])
    failed = metrics[metrics["status"] == "failed"]
    table, spread_notes = metric_table(metrics)
    scn = plan["scenario"]
    m = scn["metrics"] | {
        "observe_s": scn["failure"]["observe_s"],
        "cars": scn["traffic"]["n_vehicles"] + 1,
    }
    n_tests = int(stats["pvalue"].notna().sum()) if len(stats) else 0
    title, header = _header_lines(study, plan, ok, len(failed))
    parts = [
        *header,
        "## Metrics per condition",
        "",
        table,
        "",
        *(f"- {n}" for n in spread_notes),
        "",
        "## Comparisons",
        "",
        stats_table(stats) if len(stats) else no_comparison(ok),
        "",
        *stern_section(_stern_sessions(study, ok, list(grid)), m["cars"]),
        "## Definitions",
        "",
        *_definition_lines(m, n_tests),
        "## Figures",
        "",
        (
            f"Representative participant: {representative(ok)} (median manual platoon speed std)."
            if len(ok)
            else "No session is complete: no figures."
        ),
        "",
        *(f"- {note}" for note in figure_notes),
        "",
    ]
    captions = {figures[k]: FIGURE_CAPTIONS.get(k, "").format(**m) for k in figures}
    if grid:
        cell = ", ".join(f"{k} = {v[0]}" for k, v in grid.items())
        parts[-1:-1] = [
            f"- The figures above are of the grid's first cell ({cell}); the "
            "tables and comparisons pool every cell (pairs within a cell)."
        ]
        lines, grid_figs, grid_caps = grid_section(
            study, ok, grid, [(q.key, q.heading) for q in QUANTITIES]
        )
        parts += lines
        figures |= {p.stem: p for p in grid_figs}
        captions |= grid_caps
    tail, accept_fig = acceptance_section(study, {s.participant for s in plan_sessions(plan)})
    if compare is not None:
        tail = [*compare_section(study, compare, ok), *tail]
    if accept_fig is not None:
        figures["acceptance"] = accept_fig
        captions[accept_fig] = ACCEPTANCE_CAPTION
    return write_report(
        study, parts, figures.values(), failed, captions, title, [*tail, *appendix(plan)]
    )


def _stern_sessions(study: Path, ok: pd.DataFrame, grid: list[str]) -> list[dict]:
    """The complete sessions as :func:`hsc_cosim.analysis.stern.stern_rows` takes them:
    an experiment is a participant in a grid cell; each with its ``metrics.json``."""
    out = []
    for r in ok.to_dict("records"):
        path = study / "runs" / r["session"] / "metrics.json"
        metrics = read_json(path) if path.exists() else {}
        cell = "|".join(str(r[k]) for k in grid)
        out.append(
            {
                "experiment": f"{r['participant']}|{cell}",
                "condition": r["condition"],
                "metrics": metrics,
            }
        )
    return out


def _header_lines(study: Path, plan: dict, ok: pd.DataFrame, failed: int) -> tuple[str, list[str]]:
    """The report's title and its head: who drove, the provenance, notices on the sessions."""
    title, prov = provenance(study, plan, ok)
    return title, [
        f"# {title}",
        "",
        f"{ok['participant'].nunique()} participants, {len(ok)} sessions complete, "
        f"{failed} failed. "
        + (
            "Human participants (`hsc-cosim experiment`, live pedal; orders in `protocol.json`); "
            if plan["drivers"] == "live"
            else "Synthetic participants (the driver model of hsc-cosim); "
        )
        + "the paper's values are from its section IV.",
        "",
        "## Provenance",
        "",
        *prov,
        "",
        *(live_lines(study, ok) if plan["drivers"] == "live" else []),
        *small_n_lines(ok),
        *warning_lines(ok),
    ]


def no_comparison(ok: pd.DataFrame) -> str:
    """Why the report has no comparison: the paper's tests pair one participant's drives
    in two of manual, haptic and automated; idm (SUMO's car, nobody's drive) runs once,
    a baseline in the tables, never paired."""
    paired = [c for c in _conds(ok) if CONDITIONS[c].participant]
    has = f"this study has only {paired[0]}" if paired else "this study has none"
    idm = (
        "; idm (SUMO drives the ego: nobody's drive) runs once per grid cell as "
        "participant 1, a baseline in the tables above, not a paired condition"
        if len(paired) < len(_conds(ok))
        else ""
    )
    if len(paired) >= 2:
        return (
            "No comparison: no participant has complete sessions in two of "
            f"{', '.join(paired)} (see the failed sessions)."
        )
    return (
        "No comparison: the paper's tests pair each participant's drives in two of "
        f"manual, haptic and automated, and {has}{idm}."
    )


if __name__ == "__main__":
    print(analyze_ring(sys.argv[1], recompute=True))
