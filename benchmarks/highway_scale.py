"""Scale: the phantom-jam benchmark with 10,000 cars, 5 % equipped, against SUMO alone.

``scenarios/phantom_highway.yaml`` (a closed three-lane ring filled at 35 veh/km/lane,
its traffic and its damping controller, the PI with saturation over 120 s, under the
safety layer) on a longer ring: ``--vehicles`` cars (10,000 on a 95 km ring), every car
in the network at once, all the time; the chains drive from the start. Four runs of
the same network, cars and seed, side by side, alternating with ``--repeat``:

- SUMO alone: the ``sumo`` binary on the network and routes the co-simulation wrote,
  with its native FCD output (the same attributes) as Parquet, as a whole process; and
  the same with the session's other outputs (trip information, edge emissions);
- bare: ``run_open_road_session(..., bare=True)``: the session engine with SUMO driving
  the equipped cars too (FCD converted into ``trajectories.parquet``);
- co-simulation: the automated chain drives the equipped cars (one slot each);
- floor: ``benchmarks/highway_floor.py``, libsumo with the session's outputs driving the
  co-simulation's equipped cars at the speeds they had in it (its own traffic).

Prints real-time factors (target >= 1) and the co-simulation / SUMO-alone ratio
(target <= 1.25, issue 35). With ``--memory`` instead, a 60-minute co-simulation in its own process,
its resident memory at every tenth simulated minute and its peak (target: flat in the
duration; at 10,000 cars it takes over an hour and about 20 GB of disk).

Run: ``.venv/bin/python benchmarks/highway_scale.py [--vehicles 10000] [--duration 60] [--repeat 2]
[--memory]``; ``make bench`` runs the ratios at 10,000 cars for 60 s and the memory runs
at 2,000.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import sumolib

from hsc_cosim.scenario.load import load_scenario
from hsc_cosim.scenario.open_road import HighwayScenario
from hsc_cosim.session.open_road import OPEN_ROAD_FCD, lookahead_m, run_open_road_session
from hsc_cosim.sumo.routes import write_edge_output

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sumocfg_floor import write_plan

ROOT = Path(__file__).resolve().parents[1]


def scenario(
    vehicles: int, duration_s: float, penetration: float, emissions: bool = True
) -> HighwayScenario:
    base = load_scenario(ROOT / "scenarios" / "phantom_highway.yaml")
    net, traffic = base.network, base.traffic
    length_m = vehicles / (traffic.density_veh_per_km_lane * net.lanes) * 1000.0
    return base.model_copy(
        update={
            "duration_s": duration_s,
            "penetration": penetration,
            "max_equipped": max(1, vehicles // 10),
            "network": net.model_copy(update={"length_m": length_m}),
            "controller": base.controller.model_copy(update={"start_s": 0.0}),
            "metrics": base.metrics.model_copy(update={"warmup_s": 0.0, "emissions": emissions}),
            # every car every step, as sumo alone writes it: the comparison stays like for like
            "output": base.output.model_copy(update={"recording": "all"}),
        }
    )


def sumo_options(run: Path, tmp: Path, fcd: str, same_outputs: bool = False) -> list[str]:
    """SUMO's options for the run's network and routes with FCD output into ``tmp/fcd``
    (and with ``same_outputs`` the session's others: trip information, and edge emissions
    when its metrics have them)."""
    info = json.loads((run / "run.json").read_text())
    s = run / "sumo"
    cmd = [
        "-n",
        str(s / "ring.net.xml"),
        "-r",
        str(s / "highway.rou.xml"),
        "--step-length",
        str(info["scenario"]["step_length_s"]),
        "--end",
        str(info["end_time_s"]),
        "--time-to-teleport",
        "-1",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--fcd-output",
        str(tmp / fcd),
        "--fcd-output.attributes",
        ",".join(OPEN_ROAD_FCD),
    ]
    if same_outputs:
        cmd += ["--tripinfo-output", str(tmp / f"{Path(fcd).stem}.tripinfo.xml")]
    metrics = info["scenario"]["metrics"]
    if same_outputs and metrics["emissions"]:
        edges = write_edge_output(
            tmp / "alone.add.xml", metrics["warmup_s"], traffic=False, emissions=True
        )
        cmd += ["--additional-files", str(edges)]
    return cmd


def timed(cmd: list[str]) -> float:
    """The wall time of ``cmd`` as a whole process [s]."""
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def sumo_alone(run: Path, tmp: Path, same_outputs: bool = False) -> float:
    """The ``sumo`` binary on the run's network and routes (:func:`sumo_options`)."""
    return timed(
        [sumolib.checkBinary("sumo"), *sumo_options(run, tmp, "alone.parquet", same_outputs)]
    )


def replay_floor(run: Path, tmp: Path, look_m: float) -> float:
    """``highway_floor.py``: the run's equipped cars replayed in libsumo (its plan written
    first, untimed)."""
    write_plan(run, tmp / "plan.json")
    floor = Path(__file__).with_name("highway_floor.py")
    options = sumo_options(run, tmp, "floor.parquet", same_outputs=True)
    return timed([sys.executable, str(floor), str(tmp / "plan.json"), str(look_m), *options])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=10_000)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--penetration", type=float, default=0.05)
    ap.add_argument("--memory", action="store_true", help="60 simulated minutes: memory")
    ap.add_argument(
        "--no-emissions",
        action="store_true",
        help="metrics.emissions off (SUMO alone then has the same outputs)",
    )
    ap.add_argument("--repeat", type=int, default=1, help="alternating runs, best kept")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:  # a memory run: duration, directory
        child(a)
        return
    if a.memory:
        memory(a)
        return
    scn = scenario(a.vehicles, a.duration, a.penetration, not a.no_emissions)
    runs: dict[bool, dict] = {}
    walls: dict[str, list[float]] = {"bare": [], "cosim": [], "alone": [], "same": [], "floor": []}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(a.repeat):  # alternating: the machine's speed drifts between runs
            for bare in (True, False):
                out = Path(tmp) / ("bare" if bare else "cosim")
                runs[bare] = run_open_road_session(scn, out, bare=bare, force=True).run_info
                walls["bare" if bare else "cosim"].append(runs[bare]["wall_time_s"])
            walls["alone"].append(sumo_alone(Path(tmp) / "cosim", Path(tmp)))
            walls["floor"].append(replay_floor(Path(tmp) / "cosim", Path(tmp), lookahead_m(scn)))
            walls["same"].append(sumo_alone(Path(tmp) / "cosim", Path(tmp), True))
    best = {k: min(v) for k, v in walls.items()}
    alone, same = best["alone"], best["same"]
    b = runs[True] | {"wall_time_s": best["bare"]}
    c = runs[False] | {"wall_time_s": best["cosim"]}
    b["real_time_factor"] = a.duration / b["wall_time_s"]
    c["real_time_factor"] = a.duration / c["wall_time_s"]
    print(
        f"closed ring {c['road_length_m'] / 1000:.1f} km x {scn.network.lanes} lanes, "
        f"{scn.controller.kind} ({scn.controller.window_s:g} s), {a.duration:g} s "
        f"simulated, {c['max_vehicles_in_network']} cars in the network at once, "
        f"{c['equipped_inserted']} equipped"
    )
    print(f"SUMO alone + FCD: {alone:7.1f} s wall, {a.duration / alone:5.2f} x real time")
    print(
        f"SUMO alone, the session's outputs (FCD, trips, edge emissions if on): {same:7.1f} s "
        f"wall, {a.duration / same:5.2f} x real time"
    )
    for name, r in (("bare session", b), ("co-simulation", c)):
        print(
            f"{name:16s}: {r['wall_time_s']:7.1f} s wall, {r['real_time_factor']:5.2f} x real "
            f"time, teleports {r['teleports']}, SUMO collisions {len(r['sumo_collisions'])}, "
            f"contacts {len(r['ego_contacts'])}"
        )
    spread = {k: f"{min(v):.1f}-{max(v):.1f} s" for k, v in walls.items() if v}
    print(f"every run (best kept): {spread}")
    for name, base in (("cosim", "alone"), ("floor", "alone"), ("cosim", "floor")):
        pairs = [f"{x / y:.2f}" for x, y in zip(walls[name], walls[base], strict=True)]
        print(f"{name} / {base} in each alternating round: {', '.join(pairs)}")
    print(
        f"floor (the co-simulation's {c['equipped_inserted']} equipped cars replayed in "
        f"libsumo with the session's outputs, highway_floor.py): {best['floor']:.1f} s, "
        f"{best['floor'] / alone:.2f} x SUMO alone; co-simulation / floor = "
        f"{c['wall_time_s'] / best['floor']:.2f}"
    )
    print(
        f"ratio co-simulation / SUMO alone = {c['wall_time_s'] / alone:.2f} (target <= 1.25), "
        f"to SUMO alone with the same outputs {c['wall_time_s'] / same:.2f}; "
        f"co-simulation / bare = {c['wall_time_s'] / b['wall_time_s']:.2f}"
    )


def resident_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def child(a: argparse.Namespace) -> None:
    """The memory run: resident memory every 10 simulated minutes, then the peak."""
    from hsc_cosim.sumo.bridge import SumoBridge

    marks: dict[int, float] = {}
    step = SumoBridge.step

    def sampled_step(self):  # resident memory as each tenth simulated minute begins
        t = self.time_s()
        if t % 600.0 < 0.05 and t > 1.0:
            marks[round(t / 60.0)] = resident_mb()
        return step(self)

    SumoBridge.step = sampled_step
    r = run_open_road_session(
        scenario(a.vehicles, float(a.child[0]), a.penetration), Path(a.child[1])
    )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {
                "rows": r.run_info["trajectory_rows"],
                "wall_s": r.run_info["wall_time_s"],
                "rss_mb_at_minute": marks,
                "peak_mb": peak,
            }
        )
    )


def memory(a: argparse.Namespace) -> None:
    """Resident memory of a 60-minute co-simulation at every tenth simulated minute."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            sys.executable,
            __file__,
            "--vehicles",
            str(a.vehicles),
            "--penetration",
            str(a.penetration),
            "--child",
            "3600",
            f"{tmp}/run",
        ]
        out = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
    at = ", ".join(f"{m} min {mb:.0f} MB" for m, mb in out["rss_mb_at_minute"].items())
    print(
        f"60 simulated minutes, {a.vehicles} cars: {out['rows']:,} trajectory rows, "
        f"{out['wall_s']:.0f} s wall; resident memory at {at}; peak (conversion and metrics "
        f"included) {out['peak_mb']:.0f} MB"
    )


if __name__ == "__main__":
    main()
