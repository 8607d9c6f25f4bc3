"""What a haptic-law plug-in costs: the paper's stiffness feedback written in NumPy
(``examples/haptic_laws.py`` ``PaperStiffness``) against the built-in compiled eq. 4,
side by side in one run.

Two roads in the ``haptic`` condition: the paper's ring (the synthetic participant on
the haptic pedal, one car, the silent failure off so every session drives 480 s) and the
phantom highway's closed ring at ``--vehicles`` cars with ``--penetration`` equipped, each
a synthetic participant on a haptic pedal. Three settings on each, alternating,
``--repeat`` times: the built-in law, the plugin asked once per SUMO step
(``haptic.rate: step``) and every sub-step (``substep``). Prints each one's median session
wall time (``run.json`` ``wall_time_s``) and its ratio to the built-in, the median time
of the co-simulation's own work (``Stepper.advance``: everything but SUMO's step, i.e.
the sensing, the sub-steps of every equipped car with the law's calls, the recording and
the speeds set; on a loaded machine SUMO's share varies more than the plug-in costs),
and how far each strays from the built-in: the ring ego's largest speed difference
(m/s), the closed ring's speed std.

Run: ``.venv/bin/python benchmarks/haptic_cost.py [--repeat 3] [--vehicles 10000]
[--duration 30]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # examples.haptic_laws, as a user's own module
sys.path.insert(0, str(ROOT / "benchmarks"))

from highway_scale import scenario as closed_ring  # noqa: E402

from hsc_cosim.scenario.load import load_scenario  # noqa: E402
from hsc_cosim.session.engine import Stepper  # noqa: E402
from hsc_cosim.session.open_road import run_open_road_session  # noqa: E402
from hsc_cosim.session.ring import run_session  # noqa: E402

LAW = "examples.haptic_laws:PaperStiffness"
SETTINGS = {
    "built-in": {"kind": "builtin"},
    "plugin, step": {"kind": "plugin", "target": LAW, "rate": "step"},
    "plugin, sub-step": {"kind": "plugin", "target": LAW, "rate": "substep"},
}


CHAIN_S = [0.0]  # the co-simulation's own time in the session running now
_advance = Stepper.advance


def _timed_advance(self, k: int, t: float) -> bool:
    t0 = time.perf_counter()
    try:
        return _advance(self, k, t)
    finally:
        CHAIN_S[0] += time.perf_counter() - t0


Stepper.advance = _timed_advance


def with_law(scn, setting: dict):
    return scn.model_copy(update={"haptic": scn.haptic.model_copy(update=setting)})


def ring_run(setting: dict, out: Path) -> tuple[float, np.ndarray]:
    ring = load_scenario(ROOT / "scenarios" / "ring.yaml")
    ring = ring.model_copy(update={"failure": ring.failure.model_copy(update={"enabled": False})})
    r = run_session(with_law(ring, setting), "haptic", out)
    speed = pq.read_table(out / "ego.parquet", columns=["speed_mps"]).column(0).to_numpy()
    return r.run_info["wall_time_s"], speed


def highway_run(a: argparse.Namespace, setting: dict, out: Path) -> tuple[float, np.ndarray]:
    base = closed_ring(a.vehicles, a.duration, a.penetration, emissions=False)
    scn = with_law(base.model_copy(update={"condition": "haptic"}), setting)
    r = run_open_road_session(scn, out)
    return r.run_info["wall_time_s"], np.array([r.metrics["speed_std_mps"]])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--vehicles", type=int, default=10_000)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--penetration", type=float, default=0.05)
    a = p.parse_args()
    roads = {
        "ring (1 haptic car)": ring_run,
        f"closed ring ({a.vehicles} cars, {a.penetration:g} haptic)": lambda s, o: highway_run(
            a, s, o
        ),
    }
    with tempfile.TemporaryDirectory() as tmp:
        for road, run in roads.items():
            times: dict[str, list[float]] = {name: [] for name in SETTINGS}
            chain: dict[str, list[float]] = {name: [] for name in SETTINGS}
            last: dict[str, np.ndarray] = {}
            for i in range(-1, a.repeat):  # a first round unmeasured: numba loads its kernels
                for j, (name, setting) in enumerate(SETTINGS.items()):
                    CHAIN_S[0] = 0.0
                    wall, values = run(setting, Path(tmp) / f"{len(road)}-{i}-{j}")
                    if i >= 0:
                        times[name].append(wall)
                        chain[name].append(CHAIN_S[0])
                    last[name] = values
            base = statistics.median(times["built-in"])
            base_chain = statistics.median(chain["built-in"])
            print(f"{road}: medians over {a.repeat} alternating runs (session, own work)")
            for name, ts in times.items():
                n = min(len(last[name]), len(last["built-in"]))
                stray = float(np.max(np.abs(last[name][:n] - last["built-in"][:n])))
                wall, own = statistics.median(ts), statistics.median(chain[name])
                print(
                    f"  {name:17s} {wall:8.3f} s  x{wall / base:5.2f}   own {own:7.3f} s  "
                    f"x{own / base_chain:5.2f}   |difference| {stray:.3g}"
                )


if __name__ == "__main__":
    main()
