"""One ring session of the paper's set-up from Python, and a few of its metrics.

The scenario file is ``scenarios/ring.yaml``; ``settings`` are scenario keys as ``--set``
takes them (recorded in the run's ``run.json``). Run from the repository root::

    .venv/bin/python examples/ring_session.py --condition haptic --out results/example-ring
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hsc_cosim import api

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--condition", default="haptic", help="manual, haptic, automated or idm")
    ap.add_argument("--duration-s", type=float, default=480.0, help="session length [s]")
    ap.add_argument("--out", type=Path, default=Path("results/example-ring"))
    ap.add_argument("--force", action="store_true", help="replace a run this script made")
    a = ap.parse_args()
    result = api.run(
        ROOT / "scenarios" / "ring.yaml",
        condition=a.condition,
        out=a.out,
        settings={"duration_s": a.duration_s},
        force=a.force,
    )
    for key in ("platoon_speed_std_mps", "ego_speed_std_mps", "jam_dissipated"):
        print(f"{key}: {result.metrics[key]}")
    print(f"written to {a.out}")


if __name__ == "__main__":
    main()
