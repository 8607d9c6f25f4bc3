"""Scale: a 5 km three-lane highway, 5 % equipped, bare SUMO and co-simulation side by side.

Both runs use the same network, demand and seed (the default ``HighwayScenario``,
5400 veh/h on the main road and 600 veh/h on the ramp, for 1200 s: about 1650 vehicles
enter); in the bare run SUMO drives the equipped cars, in the co-simulation the
automated chain (one slot per equipped car) does. FCD output (Parquet) and its conversion to
``trajectories.parquet`` are included in both. Prints real-time factors (target >= 5)
and the co-simulation / bare ratio (target <= 1.3).

Then memory: a one-hour co-simulation with 2000 vehicles (``--memory-flow`` veh/h) in a
child process, whose peak resident memory is printed (target < 1.5 GB).

Run: ``.venv/bin/python benchmarks/highway_scale.py [--duration 1200] [--skip-memory]``.
"""

from __future__ import annotations

import argparse
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

from hsc_cosim.config import HighwayScenario
from hsc_cosim.highway import run_highway_session


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=1200.0)
    ap.add_argument("--penetration", type=float, default=0.05)
    ap.add_argument("--memory-flow", type=float, default=1800.0, help="main road veh/h")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:  # the memory run
        scn = HighwayScenario(duration_s=3600.0, penetration=a.penetration,
                              traffic={"main_veh_per_hour": a.memory_flow,
                                       "ramp_veh_per_hour": 200.0})  # fmt: skip
        r = run_highway_session(scn, Path(a.child))
        print(r.run_info["vehicles_inserted"], r.run_info["trajectory_rows"])
        return
    scn = HighwayScenario(duration_s=a.duration, penetration=a.penetration)
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for bare in (True, False):
            r = run_highway_session(scn, Path(tmp) / ("bare" if bare else "cosim"), bare=bare)
            runs[bare] = r.run_info
    b, c = runs[True], runs[False]
    print(
        f"highway {scn.network.length_m / 1000:g} km x {scn.network.lanes} lanes, "
        f"{a.duration:g} s simulated, {c['vehicles_inserted']} vehicles entered "
        f"({c['max_vehicles_in_network']} at most at once), {c['equipped_inserted']} equipped"
    )
    for name, r in (("bare SUMO", b), ("co-simulation", c)):
        print(
            f"{name:14s}: {r['wall_time_s']:7.2f} s wall, {r['real_time_factor']:6.1f} x real "
            f"time, teleports {r['teleports']}, collisions {len(r['sumo_collisions'])}"
        )
    print(f"ratio co-simulation / bare = {c['wall_time_s'] / b['wall_time_s']:.3f} (target <= 1.3)")
    if a.skip_memory:
        return
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, __file__, "--child", str(Path(tmp) / "hour")],
                             capture_output=True, text=True, check=True).stdout.split()  # fmt: skip
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(
        f"one hour, {out[0]} vehicles, {int(out[1]):,} trajectory rows: peak resident "
        f"memory {peak_mb:.0f} MB (target < 1536 MB)"
    )


if __name__ == "__main__":
    main()
