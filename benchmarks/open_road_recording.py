"""How to record every car of an open road: SUMO's FCD output, getters, or subscriptions.

For a layout (``phantom``: the closed three-lane ring of ``scenarios/phantom_highway.yaml``,
every car in the network from the start; ``highway``: the on-ramp highway of
``scenarios/highway.yaml``, lengthened with its flows scaled so that about as many cars
are in it once it has filled) and a number of cars, the co-simulation writes the network
and routes (:func:`hsc_cosim.sumo.routes.build_road`); then three plain libsumo processes run them
for
``--duration`` seconds, SUMO driving every car, each recording what the open road's
trajectories hold (x, y, speed, acceleration, lane, lane position) of every car every
step in its own way:

- ``fcd``: SUMO's FCD output as Parquet (``--fcd-output``), nothing read in Python;
- ``getters``: per step ``getIDList`` and six getters a car into NumPy rows, one Parquet
  row group per 100 steps;
- ``subscriptions``: each car subscribed to the six variables when it departs, per step
  ``getAllSubscriptionResults`` into the same rows.

The on-ramp highway is filled first in each process (untimed; SUMO's FCD is written from
the start): filling 3,000 cars' worth of road takes about 6,000 simulated seconds, so by
default it is measured at 300 cars only (``--highway-cars``).

And ``none`` (SUMO stepping, nothing recorded) for scale. Prints each one's time per
simulated second, best of ``--repeat``.

Run: ``.venv/bin/python benchmarks/open_road_recording.py [--cars 300 3000 10000]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.sumo.routes import build_road

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("none", "fcd", "getters", "subscriptions")

CHILD = r"""
import sys, time
import numpy as np, libsumo
import pyarrow as pa, pyarrow.parquet as pq
net, routes, duration, method, out, state = sys.argv[1:7]
args = ["sumo", "-n", net, "-r", routes, "--step-length", "0.1", "--no-step-log", "true",
        "--no-warnings", "true", "--time-to-teleport", "-1", "--collision.action", "warn"]
warm_cars, warm_end = (float(x) for x in state.split(":")) if state != "-" else (0, 0)
if method == "fcd":
    args += ["--fcd-output", out, "--fcd-output.attributes", "x,y,speed,acceleration,lane,pos"]
libsumo.start(args)
v = libsumo.vehicle
while v.getIDCount() < warm_cars and libsumo.simulation.getTime() < warm_end:
    libsumo.simulationStep()  # fill the road first (untimed; FCD written already)
steps = round(float(duration) / 0.1)
V = libsumo.constants
VARS = (V.VAR_POSITION, V.VAR_SPEED, V.VAR_ACCELERATION, V.VAR_LANE_ID, V.VAR_LANEPOSITION)
rows, writer = [], None
def flush():
    global writer, rows
    if not rows:
        return
    t = pa.table({k: np.concatenate([r[k] for r in rows]) for k in rows[0]})
    writer = writer or pq.ParquetWriter(out, t.schema, compression="zstd")
    writer.write_table(t)
    rows = []
t0 = time.perf_counter()
for k in range(steps):
    libsumo.simulationStep()
    if method == "getters":
        ids = v.getIDList()
        xy = np.array([v.getPosition(i) for i in ids]).reshape(-1, 2)
        rows.append({"t": np.full(len(ids), k * 0.1), "id": np.array(ids, dtype=object),
                     "x": xy[:, 0], "y": xy[:, 1],
                     "speed": np.fromiter(map(v.getSpeed, ids), float, len(ids)),
                     "accel": np.fromiter(map(v.getAcceleration, ids), float, len(ids)),
                     "lane": np.array([v.getLaneID(i) for i in ids], dtype=object),
                     "pos": np.fromiter(map(v.getLanePosition, ids), float, len(ids))})
    elif method == "subscriptions":
        if k == 0:
            for i in v.getIDList():
                v.subscribe(i, VARS)
        for i in libsumo.simulation.getDepartedIDList():
            v.subscribe(i, VARS)
        res = v.getAllSubscriptionResults()
        ids = list(res)
        vals = list(res.values())
        xy = np.array([r[V.VAR_POSITION] for r in vals]).reshape(-1, 2)
        rows.append({"t": np.full(len(ids), k * 0.1), "id": np.array(ids, dtype=object),
                     "x": xy[:, 0], "y": xy[:, 1],
                     "speed": np.array([r[V.VAR_SPEED] for r in vals]),
                     "accel": np.array([r[V.VAR_ACCELERATION] for r in vals]),
                     "lane": np.array([r[V.VAR_LANE_ID] for r in vals], dtype=object),
                     "pos": np.array([r[V.VAR_LANEPOSITION] for r in vals])})
    if len(rows) == 100:
        flush()
n = v.getIDCount()
flush()
if writer is not None:
    writer.close()
libsumo.close()
print(time.perf_counter() - t0, n)
"""


def build(layout: str, cars: int, tmp: Path) -> tuple[Path, Path, str]:
    """The network and routes of ``layout`` with about ``cars`` cars (one bare step)."""
    if layout == "phantom":
        base = load_scenario(ROOT / "scenarios" / "phantom_highway.yaml")
        net = base.network
        length_m = cars / (base.traffic.density_veh_per_km_lane * net.lanes) * 1000.0
        update = {"network": net.model_copy(update={"length_m": length_m}), "max_equipped": 1}
    else:
        base = load_scenario(ROOT / "scenarios" / "highway.yaml")
        scale = cars / 300.0  # the default 5 km holds about 300 cars once filled
        net = base.network
        length_m = net.length_m * scale
        update = {
            "network": net.model_copy(update={"length_m": length_m}),
            "jam_trigger": base.jam_trigger.model_copy(update={"enabled": False}),
            "duration_s": round(3.0 * length_m / 25.0),
        }
    scn = base.model_copy(update={"penetration": 0.0, **update})
    s = tmp / f"{layout}{cars}"
    s.mkdir()
    routes = s / "routes.rou.xml"
    net_file = build_road(scn, s, routes, {}).net_file
    state = "-"  # the closed ring holds every car from the start
    if layout == "highway":  # fill it first: about as many cars as it holds, untimed
        state = f"{0.95 * cars}:{scn.duration_s}"
    return net_file, routes, state


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cars", type=int, nargs="+", default=[300, 3000, 10000])
    ap.add_argument("--layouts", nargs="+", default=["phantom", "highway"])
    ap.add_argument("--highway-cars", type=int, nargs="+", default=[300])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    print("layout   cars   in network   " + "   ".join(f"{m} [s/sim s]" for m in METHODS))
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for layout in a.layouts:
            for cars in a.cars if layout == "phantom" else a.highway_cars:
                net, routes, state = build(layout, cars, tmp)
                best, n = {}, 0
                for m in METHODS:
                    times = []
                    for _ in range(a.repeat):
                        p = subprocess.run(
                            [
                                sys.executable,
                                "-c",
                                CHILD,
                                str(net),
                                str(routes),
                                str(a.duration),
                                m,
                                str(tmp / "rec.parquet"),
                                state,
                            ],
                            check=True,
                            capture_output=True,
                            text=True,
                        )
                        t, n = p.stdout.split()
                        times.append(float(t) / a.duration)
                    best[m] = min(times)
                print(
                    f"{layout:8s} {cars:5d}  {int(n):10d}   "
                    + "   ".join(f"{best[m]:{len(m) + 10}.4f}" for m in METHODS)
                )
                sys.stdout.flush()


if __name__ == "__main__":
    start = time.perf_counter()
    main()
    print(f"({time.perf_counter() - start:.0f} s)")
