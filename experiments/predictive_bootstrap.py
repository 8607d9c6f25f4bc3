"""The predictive check on a few populations, for calibrating: resampled studies.

A ``--population-seeds`` study of 10 populations gives only 10 values of each statistic;
to compare settings on a calibration set this pools their participants (each with their
three sessions, paired) and draws ``--studies`` 24-participant studies with replacement,
then runs the same check as the pooled analysis (``hsc_cosim.analysis.pooled``) on them.
It is a screen, not the validation: the validation runs one study per unseen population::

    .venv/bin/python experiments/predictive_bootstrap.py results/calibration
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from hsc_cosim.analysis.pooled import load, predictive_check


def resampled_studies(directory: Path, n_studies: int, seed: int) -> list[pd.DataFrame]:
    """``n_studies`` studies of 24 participants drawn from every population's participants."""
    pops = sorted(p for p in directory.glob("pop*") if (p / "metrics.csv").exists())
    if not pops:
        raise SystemExit(f"{directory}: no population studies (pop*/metrics.csv)")
    people = [g for p in pops for _, g in load(p).groupby("participant")]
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
    args = p.parse_args()
    check = predictive_check(resampled_studies(args.directory, args.studies, args.seed))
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
