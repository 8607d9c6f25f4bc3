"""Networks nobody here wrote, against plain ``sumo -c``: whole processes.

SUMO's own example configurations, shipped in the wheel's ``tools/game`` (``--names``;
each as it is, duration and step its own). Per configuration, side by side and
alternating (``--repeat`` times, best kept):

- ``sumo -c CFG``: plain SUMO, no output added;
- ``hsc-cosim run CFG --penetration 0.1 --keep metrics``: the session, 10 % automated,
  its metrics computed and kept (as a study's check keeps them);
- the same with every file kept (``--keep all``: the trajectories as Parquet);
- floor: ``benchmarks/sumocfg_floor.py`` on that kept run: a plain libsumo loop with the
  session's SUMO outputs, reading and commanding 10 % of the cars (the stack's cost);
- replay: the same loop setting the session's own equipped cars to the speeds they had
  (``--replay``, from the session run once more recorded every step): the stack's cost
  for the traffic the session makes.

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
    head = ("configuration", "plain", "floor", "replay", "metrics", "all")
    print(f"{head[0]:14} " + " ".join(f"{h:>7}" for h in head[1:]) + "  ratio  bound")
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.names:
            cfg = GAME / f"{name}.sumocfg"
            session = [str(HSC), "run", str(cfg), "--penetration", "0.1", "--force"]
            runs = {
                "plain": [sumo_bin, "-c", str(cfg), "--no-step-log", "--no-warnings"],
                "metrics": [*session, "--keep", "metrics", "--out", f"{tmp}/{name}-m"],
                "all": [*session, "--keep", "all", "--out", f"{tmp}/{name}-a"],
            }
            timed(runs["all"])  # the staged configuration the floor starts
            every_step = ["--set", "output.recording=all", "--out", f"{tmp}/{name}-r"]
            timed([*session, *every_step])  # the equipped cars' speeds the replay sets
            floor = [sys.executable, str(ROOT / "benchmarks" / "sumocfg_floor.py")]
            runs["floor"] = [*floor, f"{tmp}/{name}-a", tmp]
            plan = f"{tmp}/{name}-plan.json"
            timed([*floor, f"{tmp}/{name}-r", plan, "--write-plan"])
            runs["replay"] = [*runs["floor"], "--replay", plan]
            best = dict.fromkeys(runs, float("inf"))
            for _ in range(a.repeat):
                for kind, cmd in runs.items():
                    best[kind] = min(best[kind], timed(cmd))
            bound = 1.3 * best["plain"] + 1.0
            print(
                f"{name:14} "
                + " ".join(f"{best[k]:6.2f}s" for k in head[1:])
                + f" {best['metrics'] / best['plain']:5.1f}x {bound:5.2f}s "
                + ("within" if best["metrics"] <= bound else "OVER")
                + f" (replay {'within' if best['replay'] <= bound else 'OVER'})"
            )


if __name__ == "__main__":
    main()
