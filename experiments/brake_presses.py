"""Where the ego's brake presses come from: every press of a study, with its situation.

The paper's braking instances are rising edges of the brake pedal over the analysis window
(75 s to the failure). For every press of every ``manual``, ``haptic`` and ``automated``
session of a study (or of every population of a ``--population-seeds`` directory) this
records when it came (before or after the jam's end, ``75 s + jam_lifetime_s``), whether
the session kept the jam, and the situation the foot met: the gap, the closing speed and
the time to collision, the ego's speed and what the controller wanted then (``v_cmd - v``:
below -0.25 m/s it would have braked too, in ``[-0.25, 0]`` it would have coasted). It
prints where the presses are, per condition, and writes every press to ``--csv``::

    .venv/bin/python experiments/brake_presses.py results/calibration --csv presses.csv
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from hsc_cosim.storage.rundir import read_columns

COLUMNS = ("t_s", "brake", "gap_m", "speed_mps", "leader_speed_mps", "v_cmd_mps")


def presses(run: Path) -> tuple[dict, list[dict]] | None:
    """One session's summary and its presses; None for ``idm`` or an unfinished session."""
    info = json.loads((run / "run.json").read_text())
    if info["condition"] == "idm":
        return None
    metrics = json.loads((run / "metrics.json").read_text())
    if metrics.get("jam_lifetime_s") is None:
        return None
    m = info["scenario"]["metrics"]
    ego = read_columns(run, "ego", COLUMNS, info)
    t = ego["t_s"]
    end = info.get("failure_time_s") or float(t[-1])
    win = (t >= m["transient_s"]) & (t <= end)
    pressed = ego["brake"][win] > m["brake_threshold_frac"]
    edges = np.flatnonzero(pressed[1:] & ~pressed[:-1]) + 1
    if pressed.size and pressed[0]:
        edges = np.concatenate(([0], edges))
    jam_end_s = m["transient_s"] + metrics["jam_lifetime_s"]
    session = {
        "run": run.parent.parent.name + "/" + run.name,
        "condition": info["condition"],
        "kept_jam": not metrics["jam_dissipated"],
        "presses": int(edges.size),
        "window_after_jam_s": max(end - jam_end_s, 0.0),
    }
    rows = []
    idx = np.flatnonzero(win)[edges]
    for i in idx:
        closing = ego["speed_mps"][i] - ego["leader_speed_mps"][i]
        rows.append(
            session
            | {
                "t_s": float(t[i]),
                "after_jam": bool(t[i] >= jam_end_s),
                "gap_m": float(ego["gap_m"][i]),
                "speed_mps": float(ego["speed_mps"][i]),
                "closing_mps": float(closing),
                "ttc_s": float(ego["gap_m"][i] / closing) if closing > 0 else np.inf,
                "cmd_minus_v_mps": float(ego["v_cmd_mps"][i] - ego["speed_mps"][i]),
            }
        )
    return session, rows


def summary(sessions: pd.DataFrame, rows: pd.DataFrame) -> None:
    """Print the presses per session by condition and jam outcome, and their situations."""
    print("| condition | kept jam | sessions | presses a session | share of the condition's |")
    print("|---|---|---|---|---|")
    total = sessions.groupby("condition")["presses"].sum()
    for (cond, kept), g in sessions.groupby(["condition", "kept_jam"]):
        share = g["presses"].sum() / max(total[cond], 1)
        print(
            f"| {cond} | {'yes' if kept else 'no'} | {len(g)} | {g['presses'].mean():.2f} "
            f"| {share:.0%} |"
        )
    if rows.empty:
        return
    print(
        "\n| condition | kept jam | when | presses a session | gap m | closing m/s | "
        "TTC s | speed m/s | controller coasts or accelerates |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    n_sessions = sessions.groupby(["condition", "kept_jam"]).size()
    for (cond, kept, after), g in rows.groupby(["condition", "kept_jam", "after_jam"]):
        q = g[["gap_m", "closing_mps", "ttc_s", "speed_mps"]].median()
        ctrl = f"{np.mean(g['cmd_minus_v_mps'] >= -0.25):.0%}" if cond == "haptic" else "-"
        print(
            f"| {cond} | {'yes' if kept else 'no'} | {'after' if after else 'in'} the jam "
            f"| {len(g) / n_sessions[(cond, kept)]:.2f} | {q.gap_m:.1f} | "
            f"{q.closing_mps:.2f} | {q.ttc_s:.1f} | {q.speed_mps:.2f} | {ctrl} |"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("study", type=Path, help="a study directory or a --population-seeds one")
    p.add_argument("--csv", type=Path, help="write every press here")
    p.add_argument("--sessions-csv", type=Path, help="write every session's count here")
    args = p.parse_args()
    found = [
        presses(r) for r in sorted(args.study.glob("**/runs/*")) if (r / "metrics.json").exists()
    ]
    found = [f for f in found if f is not None]
    sessions = pd.DataFrame([s for s, _ in found])
    rows = pd.DataFrame([r for _, rs in found for r in rs])
    summary(sessions, rows)
    if args.csv:
        rows.to_csv(args.csv, index=False)
    if args.sessions_csv:
        sessions.to_csv(args.sessions_csv, index=False)


if __name__ == "__main__":
    main()
