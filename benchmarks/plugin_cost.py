"""What a controller plug-in costs: the FollowerStopper written in NumPy
(``examples/laws.py``) against the built-in compiled law, side by side in one run.

Two roads: the paper's ring (the automated ego, one car) and the phantom highway's closed
ring at ``--vehicles`` cars with ``--penetration`` equipped (FollowerStopper, safety layer
on). Three settings on each, alternating, ``--repeat`` times: the built-in law, the plugin
asked once per SUMO step (``controller.rate: step``) and before every sub-step
(``substep``). Prints each one's median session wall time (``run.json`` ``wall_time_s``)
and its ratio to the built-in (the issue's target: at most 1.15 at the step rate), and how
far each strays from the built-in: the ring ego's largest speed difference (m/s; the
silent failure off, so every session drives 480 s, on a traffic seed where the
supervising participant takes over from none of the laws), the closed ring's speed std.
On the ring it then prints the floor (the built-in session plus the law's own calls,
timed alone) and the glue (what the step rate costs beyond the floor).

Run: ``.venv/bin/python benchmarks/plugin_cost.py [--repeat 3] [--vehicles 10000]
[--duration 60] [--roads ring,closed] [--seed 507]``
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
}


def with_law(scn, setting: dict):
    return scn.model_copy(update={"controller": scn.controller.model_copy(update=setting)})


def ring_run(a: argparse.Namespace, setting: dict, out: Path) -> tuple[float, np.ndarray]:
    ring = load_scenario(ROOT / "scenarios" / "ring.yaml")  # no failure: the same drive to time
    ring = ring.model_copy(
        update={
            "failure": ring.failure.model_copy(update={"enabled": False}),
            "seed": a.seed,
        }
    )
    r = run_session(with_law(ring, setting), "automated", out)
    if r.run_info.get("takeover_s") is not None:  # then the participant drives: not comparable
        print(f"  (taken over at {r.run_info['takeover_s']:.1f} s: {setting})")
    speed = pq.read_table(out / "ego.parquet", columns=["speed_mps"]).column(0).to_numpy()
    return r.run_info["wall_time_s"], speed


def highway_run(a: argparse.Namespace, setting: dict, out: Path) -> tuple[float, np.ndarray]:
    base = closed_ring(a.vehicles, a.duration, a.penetration, emissions=False)
    scn = with_law(base, {**setting, "safety_decel_mps2": 3.0})
    r = run_open_road_session(scn, out)
    return r.run_info["wall_time_s"], np.array([r.metrics["speed_std_mps"]])


def law_floor(steps: int, base_s: float, step_s: float) -> None:
    """The floor of a law asked once per step on the ring: the built-in session plus the
    law's own calls on one car's readings (no glue at all), timed here in the same run;
    what the step rate's session costs beyond it is the glue."""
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
    for name, law in (("NumPy FollowerStopper", VectorFollowerStopper()),):
        call_s = min(timeit.repeat(lambda law=law: law.target_speeds(r), number=2000, repeat=5))
        call_s /= 2000
        floor = (base_s + steps * call_s) / base_s
        print(f"  floor, {name}: {call_s * 1e6:.1f} us a call x {steps} steps -> x{floor:.2f}")
        glue_s = step_s - base_s - steps * call_s
        print(f"  glue at the step rate: {glue_s:.3f} s, {glue_s / steps * 1e6:.1f} us a step")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--vehicles", type=int, default=10_000)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--penetration", type=float, default=0.05)
    p.add_argument("--roads", default="ring,closed", help="ring, closed or both")
    p.add_argument(
        "--seed", type=int, default=507, help="the ring's seed (one its laws are not taken over on)"
    )
    a = p.parse_args()
    roads = {
        f"ring (1 equipped car, traffic seed {a.seed})": lambda s, o: ring_run(a, s, o),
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
                law_floor(len(last["built-in"]), base, statistics.median(times["plugin, step"]))


if __name__ == "__main__":
    main()
