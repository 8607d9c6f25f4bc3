"""What a controller plug-in costs: the FollowerStopper written in NumPy
(``examples/laws.py``) against the built-in compiled law, side by side in one run.

Two roads: the paper's ring (the automated ego, one car) and the phantom highway's closed
ring at ``--vehicles`` cars with ``--penetration`` equipped (FollowerStopper, safety layer
on). Three settings on each, alternating, ``--repeat`` times: the built-in law, the plugin
asked once per SUMO step (``controller.rate: step``) and before every sub-step
(``substep``), and the cheapest law there is once per step (``SpeedLimit``: what asking a
law costs by itself). Prints each one's median session wall time (``run.json`` ``wall_time_s``)
and its ratio to the built-in (the issue's target: at most 1.15 at the step rate), and how
far each strays from the built-in: the ring ego's largest speed difference (m/s; the
silent failure off, so every session drives 480 s), the closed ring's speed std.

Run: ``.venv/bin/python benchmarks/plugin_cost.py [--repeat 3] [--vehicles 10000]
[--duration 60] [--roads ring,closed]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import timeit
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # examples.laws, as a user's own module
sys.path.insert(0, str(ROOT / "benchmarks"))

from highway_scale import scenario as closed_ring  # noqa: E402

from hsc_cosim.scenario.load import load_scenario  # noqa: E402
from hsc_cosim.session.open_road import run_open_road_session  # noqa: E402
from hsc_cosim.session.ring import run_session  # noqa: E402

LAW = "examples.laws:VectorFollowerStopper"
SETTINGS = {
    "built-in": {"kind": "follower_stopper"},
    "plugin, step": {"kind": "plugin", "target": LAW, "rate": "step"},
    "plugin, sub-step": {"kind": "plugin", "target": LAW, "rate": "substep"},
    "null law, step": {"kind": "plugin", "target": "plugin_cost:SpeedLimit", "rate": "step"},
}


class SpeedLimit:
    """The cheapest law there is (every car at U): what asking a law costs by itself."""

    def target_speeds(self, r):
        return r.speed_limit_mps


def with_law(scn, setting: dict):
    return scn.model_copy(update={"controller": scn.controller.model_copy(update=setting)})


def ring_run(setting: dict, out: Path) -> tuple[float, np.ndarray]:
    ring = load_scenario(ROOT / "scenarios" / "ring.yaml")  # no failure: the same drive to time
    ring = ring.model_copy(update={"failure": ring.failure.model_copy(update={"enabled": False})})
    r = run_session(with_law(ring, setting), "automated", out)
    speed = pq.read_table(out / "ego.parquet", columns=["speed_mps"]).column(0).to_numpy()
    return r.run_info["wall_time_s"], speed


def highway_run(a: argparse.Namespace, setting: dict, out: Path) -> tuple[float, np.ndarray]:
    base = closed_ring(a.vehicles, a.duration, a.penetration, emissions=False)
    scn = with_law(base, {**setting, "safety_decel_mps2": 3.0})
    r = run_open_road_session(scn, out)
    return r.run_info["wall_time_s"], np.array([r.metrics["speed_std_mps"]])


def law_floor(steps: int, base_s: float) -> None:
    """The floor of a law asked once per step on the ring: the built-in session plus the
    law's own calls on one car's readings (no glue at all), timed here in the same run."""
    from examples.laws import VectorFollowerStopper
    from hsc_cosim.models.plugins import MEMORY, Readings

    one = np.ones(1)
    r = Readings(
        0.0,
        np.zeros(1, int),
        one > 0,
        8.0 * one,
        5.0 * one,
        4.0 * one,
        7.0 * one,
        np.zeros((1, MEMORY)),
    )
    for name, law in (
        ("NumPy FollowerStopper", VectorFollowerStopper()),
        ("null law", SpeedLimit()),
    ):
        call_s = min(timeit.repeat(lambda law=law: law.target_speeds(r), number=2000, repeat=5))
        call_s /= 2000
        floor = (base_s + steps * call_s) / base_s
        print(f"  floor, {name}: {call_s * 1e6:.1f} us a call x {steps} steps -> x{floor:.2f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--vehicles", type=int, default=10_000)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--penetration", type=float, default=0.05)
    p.add_argument("--roads", default="ring,closed", help="ring, closed or both")
    a = p.parse_args()
    roads = {
        "ring (1 equipped car)": ring_run,
        f"closed ring ({a.vehicles} cars, {a.penetration:g} equipped)": lambda s, o: highway_run(
            a, s, o
        ),
    }
    roads = {k: v for k, v in roads.items() if k.split()[0] in a.roads.replace(",", " ").split()}
    with tempfile.TemporaryDirectory() as tmp:
        for road, run in roads.items():
            times: dict[str, list[float]] = {name: [] for name in SETTINGS}
            last: dict[str, np.ndarray] = {}
            for i in range(a.repeat):
                for j, (name, setting) in enumerate(SETTINGS.items()):
                    wall, values = run(setting, Path(tmp) / f"{len(road)}-{i}-{j}")
                    times[name].append(wall)
                    last[name] = values
            base = statistics.median(times["built-in"])
            print(f"{road}: median session wall time over {a.repeat} alternating runs")
            for name, ts in times.items():
                n = min(len(last[name]), len(last["built-in"]))
                stray = float(np.max(np.abs(last[name][:n] - last["built-in"][:n])))
                wall = statistics.median(ts)
                print(f"  {name:17s} {wall:8.3f} s  x{wall / base:5.2f}  |difference| {stray:.3g}")
            if road.startswith("ring"):
                law_floor(len(last["built-in"]), base)


if __name__ == "__main__":
    main()
