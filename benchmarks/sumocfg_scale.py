"""A researcher's own configuration at scale: the session at 5 % equipped against SUMO alone.

Two networks, each a SUMO configuration as ``hsc-cosim net osm`` writes it (demand by
SUMO's ``randomTrips.py``, step 0.5 s):

- ``nairobi``: ``data/nairobi-cbd.osm.gz`` (576 edges, traffic signals), one departure
  every 3 s for 1800 s (600 cars);
- ``grid``: a ``netgenerate`` city grid (``--size`` x ``--size`` junctions 200 m apart, two
  lanes each way, traffic lights), one departure every ``--period`` s for 1800 s.

Per network, side by side and alternating (``--repeat`` times): the session (``hsc-cosim
run CFG --penetration 0.05``, automated, PI with saturation, a whole process) and SUMO
alone (the ``sumo`` binary on the session's staged configuration with every option the
session added, ``run.json`` ``sumocfg.added``: the same FCD, trip and edge outputs). Prints
both wall times, the largest number of cars in the network at once and the ratio (target:
at most 1.3).

Run: ``.venv/bin/python benchmarks/sumocfg_scale.py [--size 12] [--period 0.25]
[--repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import sumolib
from hsc_cosim.sumo_net.osm import OsmNetwork, build_osm, write_demand, write_osm_scenario

ROOT = Path(__file__).resolve().parents[1]
HSC = ROOT / ".venv" / "bin" / "hsc-cosim"


def nairobi(folder: Path) -> Path:
    net = build_osm(ROOT / "data" / "nairobi-cbd.osm.gz", folder)
    demand = write_demand(net.net_file, folder / "nairobi-cbd.rou.xml", 1, 3.0, 1800.0, 5.0)
    return write_osm_scenario(net, demand, 1800.0)[0]


def grid(folder: Path, size: int, period_s: float) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    net_file = folder / "grid.net.xml"
    subprocess.run(
        [
            sumolib.checkBinary("netgenerate"),
            "--grid",
            "--grid.number",
            str(size),
            "--grid.length",
            "200",
            "--default.lanenumber",
            "2",
            "--tls.guess",
            "true",
            "--no-turnarounds",
            "true",
            "-o",
            str(net_file),
        ],
        check=True,
        capture_output=True,
    )
    net = sumolib.net.readNet(str(net_file))
    edges = [e for e in net.getEdges() if not e.getID().startswith(":")]
    osm = OsmNetwork(net_file, len(edges), sum(e.getLength() for e in edges))
    demand = write_demand(net_file, folder / "grid.rou.xml", 1, period_s, 1800.0, 5.0)
    return write_osm_scenario(osm, demand, 1800.0)[0]


def session(cfg: Path, out: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    subprocess.run(
        [
            str(HSC),
            "run",
            str(cfg),
            "--penetration",
            "0.05",
            "--out",
            str(out),
            "--set",
            "controller.kind=pi_saturation",
            "--force",
        ],
        check=True,
        capture_output=True,
    )
    wall = time.perf_counter() - t0
    return wall, json.loads((out / "run.json").read_text())


def sumo_alone(run: Path, info: dict, tmp: Path) -> float:
    """The ``sumo`` binary on the session's staged configuration and added options, its
    outputs into ``tmp``."""
    args = list(info["sumocfg"]["added"])
    for flag, name in (
        ("--fcd-output", "fcd.parquet"),
        ("--tripinfo-output", "trips.xml"),
        ("--log", "log.txt"),
    ):
        args[args.index(flag) + 1] = str(tmp / name)
    t0 = time.perf_counter()
    subprocess.run(
        [sumolib.checkBinary("sumo"), "-c", str(run / "sumo" / "scenario.sumocfg"), *args],
        check=True,
        capture_output=True,
        cwd=tmp,
    )
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=12, help="grid junctions per side")
    ap.add_argument("--period", type=float, default=0.25, help="grid: s between departures")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        cfgs = {
            "nairobi": nairobi(tmp / "nairobi"),
            f"grid {args.size}x{args.size}": grid(tmp / "grid", args.size, args.period),
        }
        print("| network | cars at once | session [s] | SUMO alone [s] | ratio |")
        print("|---|---|---|---|---|")
        for name, cfg in cfgs.items():
            runs, alone = [], []
            for _ in range(args.repeat):  # alternating: the machine's load hits both
                out = tmp / f"run-{name.split()[0]}"
                wall, info = session(cfg, out)
                runs.append(wall)
                alone.append(sumo_alone(out, info, tmp))
            ratio = [a / b for a, b in zip(runs, alone, strict=True)]
            print(
                f"| {name} ({info['vehicles_inserted']} cars) | "
                f"{info['max_vehicles_in_network']} | {statistics.median(runs):.2f} | "
                f"{statistics.median(alone):.2f} | {min(ratio):.2f}-{max(ratio):.2f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
