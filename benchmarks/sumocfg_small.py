"""Networks nobody here wrote, against plain ``sumo -c``: whole processes.

SUMO's own example configurations, shipped in the wheel's ``tools/game`` (``--names``;
each as it is, duration and step its own). Per configuration, side by side and
alternating (``--repeat`` times, best kept):

- ``sumo -c CFG``: plain SUMO, no output added;
- ``hsc-cosim run CFG --penetration 0.1 --keep metrics``: the session, 10 % automated,
  its metrics computed and kept (as a study's check keeps them);
- the same with every file kept (``--keep all``: the trajectories as Parquet);
- floor: ``benchmarks/sumocfg_floor.py`` on that kept run: a plain libsumo loop with the
  session's SUMO outputs, reading and commanding 10 % of the cars (the stack's cost).

Prints the times, the session's ratio to plain and the issue's bound ``1.3 x plain + 1.0 s``.

Run: ``.venv/bin/python benchmarks/sumocfg_small.py [--names cross corridor] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sumo

ROOT = Path(__file__).resolve().parents[1]
HSC = ROOT / ".venv" / "bin" / "hsc-cosim"
GAME = Path(sumo.__file__).parent / "tools" / "game"
NAMES = ("cross", "corridor", "ramp", "grid6", "fkk_in", "square")


def timed(cmd: list[str]) -> float:
    """Wall time of one whole process (checked)."""
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"{' '.join(cmd)}: exit {p.returncode}: {p.stderr.strip()[-500:]}")
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--names", nargs="+", default=list(NAMES))
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    sumo_bin = str(Path(sumo.SUMO_HOME) / "bin" / "sumo")
    print(f"{'configuration':14} {'plain':>7} {'floor':>7} {'metrics':>8} {'all':>7}  ratio  bound")
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.names:
            cfg = GAME / f"{name}.sumocfg"
            runs = {
                "plain": [sumo_bin, "-c", str(cfg), "--no-step-log", "--no-warnings"],
                "metrics": [str(HSC), "run", str(cfg), "--penetration", "0.1", "--force"],
                "all": [str(HSC), "run", str(cfg), "--penetration", "0.1", "--force"],
            }
            runs["metrics"] += ["--keep", "metrics", "--out", f"{tmp}/{name}-m"]
            runs["all"] += ["--keep", "all", "--out", f"{tmp}/{name}-a"]
            timed(runs["all"])  # the staged configuration the floor starts
            floor = [sys.executable, str(ROOT / "benchmarks" / "sumocfg_floor.py")]
            runs["floor"] = [*floor, f"{tmp}/{name}-a", tmp]
            best = dict.fromkeys(runs, float("inf"))
            for _ in range(a.repeat):
                for kind, cmd in runs.items():
                    best[kind] = min(best[kind], timed(cmd))
            bound = 1.3 * best["plain"] + 1.0
            print(
                f"{name:14} {best['plain']:6.2f}s {best['floor']:6.2f}s {best['metrics']:7.2f}s "
                f"{best['all']:6.2f}s "
                f"{best['metrics'] / best['plain']:5.1f}x {bound:5.2f}s "
                f"{'within' if best['metrics'] <= bound else 'OVER'}"
            )


if __name__ == "__main__":
    main()
