"""The predictive check on a few populations, for calibrating: resampled studies.

A ``--population-seeds`` study of 10 populations gives only 10 values of each statistic;
to compare settings on a calibration set this pools their participants (each with their
three sessions, paired) and draws ``--studies`` 24-participant studies with replacement,
then runs the same check as the pooled analysis (``hsc_cosim.analysis.pooled``) on them.
It is a screen, not the validation: the validation runs one study per unseen population::

    .venv/bin/python experiments/predictive_bootstrap.py results/calibration

``--automated-throughput`` asks a what-if of the same sessions: every automated session's
throughput replaced by one value, to find the level the three throughput statistics need.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.pooled import load, predictive_check


def population_studies(directory: Path, automated_throughput: float | None) -> pd.DataFrame:
    """Every population's sessions (column ``population``), the automated sessions'
    throughput set to ``automated_throughput`` when given."""
    pops = sorted(p for p in directory.glob("pop*") if (p / "metrics.csv").exists())
    if not pops:
        raise SystemExit(f"{directory}: no population studies (pop*/metrics.csv)")
    sessions = pd.concat([load(p).assign(population=p.name) for p in pops])
    if automated_throughput is not None:
        automated = sessions["condition"] == "automated"
        sessions.loc[automated, "throughput_veh_per_min"] = automated_throughput
    return sessions


def resampled_studies(sessions: pd.DataFrame, n_studies: int, seed: int) -> list[pd.DataFrame]:
    """``n_studies`` studies of 24 participants drawn from every population's participants."""
    people = [
        g.drop(columns="population") for _, g in sessions.groupby(["population", "participant"])
    ]
    rng = np.random.default_rng(seed)
    return [
        pd.concat(
            [
                people[j].assign(participant=k + 1)
                for k, j in enumerate(rng.integers(len(people), size=24))
            ]
        )
        for _ in range(n_studies)
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("directory", type=Path, help="a --population-seeds study directory")
    p.add_argument("--studies", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--automated-throughput", type=float, metavar="VEH_PER_MIN")
    p.add_argument(
        "--per-population",
        action="store_true",
        help="one study per population, as the validation reads them (no resampling)",
    )
    args = p.parse_args()
    sessions = population_studies(args.directory, args.automated_throughput)
    if args.per_population:
        studies = [g.drop(columns="population") for _, g in sessions.groupby("population")]
    else:
        studies = resampled_studies(sessions, args.studies, args.seed)
    check = predictive_check(studies)
    for r in check.to_dict("records"):
        what = f"{r['metric']} {r['a']}" + (f" vs {r['b']}" if r["b"] else "")
        print(
            f"{r['kind']:9} {what:48} {r['p5']:7.3f} {r['p50']:7.3f} {r['p95']:7.3f}  "
            f"paper {r['paper']:7.3f}  {'inside' if r['inside'] else 'OUTSIDE'}"
        )
    inside = check.groupby("kind")["inside"].agg(["sum", "size"])
    print(" ".join(f"{k}: {s} of {n} inside" for k, (s, n) in inside.iterrows()))


if __name__ == "__main__":
    main()
