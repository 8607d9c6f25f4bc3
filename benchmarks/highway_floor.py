"""The floor of the 10,000-car co-simulation (``highway_scale.py``), as a whole process.

libsumo with the same FCD output, every 20th car (505, as 5 % equipped) read each step as
the open road's sensor reads it (``getSpeed``, ``getLeader``) and commanded (speed mode 8,
``setSpeed`` to its own speed): what the stack costs to drive 505 cars, with no chain,
conversion or metrics; against the ``sumo`` binary with the same FCD output on the same
network and routes (``highway_scale.scenario(10000, ...)``, emissions off). Its commanded
cars keep their own speed, so its traffic is not the co-simulation's and SUMO's step is
cheaper than in any session: the bare session of ``highway_scale.py`` is the closer floor
(docs/performance.md).

Run: ``.venv/bin/python benchmarks/highway_floor.py [SIMULATED_SECONDS]`` (default 30).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sumolib

sys.path.insert(0, str(Path(__file__).resolve().parent))
from highway_scale import scenario

from hsc_cosim.sumo.routes import build_road

FCD = ("x", "y", "speed", "acceleration", "lane", "pos")


def options(d: Path, duration_s: float) -> list[str]:
    net = next(d.glob("*.net.xml"))
    return [
        "-n",
        str(net),
        "-r",
        str(d / "r.rou.xml"),
        "--step-length",
        "0.1",
        "--end",
        str(duration_s),
        "--time-to-teleport",
        "-1",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--fcd-output",
        str(d / "f.parquet"),
        "--fcd-output.attributes",
        ",".join(FCD),
    ]


def child(d: Path, duration_s: float) -> None:
    import libsumo

    libsumo.start(["sumo", *options(d, duration_s), "--collision.action", "warn"])
    libsumo.simulationStep()
    equipped = list(libsumo.vehicle.getIDList())[::20]
    v = libsumo.vehicle
    for vid in equipped:
        v.setSpeedMode(vid, 8)
    for _ in range(round(duration_s / 0.1) - 1):
        for vid in equipped:
            v.getLeader(vid, 200.0)
            v.setSpeed(vid, v.getSpeed(vid))
        libsumo.simulationStep()
    libsumo.close()


def main() -> None:
    duration_s = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
    d = Path(tempfile.gettempdir()) / "hsc-cosim-highway-floor"
    if sys.argv[2:] == ["child"]:
        child(d, duration_s)
        return
    d.mkdir(exist_ok=True)
    if not (d / "r.rou.xml").exists():
        build_road(scenario(10000, duration_s, 0.05, False), d, d / "r.rou.xml", {})
    t0 = time.perf_counter()
    subprocess.run(
        [sumolib.checkBinary("sumo"), *options(d, duration_s)], check=True, capture_output=True
    )
    alone = time.perf_counter() - t0
    t0 = time.perf_counter()
    subprocess.run([sys.executable, __file__, str(duration_s), "child"], check=True)
    floor = time.perf_counter() - t0
    print(
        f"sumo alone with FCD {alone:.1f} s; libsumo with FCD and 505 cars read and "
        f"commanded {floor:.1f} s; ratio {floor / alone:.2f}"
    )


if __name__ == "__main__":
    main()
