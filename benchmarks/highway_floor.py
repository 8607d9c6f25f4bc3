"""The floor of the 10,000-car co-simulation (``highway_scale.py``), with its own traffic.

A whole process: import libsumo, start SUMO with the options of ``highway_scale.py``'s
SUMO alone with the session's outputs (the co-simulation's network and routes, FCD, trips,
edge emissions when on) and the session's collision checks; at each step read each of
the session's equipped cars as the open road's sensor reads it (speed, leader within
``LOOK_M``, allowed speed) and set it to the speed it drove in the same co-simulation
(recorded every step), in the open roads' speed mode: ``sumocfg_floor.py --replay`` on a
highway. No chain, conversion or metrics: the stack's cost of driving these cars in this
traffic. ``highway_scale.py`` runs it beside each co-simulation and SUMO alone; ``PLAN``
is the co-simulation's, written untimed (``sumocfg_floor.write_plan``).

Run: ``.venv/bin/python benchmarks/highway_floor.py PLAN LOOK_M SUMO_OPTION...``
"""

from __future__ import annotations

import sys
from pathlib import Path

import libsumo
from sumocfg_floor import read_plan, replay


def main() -> None:
    plan, look_m, *options = sys.argv[1:]
    libsumo.start(
        ["sumo", *options, "--collision.action", "warn", "--collision.mingap-factor", "0"]
    )
    replay(read_plan(Path(plan)), float(look_m), lights=False)


if __name__ == "__main__":
    main()
