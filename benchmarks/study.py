"""The full study, analysis and figures included: wall time and parallel speed-up.

Runs the default study (24 participants x manual, haptic, automated, then
``analysis.report.analyze_ring``) with ``--workers`` (default 2) and with one worker, side by
side in this run, and prints both wall times and the speed-up. Target: the parallel study
in at most 60 s on the 2-core development machine.

Run: ``make bench`` or ``.venv/bin/python benchmarks/study.py [--participants 24]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hsc_cosim.analysis.report import analyze_ring as analyze

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.studies.run import run_study

ROOT = Path(__file__).resolve().parents[1]


def timed_study(scn, out: Path, participants: int, workers: int) -> tuple[float, int]:
    t0 = time.perf_counter()
    table = run_study(scn, out, participants=participants, workers=workers)
    analyze(out)
    return time.perf_counter() - t0, int((table["status"] == "ok").sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "ring.yaml")
    ap.add_argument("--participants", type=int, default=24)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    scn = load_scenario(a.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        par, ok_par = timed_study(scn, Path(tmp) / "parallel", a.participants, a.workers)
        one, ok_one = timed_study(scn, Path(tmp) / "serial", a.participants, 1)
    n = a.participants * 3
    print(f"study of {a.participants} participants x 3 conditions ({n} sessions), analysis and")
    print("figures included")
    print(f"{a.workers} workers: {par:7.1f} s wall ({ok_par}/{n} sessions ok)   target <= 60 s")
    print(f"1 worker : {one:7.1f} s wall ({ok_one}/{n} sessions ok)")
    print(f"parallel speed-up = {one / par:.2f} with {a.workers} workers")


if __name__ == "__main__":
    main()
