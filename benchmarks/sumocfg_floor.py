"""The floor of a ``.sumocfg`` session: a plain libsumo loop with the session's outputs.

A whole process: import libsumo, start the staged configuration of a kept run
(``RUN_DIR/sumo/scenario.sumocfg``) with every option the session added (``run.json``
``sumocfg.added``: its FCD, trip and edge outputs, collision checks), its outputs
redirected into ``OUT_DIR``; step to the end, and each step read every equipped car's
speed, leader and allowed speed and set its speed (every ``--every``-th car that
departs: 10 % by default). No chain, no rules, no conversion, no metrics: what this
costs is the stack's (Python, libsumo, SUMO's outputs); what a session costs beyond it
is our design. Used by ``benchmarks/sumocfg_small.py``.

Run: ``.venv/bin/python benchmarks/sumocfg_floor.py RUN_DIR OUT_DIR [--every 10]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import libsumo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--every", type=int, default=10)
    a = ap.parse_args()
    info = json.loads((a.run / "run.json").read_text())
    added = list(info["sumocfg"]["added"])
    for i, arg in enumerate(added):  # the run's own outputs -> OUT_DIR
        if arg.startswith(str(a.run)):
            added[i] = str(a.out / Path(arg).relative_to(a.run).as_posix().replace("/", "_"))
    cfg = a.run / "sumo" / "scenario.sumocfg"
    libsumo.start(["sumo", "-c", str(cfg), "--no-warnings", "true", *added])
    sim, veh = libsumo.simulation, libsumo.vehicle
    equipped: set[str] = set()
    departed = 0
    end_s = sim.getEndTime()
    while sim.getTime() < end_s - 1e-9:
        libsumo.simulationStep()
        for vid in sim.getDepartedIDList():
            departed += 1
            if departed % a.every == 0:
                equipped.add(vid)
        equipped.difference_update(sim.getArrivedIDList())
        for vid in equipped:
            speed_mps = veh.getSpeed(vid)
            veh.getLeader(vid, 100.0)
            veh.getAllowedSpeed(vid)
            veh.setSpeed(vid, speed_mps + 0.5)  # SUMO's default speed mode keeps it safe
    libsumo.close()


if __name__ == "__main__":
    main()
