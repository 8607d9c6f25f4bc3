"""Scale: a 5 km three-lane highway, 5 % equipped, bare SUMO and co-simulation side by side.

Both runs use the same network, demand and seed (the default ``HighwayScenario``:
6000 veh/h for 900 s, so 1500 vehicles enter); in the bare run SUMO drives the equipped
cars, in the co-simulation the vectorised automated chain does. FCD output (Parquet)
and its conversion to ``trajectories.parquet`` are included in both. Prints real-time
factors (target >= 5) and the co-simulation / bare ratio (target <= 1.3), and the
peak resident memory of this process.

Run: ``.venv/bin/python benchmarks/highway_scale.py [--duration 900]``.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
from pathlib import Path

from hsc_cosim.config import HighwayScenario
from hsc_cosim.highway import run_highway_session


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=900.0)
    ap.add_argument("--penetration", type=float, default=0.05)
    a = ap.parse_args()
    scn = HighwayScenario(duration_s=a.duration, penetration=a.penetration)
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for bare in (True, False):
            r = run_highway_session(scn, Path(tmp) / ("bare" if bare else "cosim"), bare=bare)
            runs[bare] = r.run_info
    b, c = runs[True], runs[False]
    print(f"highway {scn.network.length_m / 1000:g} km x {scn.network.lanes} lanes, "
          f"{a.duration:g} s simulated, {c['vehicles_inserted']} vehicles entered "
          f"({c['max_vehicles_in_network']} at most at once), {c['equipped_inserted']} equipped")
    for name, r in (("bare SUMO", b), ("co-simulation", c)):
        print(f"{name:14s}: {r['wall_time_s']:7.2f} s wall, {r['real_time_factor']:6.1f} x real "
              f"time, teleports {r['teleports']}, collisions {len(r['sumo_collisions'])}")
    print(f"ratio co-simulation / bare = {c['wall_time_s'] / b['wall_time_s']:.3f} (target <= 1.3)")
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory of this process: {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
