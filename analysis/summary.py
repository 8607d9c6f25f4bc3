"""Headline metrics of run directories as a plain-text table.

``python -m hsc_cosim.analysis.summary RUN_DIR [RUN_DIR ...]`` prints one row per run.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

COLUMNS = (
    ("jam_lifetime_s", "jam life [s]", "{:.1f}"),
    ("jam_dissipated", "dissipated", "{}"),
    ("platoon_speed_std_mps", "platoon std [m/s]", "{:.3f}"),
    ("ego_speed_std_mps", "ego std [m/s]", "{:.3f}"),
    ("mean_speed_mps", "mean v [m/s]", "{:.2f}"),
    ("ego_mean_gap_m", "ego gap [m]", "{:.2f}"),
    ("braking_instances", "brakings", "{}"),
    ("throughput_veh_per_min", "veh/min", "{:.2f}"),
    ("collisions", "collisions", "{}"),
    ("teleports", "teleports", "{}"),
    ("reaction_time_s", "reaction [s]", "{:.2f}"),
    ("min_gap_after_failure_m", "min gap fail [m]", "{:.2f}"),
    ("collision_after_failure", "crash fail", "{}"),
)


def summary_table(rows: list[tuple[str, dict]]) -> str:
    """A plain-text table of headline metrics, one row per labelled run."""
    head = ["run", *(h for _, h, _ in COLUMNS)]
    body = [
        [label, *("-" if m.get(k) is None else f.format(m[k]) for k, _, f in COLUMNS)]
        for label, m in rows
    ]
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*r) for r in [head, *body])


def main(argv: list[str] | None = None) -> int:
    dirs = [Path(a) for a in (sys.argv[1:] if argv is None else argv)]
    rows = []
    for d in dirs:
        try:
            info = json.loads((d / "run.json").read_text(encoding="utf-8"))
            metrics = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as err:
            print(f"analysis.summary: error: {d}: incomplete run ({err})", file=sys.stderr)
            return 2
        rows.append((f"{info['condition']} seed {info['seed']}", metrics))
    print(summary_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
