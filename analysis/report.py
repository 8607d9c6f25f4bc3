"""A study's results section: ``metrics.csv``, ``stats.csv``, ``figures/``, ``report.md``
and the same report as a self-contained ``report.html``.

``python -m hsc_cosim.analysis.report DIR`` (or ``hsc-cosim analyze DIR``) rebuilds all of them from
the exported files in ``DIR`` (``study.json``, ``provenance.json``, the run directories
in ``DIR/runs``) without SUMO. The report says how to rerun the study from it alone: the
command, the seeds, the build, the machine and, in its appendix, the resolved scenario.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.acceptance import acceptance_section
from hsc_cosim.analysis.figures import all_figures, representative
from hsc_cosim.analysis.grid import grid_section
from hsc_cosim.analysis.stats import ALPHA, comparisons, mean_ci, paired_t

from hsc_cosim.metrics.ring import EXTRA_KEYS, METRIC_KEYS, compute_metrics
from hsc_cosim.scenario.kinds import OPEN_ROADS
from hsc_cosim.storage.atomic import read_json, write_csv, write_text
from hsc_cosim.storage.rundir import locked
from hsc_cosim.studies.plan import (
    PROVENANCE,
    check_session,
    plan_sessions,
    read_plan,
    remove_derived,
    session_scenario,
    value_label,
)

PAPER_COUNTS = {  # section IV: out of 24 participants
    "jam not dissipated": {"manual": 9, "haptic": 2, "automated": 0},
    "collision after the failure": {"haptic": 0, "automated": 5},
}
SUMMARY = (
    ("ego_speed_std_mps", "ego speed std [m/s]"),
    ("braking_instances", "braking instances [-]"),
    ("platoon_speed_std_mps", "platoon speed std [m/s]"),
    ("jam_lifetime_s", "jam lifetime [s]"),
    ("throughput_veh_per_min", "throughput [veh/min]"),
    ("mean_speed_mps", "mean speed [m/s]"),
    ("min_gap_after_failure_m", "min gap after failure [m]"),
    ("reaction_time_s", "reaction time after failure [s]"),
)
LABELS = dict(SUMMARY) | {
    "jam_not_dissipated": "jam not dissipated",
    "collision_after_failure": "collision after the failure",
}
DEFINITIONS = (
    (
        "analysis window",
        "from the transient ({transient_s:g} s) to the silent failure "
        "(haptic, automated) or the end of the session (manual)",
    ),
    ("ego speed std", "standard deviation of the ego's speed over the window"),
    (
        "braking instances",
        "brake presses: rising edges of the brake pedal above "
        "{brake_threshold_frac:g} of its travel in the window",
    ),
    (
        "platoon speed std",
        "mean over the 21 cars of each car's speed standard deviation in the window",
    ),
    (
        "jam lifetime",
        "from the transient to the last instant a car stands (slower than "
        "{standstill_speed_mps:g} m/s), or the window length if a car still stands in its last "
        "{sustained_window_s:g} s (the jam is then alive at the end: the lifetime is censored, "
        "only known to exceed the window); 0 if no car stands",
    ),
    (
        "jam not dissipated",
        "a car still stands in the window's last {sustained_window_s:g} s (the paper's count)",
    ),
    ("throughput", "crossings of the ring origin by any car over the session, per minute"),
    ("mean speed", "mean speed of all cars over the window"),
    (
        "min gap after failure",
        "the ego's smallest bumper-to-bumper gap in the {observe_s:g} s after the silent failure",
    ),
    ("reaction time after failure", "from the failure to the driver's first brake press"),
    ("collision after the failure", "the ego's gap reaches 0 after the failure"),
)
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
    rows = []
    for s in plan_sessions(plan):
        rec = recorded.get(s.name, {})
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
        rows.append(row)
    table = pd.DataFrame(rows)
    return table.drop(
        columns=[c for c in ("penetration", "controller", "seed") if table[c].isna().all()]
    )


def fmt_cell(x: object, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and np.isnan(x)):
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, float) and np.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{float(x):.{digits}f}"


def _p(p: float) -> str:
    if not np.isfinite(p):
        return "-"
    return "<0.0001" if p < 1e-4 else f"{p:.4f}"


def _conds(ok: pd.DataFrame) -> list[str]:
    return [c for c in ("idm", "manual", "haptic", "automated") if c in set(ok["condition"])]


def metric_table(metrics: pd.DataFrame) -> tuple[str, list[str]]:
    """Markdown: mean, SD, n and 95 % CI per metric and condition, the event counts beside
    the paper's; and notes on metrics without spread."""
    ok = metrics[metrics["status"] == "ok"]
    lines = ["| metric | condition | n | mean | SD | 95 % CI |", "|---|---|---|---|---|---|"]
    notes = []
    for key, label in SUMMARY:
        for c in _conds(ok):
            v = pd.to_numeric(ok.loc[ok["condition"] == c, key], errors="coerce").dropna()
            sd = v.std(ddof=1) if len(v) > 1 else np.nan
            lo, hi = mean_ci(v, metric=key)
            ci = f"[{fmt_cell(lo)}, {fmt_cell(hi)}]" if np.isfinite(lo) else "-"
            lines.append(
                f"| {label} | {c} | {len(v)} | {fmt_cell(v.mean() if len(v) else None)}"
                f" | {fmt_cell(sd)} | {ci} |"
            )
            if len(v) > 1 and sd == 0:
                notes.append(
                    f"{label}, {c}: every one of the {len(v)} sessions gave "
                    f"{fmt_cell(v.iloc[0])} (no spread, no interval)."
                )
    events = (  # label, flag column, the flag's value that is the event
        ("jam not dissipated", "jam_dissipated", False),
        ("collision after the failure", "collision_after_failure", True),
    )
    lines += ["", "| event | " + " | ".join(_conds(ok)) + " |", "|---|" + "---|" * len(_conds(ok))]
    for label, key, value in events:
        cells = []
        for c in _conds(ok):
            flags = _flags(ok[ok["condition"] == c], key)  # undefined (NA): not counted, not in n
            paper = PAPER_COUNTS[label].get(c)
            paper_text = "" if paper is None else f" (paper {paper}/24)"
            count, n = int(flags.eq(value).sum()), int(flags.notna().sum())
            cells.append(f"{count}/{n}{paper_text}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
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

    for key, label in SUMMARY:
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
                f"| {label} | {c} | {cell(a)} | {cell(b)} | {fmt_cell(t)} | "
                f"{_p(p) if np.isfinite(p) else '-'} |"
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


def _flags(d: pd.DataFrame, key: str) -> pd.Series:
    """An event column as nullable booleans (an undefined metric stays NA)."""
    return d[key].astype("boolean")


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
            LABELS.get(r["metric"], r["metric"]),
            f"{r['a']} vs {r['b']}",
            r["test"],
            str(r["n"]),
            fmt_cell(r["value_a"], 2 if t_test else 0),
            fmt_cell(r["value_b"], 2 if t_test else 0),
            diff,
            fmt_cell(r["abs_statistic"], 3),
            _p(r["pvalue"]) + (" *" if r["significant"] else ""),
            _p(r["pvalue_holm"]) + (" **" if r["significant_holm"] else ""),
            effect,
            fmt_cell(r["paper_statistic"], 3),
            _p(r["paper_pvalue"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def provenance(study: Path, plan: dict, ok: pd.DataFrame) -> tuple[str, list[str]]:
    """The report's title and its provenance block: enough to rerun the study.

    The versions are a verified session's (``ok``), else the study manifest's build.
    """
    scn = plan["scenario"]
    sessions = plan_sessions(plan)
    participants = sorted({s.participant for s in sessions})
    conditions = list(dict.fromkeys(s.condition for s in sessions))
    title = (
        f"{scn['name']}: {len(participants)} participants x {len(conditions)} conditions "
        "(haptic shared control against phantom jams)"
    )
    highway = plan["kind"] in OPEN_ROADS
    if highway:
        rates = sorted({s.penetration for s in sessions})
        seeds = sorted({s.seed if s.seed is not None else scn["seed"] for s in sessions})
        controllers = list(
            dict.fromkeys(s.controller or scn["controller"]["kind"] for s in sessions)
        )

        def n(k: int, what: str) -> str:
            return f"{k} {what}" if k != 1 else f"1 {what.removesuffix('s')}"

        what = (
            f"Configuration study {study.name} (`{Path(scn['sumocfg']).name}`)"
            if plan["kind"] == "sumocfg"
            else f"Highway study {study.name}"
        )
        title = (
            f"{what}: {n(len(rates), 'rates')} x "
            f"{n(len(conditions), 'conditions')} x {n(len(controllers), 'controllers')} x "
            f"{n(len(seeds), 'traffic seeds')}"
        )
        flags = (
            f"--penetrations {','.join(f'{r:g}' for r in rates)} --conditions "
            f"{','.join(conditions)} --controllers {','.join(controllers)} "
            f"--traffic-seeds {','.join(map(str, seeds))}"
        )
    versions = plan["versions"]
    if len(ok):
        versions = read_json(study / "runs" / str(ok["session"].iloc[0]) / "run.json")["versions"]
    try:
        calls = read_json(study / PROVENANCE)["invocations"]
    except (OSError, ValueError, KeyError):
        calls = []
    digest = hashlib.sha256(scenario_text(plan).encode()).hexdigest()
    lines = [
        f"- **Scenario**: `{scn['name']}`, resolved (its file with every override applied: "
        f"the appendix, whose text has SHA-256 `{digest[:16]}`); overrides: "
        + (", ".join(f"`{o}`" for o in plan["overrides"]) or "none"),
        (
            f"- **Seeds**: traffic seeds {', '.join(map(str, seeds))} ("
            + (
                "SUMO's and the equipped cars' draw; the demand is the configuration's"
                if plan["kind"] == "sumocfg"
                else "SUMO's and the demand's"
            )
            + "), "
            f"population seed {scn['population']['seed']}; rates "
            f"{', '.join(f'{100 * r:g} %' for r in rates)}, conditions {', '.join(conditions)}, "
            f"controllers {', '.join(controllers)}"
            if highway
            else f"- **Seeds**: traffic seed {scn['seed']} (each participant's cars and SUMO's "
            f"noise from it and the participant), population seed {scn['population']['seed']}, "
            f"participants {participants[0]}-{participants[-1]}, conditions "
            f"{', '.join(conditions)}"
        ),
        f"- **Build**: hsc-cosim {versions.get('hsc_cosim')} (source digest "
        f"`{versions.get('source_digest')}`), SUMO {versions.get('sumo', '-')}, Python "
        f"{versions.get('python', '-')}, numpy {versions.get('numpy', '-')}",
    ]
    if calls:
        first = calls[0]
        m = first.get("machine", {})
        lines += [
            f"- **Command**: `{first['command']}` in `{first['cwd']}`, started "
            f"{first['started_utc']}; scenario file `{first['scenario_file']}` (SHA-256 "
            f"`{(first.get('scenario_sha256') or '-')[:16]}`)",
            f"- **Commit**: `{first.get('commit') or 'not a git checkout'}`",
            f"- **Machine**: {m.get('platform')}, {m.get('cpu')}, {m.get('cpus')} CPUs, "
            f"Python {m.get('python')}",
        ]
        lines += [f"- **Resumed**: `{c['command']}`, {c['started_utc']}" for c in calls[1:]]
    else:
        lines.append(
            f"- **Command**: not recorded (no `{PROVENANCE}`: a study made before "
            "provenance was kept)"
        )
    grid = "".join(
        f" --grid {k}={','.join(map(value_label, vs))}" for k, vs in plan.get("grid", {}).items()
    )
    synthetic = (
        f"`hsc-cosim study scenario.json --participants {len(participants)} "
        f"--conditions {','.join(conditions)}{grid} --out NEW_DIR`"
    )
    if highway:
        synthetic = f"`hsc-cosim study scenario.json {flags}{grid} --out NEW_DIR`"
    if plan["drivers"] == "live":
        lines.append(
            "- **Rerun**: people's drives cannot be rerun; the same protocol with each "
            "participant in the scenario's own order, per participant `hsc-cosim experiment "
            "scenario.json --participant K --out NEW_DIR` (the appendix saved as "
            f"`scenario.json`); synthetic participants in their place: {synthetic}"
        )
    else:
        lines.append(
            "- **Rerun**: save the appendix as `scenario.json` and run "
            f"{synthetic} (the same seeds give identical files)"
        )
    return title, lines


def small_n_lines(ok: pd.DataFrame, by: tuple[str, ...] = ("condition",)) -> list[str]:
    """A warning when a group (a condition; a highway's line and rate) has fewer than
    :data:`hsc_cosim.analysis.stats.SMALL_N` sessions."""
    from hsc_cosim.analysis.stats import SMALL_N

    counts = ok.groupby(list(by)).size() if len(ok) else pd.Series(dtype=int)
    few = {c: int(n) for c, n in counts.items() if n < SMALL_N}
    if not few:
        return []
    name = (lambda c: c) if len(by) == 1 else (lambda c: " ".join(map(str, c)))
    listing = ", ".join(f"{name(c)} {n}" for c, n in list(few.items())[:6])
    listing += f" and {len(few) - 6} more" if len(few) > 6 else ""
    return [
        f"> **Few sessions** ({listing}; fewer than {SMALL_N}): the intervals and tests "
        "below are fragile; read them as a check that the study runs, not as results.",
        "",
    ]


def live_lines(study: Path, ok: pd.DataFrame) -> list[str]:
    """Human studies: the pedal link of every analysed drive (timeouts, time without a
    pedal, interventions), so a reader sees what the drives went through."""
    rows = []
    for name in ok["session"]:
        live = read_json(study / "runs" / str(name) / "run.json").get("live") or {}
        lost = live.get("pedal_timeouts") or {}
        if lost.get("count"):
            rows.append(f"`{name}` {lost['count']} ({lost.get('lost_s') or 0:.2f} s)")
    from hsc_cosim.lab.live import PEDAL_LOSS_LIMIT_S

    limit = (
        f"a drive ends, incomplete and never analysed, once its pedal is lost for more "
        f"than {PEDAL_LOSS_LIMIT_S:g} s in all"
    )
    if not rows:
        return [f"- **Pedal link**: no pedal timeout in an analysed drive ({limit}).", ""]
    return [
        f"- **Pedal link**: pedal timeouts (time without pedal datagrams) in "
        f"{', '.join(rows)}; {limit}.",
        "",
    ]


def analyze(study: str | Path, recompute: bool = False, compare: Path | None = None) -> Path:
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


def _analyze(study: Path, recompute: bool, compare: Path | None = None) -> Path:
    remove_derived(study)
    plan = read_plan(study)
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
    first = (
        np.logical_and.reduce([metrics[k] == v[0] for k, v in grid.items()])
        if grid
        else (np.ones(len(metrics), dtype=bool))
    )  # the figures: the grid's first cell
    figures, figure_notes = all_figures(study, metrics[first])
    failed = metrics[metrics["status"] == "failed"]
    title, prov = provenance(study, plan, ok)
    table, spread_notes = metric_table(metrics)
    scn = plan["scenario"]
    m = scn["metrics"] | {
        "observe_s": scn["failure"]["observe_s"],
        "cars": scn["traffic"]["n_vehicles"] + 1,
    }
    n_tests = int(stats["pvalue"].notna().sum()) if len(stats) else 0
    parts = [
        f"# {title}",
        "",
        f"{ok['participant'].nunique()} participants, {len(ok)} sessions complete, "
        f"{len(failed)} failed. "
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
        "## Definitions",
        "",
        *(f"- **{name}**: {text.format(**m)}" for name, text in DEFINITIONS),
        "",
        *(
            f"{text.format(m=n_tests, alpha=ALPHA, expected=n_tests * ALPHA)}\n"
            for text in STATISTICS
        ),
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
        lines, grid_figs, grid_caps = grid_section(study, ok, grid, list(SUMMARY))
        parts += lines
        figures |= {p.stem: p for p in grid_figs}
        captions |= grid_caps
    tail, accept_fig = acceptance_section(study, {s.participant for s in plan_sessions(plan)})
    if compare is not None:
        tail = [*compare_section(study, compare, ok), *tail]
    if accept_fig is not None:
        figures["acceptance"] = accept_fig
        captions[accept_fig] = (
            "Acceptance (paper fig. 15): every participant's score per "
            "system; diamonds: means with 95 % intervals."
        )
    return write_report(
        study, parts, figures.values(), failed, captions, title, [*tail, *appendix(plan)]
    )


def no_comparison(ok: pd.DataFrame) -> str:
    """Why the report has no comparison: the paper's tests pair one participant's drives
    in two of manual, haptic and automated; idm (SUMO's car, nobody's drive) runs once,
    a baseline in the tables, never paired."""
    paired = [c for c in _conds(ok) if c != "idm"]
    has = f"this study has only {paired[0]}" if paired else "this study has none"
    idm = (
        "; idm (SUMO drives the ego: nobody's drive) runs once per grid cell as "
        "participant 1, a baseline in the tables above, not a paired condition"
        if "idm" in _conds(ok)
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


def scenario_text(plan: dict) -> str:
    """The resolved scenario as the appendix prints it (and ``scenario.json`` holds)."""
    return json.dumps(plan["scenario"], indent=2, sort_keys=True) + "\n"


def appendix(plan: dict) -> list[str]:
    """The resolved scenario, to rerun the study from the report alone."""
    return ["## Appendix: the resolved scenario", "", "```json", scenario_text(plan) + "```"]


def warning_lines(ok: pd.DataFrame) -> list[str]:
    """The metrics' warnings (undefined metrics and why), one line per distinct warning."""
    if "warnings" not in ok:
        return []
    notes = ok.loc[ok["warnings"].fillna("").astype(str) != "", ["session", "warnings"]]
    if notes.empty:
        return []
    lines = ["**Warnings** (metrics left undefined, and why):", ""]
    for text, group in notes.groupby("warnings", sort=False):
        names = list(group["session"])
        more = f" and {len(names) - 3} more" if len(names) > 3 else ""
        lines.append(f"- {', '.join(names[:3])}{more}: {text}")
    return [*lines, ""]


HTML_STYLE = """body{font-family:system-ui,sans-serif;max-width:70rem;margin:2rem auto;
padding:0 1rem;line-height:1.45;color:#222}
table{border-collapse:collapse;margin:1rem 0;font-size:.85rem}
th,td{border:1px solid #ccc;padding:.25rem .5rem;text-align:left}th{background:#f3f3f3}
img{max-width:100%;border:1px solid #eee}code,pre{background:#f6f6f6}pre{padding:.5rem;
overflow-x:auto;font-size:.8rem}figure{margin:1.5rem 0}figcaption{font-size:.85rem;color:#444}"""


def write_report(
    study: Path,
    parts: list[str],
    figures: Iterable[Path],
    failed: pd.DataFrame,
    captions: dict[Path, str] | None = None,
    title: str | None = None,
    tail: list[str] = (),
) -> Path:
    """``study/report.md`` (figures linked) and ``study/report.html`` (the same content,
    figures embedded: one file that opens in a browser); return the Markdown path."""
    import markdown

    captions = captions or {}
    figures = list(figures)
    md_figs = [
        f"![{p.stem}](figures/{p.name})\n\n*{captions.get(p, '')}* "
        f"([PDF](figures/{p.with_suffix('.pdf').name}))\n"
        for p in figures
    ]
    failures = []
    if len(failed):
        failures = ["## Failed sessions", ""]
        failures += [f"- {r['session']}: {r['reason']}" for r in failed.to_dict("records")]
        failures.append("")
    text = "\n".join([*parts, *md_figs, *tail, *failures]) + "\n"
    write_text(text, study / "report.md")
    placeholder = {p: f"@@FIGURE{i}@@" for i, p in enumerate(figures)}
    source = "\n".join([*parts, *(placeholder[p] + "\n" for p in figures), *tail, *failures])
    body = markdown.markdown(source, extensions=["tables", "fenced_code"])
    for p, mark in placeholder.items():
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        body = body.replace(
            f"<p>{mark}</p>",
            f'<figure><img alt="{p.stem}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(captions.get(p, ''))} "
            f'<a href="figures/{p.with_suffix(".pdf").name}">PDF</a></figcaption></figure>',
        )
    name = html.escape(title or study.name)
    page = (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{name}</title>'
        f"<style>{HTML_STYLE}</style></head><body>\n{body}\n</body></html>\n"
    )
    write_text(page, study / "report.html")
    return study / "report.md"


if __name__ == "__main__":
    print(analyze(sys.argv[1], recompute=True))
