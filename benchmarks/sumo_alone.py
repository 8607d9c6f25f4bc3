"""A session against SUMO alone on the same network and routes, per condition.

For each condition, ``hsc-cosim run scenarios/ring.yaml --condition C`` runs as a whole
process (timed), its in-session time is ``run.json`` ``wall_time_s``, and the ``sumo``
binary then runs the network and routes that session wrote (its ``sumo/`` folder) for the
same duration with SUMO's native FCD output of every car as Parquet, also as a whole
process; so does the floor (``benchmarks/floor.py``: a plain libsumo loop reading every
car's distance and speed and writing one Parquet file, and the same with the ring's
compiled step). Warm: three sessions in one process, as a study's worker runs them (the
best of the last two). Best of ``--repeat``; ratios printed side by side. Issue 23's
targets: in-session at most 1.2x, whole process at most 2.0x SUMO alone with FCD.

``--long``: the 3600 s automated session without the failure as a whole process against
the plain loop on the same network and routes (target at most 1.5x). ``--study``: the
default study (24 x 3, with analysis and figures, ``--workers 2``) against the same 72
SUMO-alone runs on two parallel processes (target at most 1.4x).

Run: ``make bench`` or ``.venv/bin/python benchmarks/sumo_alone.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sumolib

ROOT = Path(__file__).resolve().parents[1]


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


FLOOR = str(ROOT / "benchmarks" / "floor.py")

WARM = """
import json, sys, tempfile
from pathlib import Path
from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.session.ring import run_session
scn = load_scenario(Path(sys.argv[1]))
with tempfile.TemporaryDirectory() as d:
    print(json.dumps([run_session(scn, sys.argv[2], Path(d) / str(i)).run_info["wall_time_s"]
                      for i in range(3)]))
"""


def warm(scenario: str, condition: str) -> float:
    """The best in-session time of the second and third sessions of one process."""
    out = subprocess.run(
        [sys.executable, "-c", WARM, scenario, condition],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return min(json.loads(out)[1:])


def sumo_alone(run: Path, fcd: Path) -> list[str]:
    """The ``sumo`` command that replays a run's network and routes with FCD output."""
    info = json.loads((run / "run.json").read_text())
    s = run / "sumo"
    return [
        sumolib.checkBinary("sumo"),
        "-n",
        str(s / "ring.net.xml"),
        "-r",
        str(s / "ring.rou.xml"),
        "--step-length",
        str(info["step_length_s"]),
        "--end",
        str(info["end_time_s"]),
        "--time-to-teleport",
        "-1",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--fcd-output",
        str(fcd),
    ]


def study(scenario: str, tmp: Path) -> None:
    from concurrent.futures import ThreadPoolExecutor

    out = tmp / "study"
    t = timed(
        [
            sys.executable,
            "-m",
            "hsc_cosim.cli",
            "study",
            scenario,
            "--participants",
            "24",
            "--workers",
            "2",
            "--out",
            str(out),
        ]
    )
    runs = sorted((out / "runs").iterdir())
    t0 = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda r: timed(sumo_alone(r, tmp / f"{r.name}.parquet")), runs))
    alone = time.perf_counter() - t0
    print(
        f"study of {len(runs)} sessions with analysis: {t:.1f} s; SUMO alone with FCD on two "
        f"processes: {alone:.1f} s; ratio {t / alone:.2f} (target <= 1.4)"
    )


def long_session(scenario: str, tmp: Path, repeat: int) -> None:
    out = tmp / "long"
    cmd = [
        sys.executable,
        "-m",
        "hsc_cosim.cli",
        "run",
        scenario,
        "--condition",
        "automated",
        "--duration",
        "3600",
        "--set",
        "failure.enabled=false",
        "--force",
        "--out",
        str(out),
    ]
    ours, plain = [], []
    for _ in range(repeat):
        ours.append(timed(cmd))
        plain.append(timed([sys.executable, FLOOR, str(out), str(tmp / "floor.parquet")]))
    o, p = min(ours), min(plain)
    print(
        f"3600 s automated, whole process: {o:.2f} s; plain libsumo loop: {p:.2f} s; "
        f"ratio {o / p:.2f} (target <= 1.5)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "ring.yaml"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--long", action="store_true", help="also the 3600 s automated session")
    ap.add_argument("--study", action="store_true", help="also the whole default study")
    a = ap.parse_args()
    cli = [sys.executable, "-m", "hsc_cosim.cli", "run", a.scenario]
    print("times [s], best of each; ratios to SUMO alone with FCD (a whole sumo process)")
    print(
        "condition  process  in-session  warm  SUMO+FCD  floor  floor+step  process  "
        "in-session  warm  floor  floor+step"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for cond in ("manual", "haptic", "automated"):
            t: dict[str, list[float]] = {
                k: [] for k in ("proc", "session", "alone", "floor", "step")
            }
            for i in range(a.repeat):
                out = Path(tmp) / f"{cond}{i}"
                t["proc"].append(timed([*cli, "--condition", cond, "--out", str(out)]))
                t["session"].append(json.loads((out / "run.json").read_text())["wall_time_s"])
                t["alone"].append(timed(sumo_alone(out, Path(tmp) / "fcd.parquet")))
                f = [sys.executable, FLOOR, str(out), str(Path(tmp) / "floor.parquet")]
                t["floor"].append(timed(f))
                t["step"].append(timed([*f, "--kernel"]))
            w = warm(a.scenario, cond)
            p, s, b, f, k = (min(t[x]) for x in ("proc", "session", "alone", "floor", "step"))
            print(
                f"{cond:9s}  {p:7.2f}  {s:10.2f}  {w:4.2f}  {b:8.2f}  {f:5.2f}  {k:10.2f}  "
                f"{p / b:7.2f}  {s / b:10.2f}  {w / b:4.2f}  {f / b:5.2f}  {k / b:10.2f}"
            )
        if a.long:
            long_session(a.scenario, Path(tmp), a.repeat)
        if a.study:
            study(a.scenario, Path(tmp))


if __name__ == "__main__":
    main()
