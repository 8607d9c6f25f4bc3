"""``hsc-cosim analyze`` of the default study, as a user runs it: whole processes.

Runs the default study (``hsc-cosim study scenarios/ring.yaml``: 24 participants x 3
conditions), then times, side by side and alternating (``--repeat`` times, best kept):

- ``analyze DIR``: the study unchanged since its own analysis (nothing to do);
- ``analyze DIR --force``: the whole analysis again (every metric recomputed from the
  trajectories, the statistics, six figures as PNG, the report);
- ``analyze DIR --force --pdf``: the same with a PDF copy of every figure;
- floor: a fresh process that imports the figures' stack, reads ``metrics.csv`` and draws
  the six figures on two forked processes, nothing hashed or recomputed (what a full
  analysis with these figures costs at least).

Target (issue 35): ``analyze`` of the default study in at most 3 s.

Run: ``.venv/bin/python benchmarks/analysis.py [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HSC = ROOT / ".venv" / "bin" / "hsc-cosim"
TARGET_S = 3.0
FIGURES_ONLY = (
    "import sys, pandas; from pathlib import Path; from hsc_cosim.analysis import figures; "
    "s = Path(sys.argv[1]); figures.all_figures(s, pandas.read_csv(s / 'metrics.csv'))"
)


def timed(*args: str) -> float:
    """Wall time of one whole ``hsc-cosim`` process, or of Python running ``-c CODE DIR``
    (its output checked, then dropped)."""
    cmd = [sys.executable, *args] if args[0] == "-c" else [str(HSC), *args]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        study = Path(tmp) / "study"
        made = timed("study", str(ROOT / "scenarios" / "ring.yaml"), "--out", str(study))
        kinds = {
            "unchanged": ("analyze", str(study)),
            "--force": ("analyze", str(study), "--force"),
            "--force --pdf": ("analyze", str(study), "--force", "--pdf"),
            "floor": ("-c", FIGURES_ONLY, str(study)),
        }
        best = dict.fromkeys(kinds, float("inf"))
        for _ in range(a.repeat):
            for name, args in kinds.items():
                if name == "unchanged":
                    timed("analyze", str(study))  # the last --pdf run changed the options
                best[name] = min(best[name], timed(*args))
    print(f"default study (72 sessions, its analysis included): {made:.1f} s")
    for name, s in best.items():
        label = "floor (the six figures)" if name == "floor" else f"analyze {name}"
        print(f"{label:24} {s:6.2f} s  ({s / TARGET_S:.2f}x the 3 s target)")


if __name__ == "__main__":
    main()
