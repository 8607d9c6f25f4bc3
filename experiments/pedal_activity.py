"""Within-session activity of the ego's pedals, per condition and jam outcome.

The paper's Fig. 4 text: for the manual and the automated ego "the pedal depression often
reaches 50 %, even after the traffic jam has already been dissipated". For every session
of a study (or of every population of a ``--population-seeds`` directory) over the
analysis window (75 s to the failure or the end): the share of time the accelerator is
above 45 %, its standard deviation, the share of time the brake is pressed and the ego's
speed standard deviation; medians over the sessions::

    .venv/bin/python experiments/pedal_activity.py results/validation
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from hsc_cosim.storage.rundir import read_columns


def session_row(run: Path) -> dict | None:
    """One session's activity; None for an ``idm`` session (no pedals)."""
    info = json.loads((run / "run.json").read_text())
    if info["condition"] == "idm":
        return None
    metrics = json.loads((run / "metrics.json").read_text())
    ego = read_columns(run, "ego", ("t_s", "accelerator", "brake", "speed_mps"), info)
    end = info.get("failure_time_s") or np.inf
    win = (ego["t_s"] >= info["scenario"]["metrics"]["transient_s"]) & (ego["t_s"] < end)
    acc, brake = ego["accelerator"][win], ego["brake"][win]
    return {
        "condition": info["condition"],
        "dissipated": bool(metrics["jam_dissipated"]),
        "accelerator_above_45": float(np.mean(acc > 0.45)),
        "accelerator_std": float(np.std(acc)),
        "brake_pressed": float(np.mean(brake > 0.05)),
        "ego_speed_std_mps": float(np.std(ego["speed_mps"][win])),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study", type=Path, help="a study directory or a --population-seeds one")
    args = p.parse_args()
    rows = (
        session_row(r)
        for r in sorted(args.study.glob("**/runs/*"))
        if (r / "metrics.json").exists()
    )
    df = pd.DataFrame([r for r in rows if r is not None])
    table = df.groupby(["condition", "dissipated"]).agg(
        sessions=("ego_speed_std_mps", "size"),
        **{c: (c, "median") for c in df.columns if c not in ("condition", "dissipated")},
    )
    cols = list(table.columns)
    print("| condition | jam dissipated | " + " | ".join(cols) + " |")
    print("|---|---|" + "---|" * len(cols))
    for (cond, dissipated), row in table.iterrows():
        cells = " | ".join(f"{row[c]:.3g}" for c in cols)
        print(f"| {cond} | {'yes' if dissipated else 'no'} | {cells} |")


if __name__ == "__main__":
    main()
