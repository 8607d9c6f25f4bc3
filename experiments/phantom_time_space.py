"""One lane of the phantom-jam benchmark before and after 5 % of cars switch on their chains.

``scenarios/phantom_highway.yaml`` as it stands (the PI with saturation over 180 s under
the safety layer, SUMO driving the equipped cars until ``controller.start_s``, 600 s),
traffic seed 1, 5 % equipped, 1500 s: ``docs/figures/phantom_lane_time_space.png`` (and
its PDF), lane 0, from :func:`hsc_cosim.analysis.figures.lane_time_space`.

Run: ``.venv/bin/python experiments/phantom_time_space.py`` (about a minute).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from hsc_cosim.analysis.figures import lane_time_space

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.session.open_road import run_open_road_session

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", type=Path, default=ROOT / "docs" / "figures" / "phantom_lane_time_space.png"
    )
    a = ap.parse_args()
    scn = load_scenario(ROOT / "scenarios" / "phantom_highway.yaml", penetration=0.05)
    with tempfile.TemporaryDirectory() as tmp:
        run = run_open_road_session(scn, Path(tmp) / "run").out_dir
        print(lane_time_space(run, a.out, lane=0, start_s=scn.controller.start_s))


if __name__ == "__main__":
    main()
