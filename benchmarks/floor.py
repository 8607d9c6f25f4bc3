"""The floor: a plain libsumo loop on a run's network and routes, as a whole process.

Per step it reads every car's ``getDistance`` and ``getSpeed`` into preallocated rows,
sets the ego's speed (speed mode 32) and steps SUMO; at the end it writes the rows as
one zstd Parquet file (Arrow). With ``--kernel`` it also calls the ring's compiled
step once per step (the chain of the run's condition, ahead of time or numba), as a
session does. What a session costs beyond this is our design; what this costs is the
stack's (Python, libsumo, Arrow). Used by ``benchmarks/sumo_alone.py``.

Run: ``.venv/bin/python benchmarks/floor.py RUN_DIR OUT.parquet [--kernel]``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import libsumo
import numpy as np


def main(run: Path, out: Path, kernel: bool) -> None:
    info = json.loads((run / "run.json").read_text())
    s = run / "sumo"
    libsumo.start(
        [
            "sumo",
            "-n",
            str(s / "ring.net.xml"),
            "-r",
            str(s / "ring.rou.xml"),
            "--step-length",
            str(info["step_length_s"]),
            "--time-to-teleport",
            "-1",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--collision.action",
            "warn",
        ]
    )
    libsumo.simulationStep()
    ids = libsumo.vehicle.getIDList()
    libsumo.vehicle.setSpeedMode(ids[0], 32)
    rows = round(info["end_time_s"] / info["step_length_s"])
    dist, speed = np.zeros((rows, len(ids))), np.zeros((rows, len(ids)))
    get_d, get_v = libsumo.vehicle.getDistance, libsumo.vehicle.getSpeed
    set_v, step = libsumo.vehicle.setSpeed, libsumo.simulationStep
    call = None
    if kernel:
        from hsc_cosim.models.kernels import ahead_of_time, entry_point
        from hsc_cosim.scenario.schema import RingScenario
        from hsc_cosim.session.ring import make_ego
        from hsc_cosim.session.ring_road import EGO_ROW, chain_args, ring_step

        car = make_ego(RingScenario(), info["condition"])
        ch = car.chain
        ego = np.zeros(rows, dtype=EGO_ROW)
        accel = np.zeros_like(speed)
        fixed = (
            accel,
            0.1,
            np.linspace(0, 250, len(ids)),
            np.zeros(len(ids)),
            np.full(len(ids), 4.5),
            264.0,
            ego,
            *chain_args(car),
        )
        call = ahead_of_time(ring_step, 0, 0.0, False, dist, speed, *fixed)
        if call is None:
            ring_step(0, 0.0, False, dist, speed, *fixed)
            call = entry_point(ring_step)
    ego_id = ids[0]
    for k in range(rows):
        d, v = dist[k], speed[k]
        d[:] = [get_d(x) for x in ids]
        v[:] = [get_v(x) for x in ids]
        cmd = v[0]
        if call is not None:
            call(k, k * 0.1, False, dist, speed, *fixed)
            cmd = float(ch.slots[0]["speed_mps"])
        set_v(ego_id, max(cmd, 0.0))
        step()
    libsumo.close()
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(
        pa.table(
            {
                "t_s": np.repeat(np.arange(rows) * 0.1, len(ids)),
                "veh": np.tile(np.arange(len(ids), dtype=np.int8), rows),
                "s_m": dist.ravel(),
                "speed_mps": speed.ravel(),
            }
        ),
        out,
        compression="zstd",
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]), Path(sys.argv[2]), "--kernel" in sys.argv[3:])
