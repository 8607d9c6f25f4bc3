"""The floor of a ``.sumocfg`` session: a plain libsumo loop with the session's outputs.

A whole process: import libsumo, start the staged configuration of a kept run
(``RUN_DIR/sumo/scenario.sumocfg``) with every option the session added (``run.json``
``sumocfg.added``: its FCD, trip and edge outputs, collision checks), its outputs
redirected into ``OUT_DIR``; step to the end, and each step read every equipped car's
speed, leader and allowed speed and set its speed. No chain, no rules, no conversion, no
metrics: what this costs is the stack's (Python, libsumo, SUMO's outputs); what a session
costs beyond it is our design.

Which cars, at which speed:

- by default every ``--every``-th car that departs (10 %), at its own speed + 0.5 m/s
  (SUMO's default speed mode keeps it safe): SUMO's traffic, barely changed;
- ``--replay PLAN``: the session's own equipped cars, each step at the speed they had in
  the same session recorded every step (``--set output.recording=all``), in the open
  roads' speed mode (8): the traffic the session makes, so SUMO's own work is the
  session's. ``PLAN`` is a JSON file that ``RUN_ALL PLAN --write-plan`` writes first (not
  timed: the floor's process then imports nothing but libsumo and json).

Used by ``benchmarks/sumocfg_small.py``; its replay by ``benchmarks/highway_floor.py``.

Run: ``.venv/bin/python benchmarks/sumocfg_floor.py RUN_DIR OUT_DIR [--every 10]
[--replay PLAN]``, or ``... RUN_ALL PLAN --write-plan``.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import libsumo

RIGHT_OF_WAY = 8  # the open roads' speed mode (hsc_cosim.sumo.bridge)


def write_plan(run_all: Path, plan: Path) -> None:
    """Write ``plan``: step index -> [(equipped car, its recorded speed [m/s])] of a run
    recorded every step."""
    import pyarrow.parquet as pq

    info = json.loads((run_all / "run.json").read_text())
    if info.get("recording", {}).get("setting") != "all":
        raise SystemExit(f"{run_all}: not recorded every step (--set output.recording=all)")
    cols = ["t_s", "veh_id", "is_ego", "speed_mps"]
    table = pq.read_table(run_all / "trajectories.parquet", columns=cols)
    rows = table.filter(table["is_ego"]).to_pydict()
    dt_s = info["recording"]["period_s"]  # every step: SUMO's step length
    steps: dict[int, list[tuple[str, float]]] = defaultdict(list)
    for t_s, vid, v in zip(rows["t_s"], rows["veh_id"], rows["speed_mps"], strict=True):
        steps[round(t_s / dt_s)].append((vid, float(v)))
    plan.write_text(json.dumps(steps))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--replay", type=Path, help="the plan --write-plan wrote")
    ap.add_argument("--write-plan", action="store_true", help="RUN_DIR recorded every step")
    a = ap.parse_args()
    if a.write_plan:
        write_plan(a.run, a.out)
        return
    info = json.loads((a.run / "run.json").read_text())
    added = list(info["sumocfg"]["added"])
    for i, arg in enumerate(added):  # the run's own outputs -> OUT_DIR
        if arg.startswith(str(a.run)):
            added[i] = str(a.out / Path(arg).relative_to(a.run).as_posix().replace("/", "_"))
    cfg = a.run / "sumo" / "scenario.sumocfg"
    libsumo.start(["sumo", "-c", str(cfg), "--no-warnings", "true", *added])
    if a.replay:
        replay(read_plan(a.replay), 100.0, lights=True)
        return
    sim, veh = libsumo.simulation, libsumo.vehicle
    end_s = sim.getEndTime()
    equipped: set[str] = set()
    departed = 0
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
            veh.setSpeed(vid, speed_mps + 0.5)
    libsumo.close()


def read_plan(plan: Path) -> dict[int, list[tuple[str, float]]]:
    """The plan :func:`write_plan` wrote: step index -> [(car, speed [m/s])]."""
    return {int(k): v for k, v in json.loads(plan.read_text()).items()}


def replay(plan: dict[int, list[tuple[str, float]]], look_m: float, lights: bool) -> None:
    """Step the started simulation to its end; at each step read each of the plan's cars
    as the session does (speed, leader within ``look_m``, allowed speed; with ``lights``
    the next light) and set the speed it had the next step, in the open roads' speed
    mode. A car that arrived or teleported in this run and not in that one is skipped."""
    sim, veh = libsumo.simulation, libsumo.vehicle
    dt_s, end_s = sim.getDeltaT(), sim.getEndTime()
    seen: set[str] = set()
    while sim.getTime() < end_s - 1e-9:
        libsumo.simulationStep()
        for vid, speed_mps in plan.get(round(sim.getTime() / dt_s) + 1, ()):
            try:
                if vid not in seen:
                    seen.add(vid)
                    veh.setSpeedMode(vid, RIGHT_OF_WAY)
                veh.getSpeed(vid)
                veh.getLeader(vid, look_m)
                veh.getAllowedSpeed(vid)
                if lights:
                    veh.getNextTLS(vid)
                veh.setSpeed(vid, speed_mps)
            except libsumo.TraCIException:
                pass
    libsumo.close()


if __name__ == "__main__":
    main()
