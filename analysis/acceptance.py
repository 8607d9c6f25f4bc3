"""Acceptance of the haptic and the automated system: the paper's tests and figure.

From a study's ``acceptance.csv`` (:mod:`hsc_cosim.lab.questionnaire`): per score (usefulness,
satisfaction) and system a one-sample t-test against 0, and per score a paired t-test
between the systems over the participants who rated both, beside the paper's values
(section IV, "User acceptance"); the acceptance figure (paper fig. 15): each
participant's scores and each system's mean with its 95 % interval.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.stats import mean_ci, paired_t
from hsc_cosim.analysis.style import CONDITION_COLOURS, plt, save_figure

from hsc_cosim.lab import questionnaire as acceptance

SCORES = ("usefulness", "satisfaction")
SCORE_BOUNDS = (-2.0, 2.0)
"""A score is a mean of ratings from -2 to +2 (Van der Laan et al. 1997): so is its interval."""
PAPER = {  # (t, p) as printed: one-sample against 0, and haptic versus automated
    ("usefulness", "haptic"): ("8.0656", "< 0.0001"),
    ("usefulness", "automated"): ("4.5859", "0.0001"),
    ("satisfaction", "haptic"): ("3.1855", "0.0041"),
    ("satisfaction", "automated"): ("2.7080", "0.0125"),
    ("usefulness", "haptic vs automated"): ("2.030", "0.0541"),
    ("satisfaction", "haptic vs automated"): ("0.044", "0.9650"),
}


def acceptance_tests(table: pd.DataFrame) -> pd.DataFrame:
    """One row per test: score, test (a system, or ``haptic vs automated``), n, mean
    [95 % CI], t, p (two-sided), and the paper's t and p."""
    rows = []
    for score in SCORES:
        for system in acceptance.SYSTEMS:
            v = table.loc[table["system"] == system, score].to_numpy(dtype=float)
            one = paired_t(v, np.zeros_like(v))  # a one-sample t-test against 0
            t, p = one.statistic, one.pvalue
            rows.append(_row(score, system, v, t, p))
        wide = table.pivot(index="participant", columns="system", values=score).dropna()
        if set(acceptance.SYSTEMS) <= set(wide.columns) and len(wide) > 1:
            d = (wide["haptic"] - wide["automated"]).to_numpy(dtype=float)
            both = paired_t(wide["haptic"], wide["automated"])
            t, p = both.statistic, both.pvalue
        else:
            d, t, p = np.array([]), np.nan, np.nan
        rows.append(_row(score, "haptic vs automated", d, t, p))
    return pd.DataFrame(rows)


def _row(score: str, test: str, v: np.ndarray, t: float, p: float) -> dict:
    lo, hi = mean_ci(v, bounds=SCORE_BOUNDS if test in acceptance.SYSTEMS else None)
    paper_t, paper_p = PAPER[(score, test)]
    return {
        "score": score,
        "test": test,
        "n": int(v.size),
        "mean": float(np.mean(v)) if v.size else np.nan,
        "ci_low": lo,
        "ci_high": hi,
        "t": float(t),
        "p": float(p),
        "paper_t": paper_t,
        "paper_p": paper_p,
    }


def acceptance_figure(table: pd.DataFrame, out: Path) -> Path:
    """Each participant's usefulness and satisfaction per system, with the means and
    their 95 % intervals (paper fig. 15)."""
    fig, ax = plt.subplots(figsize=(4.8, 3.4))
    rng = np.random.default_rng(0)  # the points' jitter only: the figure is reproducible
    for k, score in enumerate(SCORES):
        for j, system in enumerate(acceptance.SYSTEMS):
            v = table.loc[table["system"] == system, score].to_numpy(dtype=float)
            x = 3 * k + j
            colour = CONDITION_COLOURS[system]
            ax.scatter(
                x + rng.uniform(-0.12, 0.12, v.size),
                v,
                s=10,
                color=colour,
                alpha=0.6,
                label=system if k == 0 else None,
            )
            if v.size:
                lo, hi = mean_ci(v, bounds=SCORE_BOUNDS)
                err = [[v.mean() - lo], [hi - v.mean()]] if np.isfinite(lo) else None
                ax.errorbar(x + 0.3, v.mean(), yerr=err, fmt="D", color=colour, capsize=3)
    ax.axhline(0.0, color="black", lw=0.6)
    ax.set_xticks([0.5, 3.5], ["usefulness", "satisfaction"])
    ax.set_ylim(-2.1, 2.1)
    ax.set_ylabel("Van der Laan score [-2, 2]")
    ax.legend(loc="lower right")
    return save_figure(fig, out)


def acceptance_section(
    study: Path,
    participants: Sequence[int] | None = None,
) -> tuple[list[str], Path | None]:
    """The report's acceptance section and figure (none without ``acceptance.csv``);
    answers of anyone but the study's ``participants`` are refused."""
    table = acceptance.read(study, participants)
    if table.empty:
        return (
            [
                "## Acceptance (Van der Laan)",
                "",
                "No questionnaire answers (`acceptance.csv`): synthetic participants answer none; "
                "`hsc-cosim experiment` asks human participants after the haptic and automated "
                "sessions.",
                "",
            ],
            None,
        )
    tests = acceptance_tests(table)
    from hsc_cosim.storage.atomic import write_csv

    write_csv(tests, Path(study) / "acceptance_stats.csv")
    lines = [
        "## Acceptance (Van der Laan)",
        "",
        f"{table['participant'].nunique()} participants answered (`acceptance.csv`). "
        "Usefulness: mean of items 1, 3, 5, 7, 9; satisfaction: mean of items 2, 4, 6, 8, "
        "items 3, 6, 8 mirrored (van der Laan, Heino & de Waard 1997). One-sample t "
        "against 0 per system; paired t between the systems.",
        "",
        "| score | test | n | mean [95 % CI] | t | p | paper t | paper p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in tests.to_dict("records"):
        ci = f" [{r['ci_low']:.2f}, {r['ci_high']:.2f}]" if np.isfinite(r["ci_low"]) else ""
        mean = f"{r['mean']:.2f}{ci}" if np.isfinite(r["mean"]) else "-"
        t = f"{r['t']:.3f}" if np.isfinite(r["t"]) else "-"
        p = f"{r['p']:.4f}" if np.isfinite(r["p"]) else "-"
        lines.append(
            f"| {r['score']} | {r['test']} | {r['n']} | {mean} | {t} | {p} | "
            f"{r['paper_t']} | {r['paper_p']} |"
        )
    figure = acceptance_figure(table, Path(study) / "figures" / "acceptance.png")
    return [*lines, ""], figure
