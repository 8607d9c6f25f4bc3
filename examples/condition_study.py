"""A small study of the ring's conditions from Python: its report and one table of sessions.

Each synthetic participant drives every condition; :func:`hsc_cosim.api.study` runs the
sessions in worker processes (hence the ``__main__`` guard) and writes the report, and
:func:`hsc_cosim.api.sessions` reads every session back as one table. Run from the
repository root::

    .venv/bin/python examples/condition_study.py --participants 4 --out results/example-study
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hsc_cosim import api

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--participants", type=int, default=4)
    ap.add_argument("--conditions", default="manual,haptic,automated", help="comma-separated")
    ap.add_argument("--duration-s", type=float, default=480.0, help="session length [s]")
    ap.add_argument("--workers", type=int, default=2, help="parallel sessions")
    ap.add_argument("--out", type=Path, default=Path("results/example-study"))
    ap.add_argument("--force", action="store_true", help="replace a study this script made")
    a = ap.parse_args()
    report = api.study(
        ROOT / "scenarios" / "ring.yaml",
        out=a.out,
        settings={"duration_s": a.duration_s},
        participants=a.participants,
        conditions=a.conditions.split(","),
        workers=a.workers,
        force=a.force,
    )
    table = api.sessions(a.out)
    print(table.groupby("condition")[["platoon_speed_std_mps", "jam_dissipated"]].mean())
    print(f"report: {report}")


if __name__ == "__main__":
    main()
