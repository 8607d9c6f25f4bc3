"""What an open road must record for its metrics: docs/highway.md (Recording).

For each scenario and traffic seed one session records every car every step
(``output.recording: all``) and SUMO's edge-based traffic output (edgeData) beside its own
files. Each recording is then taken from that one run, so the traffic is the same:

- ``every step``: the run's own metrics (today's recording);
- ``every P s``: the rows SUMO's FCD device writes with ``--device.fcd.period P``, i.e.
  the rows whose FCD time is a multiple of ``P`` (SUMO's period output equals that subset,
  checked by one session recorded with the new default per scenario: ``--check``);
- ``equipped + leaders``: the equipped cars' rows and, each step, their leader's (the
  next car ahead on the same lane in the FCD);
- ``edgeData``: SUMO's aggregated output (one interval from the warm-up): mean speed as
  distance over time, the distance for fuel per km, and on the closed ring the flow (Edie:
  distance over length and time, which is density times mean speed there); it has no
  speed distribution (speed std, stop-and-go share) and no detector (the on-ramp road's
  flow): n/a.

Travel time comes from ``tripinfo.xml`` and fuel's numerator from ``emissions.csv`` in every
recording. A recording *keeps* a metric on a set of seeds when, on every seed, it differs from
the full recording by at most the half-width of the 95 % t-interval of the full recording's
values over those seeds. The default is chosen on the calibration seeds and checked on the
validation seeds.

Run: ``.venv/bin/python experiments/recording_rate.py [--calibration 1-5]
[--validation 6-10] [--workers 2] [--check] [--scenarios NAME_OR_FILE.yaml ...]`` (24
minutes on two shared cores for the two highways, seeds 1-10).
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("highway", "phantom_highway")
METRICS = (
    "speed_std_mps",
    "stop_and_go_share",
    "mean_speed_mps",
    "flow_veh_per_h",
    "travel_time_s",
    "fuel_ml_per_km",
)
COUNTS = ("vehicles", "equipped_share", "collisions", "emergency_brakings")
NETWORK = ("time_loss_s", "signal_passes", "red_light_passes", "equipped_red_light_passes")
"""A configuration's metrics besides (``kind: sumocfg``)."""
PERIODS_S = (0.5, 1.0, 2.0, 5.0)
T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


def _with_edge_data(
    run_dir: Path, name: str, seed: int, recording: str, duration_s: float | None
) -> dict:
    """One session of ``name`` at ``seed`` with ``output.recording`` and SUMO's edgeData
    (``duration_s``: the scenario's unless given)."""
    from hsc_cosim.scenario.load import load_scenario, parse_set
    from hsc_cosim.session import open_road
    from hsc_cosim.sumo import routes

    path = Path(name) if name.endswith(".yaml") else ROOT / "scenarios" / f"{name}.yaml"
    scn = load_scenario(
        path,
        parse_set(f"output.recording={recording}"),
        seed=seed,
        duration_s=duration_s,
    )
    # the experiment's own addition: the traffic edgeData the built roads do not write
    open_road.write_edge_output = functools.partial(_traffic_too, routes.write_edge_output)
    r = open_road.run_open_road_session(scn, run_dir, force=True)
    return r.run_info


def _traffic_too(write, path, begin_s, traffic, emissions):
    return write(path, begin_s, True, emissions)


def _variant(run_dir: Path, info: dict, keep, period_s: float, tmp: Path) -> dict:
    """The metrics of ``run_dir`` had its trajectories held only the rows ``keep`` (an
    Arrow table, rows every ``period_s``): a copy of the run with those rows."""
    import pyarrow.parquet as pq

    from hsc_cosim.metrics.open_road import open_road_metrics

    d = Path(tempfile.mkdtemp(dir=tmp))
    (d / "sumo").mkdir()
    for name in ("tripinfo.xml", "emissions.csv", "edges.csv", "signals.json", "sumo/sumo.log"):
        if (run_dir / name).exists():
            shutil.copyfile(run_dir / name, d / name)
    pq.write_table(keep, d / "trajectories.parquet")
    info = json.loads(json.dumps(info))
    info["recording"] = {"setting": "experiment", "period_s": period_s, "vehicles": "subset"}
    metrics = open_road_metrics(d, info)
    shutil.rmtree(d)
    return metrics


def _leaders(tab) -> np.ndarray:
    """Which rows are an equipped car's or, at the same time, its leader's (the next car
    ahead on the same lane)."""
    import pyarrow.compute as pc

    t = tab["t_s"].to_numpy()
    step = np.unique(t, return_inverse=True)[1]
    lane = pc.dictionary_encode(tab["lane"]).combine_chunks().indices.to_numpy()
    car = pc.dictionary_encode(tab["veh_id"]).combine_chunks().indices.to_numpy()
    pos = tab["pos_m"].to_numpy()
    ego = tab["is_ego"].to_numpy()
    order = np.lexsort((pos, lane, step))
    same = (step[order][1:] == step[order][:-1]) & (lane[order][1:] == lane[order][:-1])
    led = order[1:][same & ego[order][:-1]]  # the row just ahead of an equipped car's
    n = int(car.max()) + 1
    keys = step.astype(np.int64) * n + car
    return ego | np.isin(keys, keys[led])


def _edge_data(run_dir: Path, info: dict, full: dict) -> dict:
    """The metrics SUMO's edgeData (``edges.csv``) gives, None where it has none."""
    rows = list(csv.DictReader((run_dir / "edges.csv").open(encoding="utf-8")))
    sampled = sum(float(r["sampled_s"] or 0) for r in rows)
    driven_m = sum(float(r["sampled_s"] or 0) * float(r["speed_mps"] or 0) for r in rows)
    out = dict.fromkeys((*METRICS, *COUNTS))
    out["mean_speed_mps"] = driven_m / sampled if sampled else None
    out["travel_time_s"] = full["travel_time_s"]  # tripinfo.xml, whatever the FCD
    fuel_mg = sum(float(r["fuel_mg"]) for r in csv.DictReader((run_dir / "emissions.csv").open()))
    out["fuel_ml_per_km"] = fuel_mg / 745.0 / (driven_m / 1000.0) if driven_m else None
    if info.get("layout") == "ring":
        span_h = (float(rows[0]["end_s"]) - float(rows[0]["begin_s"])) / 3600.0
        out["flow_veh_per_h"] = driven_m / 1000.0 / span_h / (info["road_length_m"] / 1000.0)
    return out


def one(name: str, seed: int, tmp: str, duration_s: float | None = None) -> dict:
    """Every recording's metrics of one session (``name``, ``seed``)."""
    import pyarrow.parquet as pq

    base = Path(tmp) / f"{name}-{seed}"
    run_dir = base / "run"
    info = _with_edge_data(run_dir, name, seed, "all", duration_s)
    full = json.loads((run_dir / "metrics.json").read_text())
    step_s = info["scenario"]["step_length_s"]
    tab = pq.read_table(run_dir / "trajectories.parquet")
    label = tab["t_s"].to_numpy() - step_s  # SUMO's FCD time of the row
    out = {"every step": full}
    for p in PERIODS_S:
        on = np.abs(label / p - np.round(label / p)) < 1e-6
        out[f"every {p:g} s"] = _variant(run_dir, info, tab.filter(on), p, base)
    if tab["is_ego"].to_numpy().any():
        keep = _leaders(tab)
        out["equipped + leaders"] = _variant(run_dir, info, tab.filter(keep), step_s, base)
    if info["kind"] == "highway":  # a configuration's flow is its edgeData's already
        out["edgeData"] = _edge_data(run_dir, info, full)
    shutil.rmtree(run_dir)
    return {"scenario": Path(name).stem, "seed": seed, "recordings": out}


def check(name: str, seed: int, tmp: str, duration_s: float | None = None) -> dict:
    """The new default's own session: its metrics (SUMO's ``--device.fcd.period``)."""
    run_dir = Path(tmp) / f"{name}-{seed}-default"
    info = _with_edge_data(run_dir, name, seed, "default", duration_s)
    metrics = json.loads((run_dir / "metrics.json").read_text())
    shutil.rmtree(run_dir)
    return {
        "scenario": Path(name).stem,
        "seed": seed,
        "recording": info["recording"],
        "metrics": metrics,
    }


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def half_width(values: list[float]) -> float:
    """The half-width of the 95 % t-interval of the mean of ``values``."""
    a = np.asarray(values, dtype=float)
    return T975[a.size - 1] * float(a.std(ddof=1)) / math.sqrt(a.size) if a.size > 1 else math.nan


def table(rows: list[dict], seeds: list[int], scenario: str) -> tuple[list[str], dict[str, bool]]:
    """The Markdown table of one scenario on ``seeds``: each recording's largest
    difference from the full recording over the seeds, against the half-width."""
    mine = [r for r in rows if r["scenario"] == scenario and r["seed"] in seeds]
    names = list(dict.fromkeys(k for r in mine for k in r["recordings"]))
    keys = (*METRICS, *COUNTS, *(k for k in NETWORK if k in mine[0]["recordings"]["every step"]))
    head = "| recording | " + " | ".join(f"`{k}`" for k in keys) + " | keeps all |"
    lines = [head, "|---" * (len(keys) + 2) + "|"]
    full = {k: [r["recordings"]["every step"][k] for r in mine] for k in keys}
    hw = {k: half_width(v) if all(x is not None for x in v) else math.nan for k, v in full.items()}
    lines.append(
        "| 95 % half-width (full) | "
        + " | ".join("n/a" if math.isnan(hw[k]) else f"{hw[k]:.4g}" for k in keys)
        + " | |"
    )
    verdict = {}
    for n in names[1:]:
        cells, ok = [], True
        for k in keys:
            diffs = []
            for r in mine:
                a, b = r["recordings"]["every step"][k], r["recordings"].get(n, {}).get(k)
                diffs.append(None if a is None or b is None else abs(b - a))
            if any(d is None for d in diffs) and not all(
                r["recordings"]["every step"][k] is None for r in mine
            ):
                cells.append("n/a")
                ok = False
                continue
            worst = max((d for d in diffs if d is not None), default=0.0)
            inside = worst <= hw[k] + 1e-12 or (math.isnan(hw[k]) and worst == 0.0)
            ok = ok and inside
            cells.append(f"{worst:.4g}" + ("" if inside else " **out**"))
        verdict[n] = ok
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {'yes' if ok else 'no'} |")
    return lines, verdict


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calibration", default="1-5", help="seeds the default is chosen on")
    ap.add_argument("--validation", default="6-10", help="seeds it is checked on")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--scenarios", nargs="+", default=list(SCENARIOS), help="names in scenarios/ or YAML files"
    )
    ap.add_argument("--check", action="store_true", help="also run the new default (seed 1)")
    ap.add_argument("--json", type=Path, help="write every value here too")
    ap.add_argument("--duration", type=float, help="session length [s] (the scenarios')")
    a = ap.parse_args()
    cal, val = seeds_of(a.calibration), seeds_of(a.validation)
    with tempfile.TemporaryDirectory(prefix="recording-rate-") as tmp:
        jobs = [(s, seed, tmp, a.duration) for s in a.scenarios for seed in (*cal, *val)]
        checks = [(s, cal[0], tmp, a.duration) for s in a.scenarios] if a.check else []
        with ProcessPoolExecutor(a.workers, max_tasks_per_child=1) as pool:
            rows = list(pool.map(one, *zip(*jobs, strict=True)))
            done = list(pool.map(check, *zip(*checks, strict=True))) if checks else []
    if a.json:
        a.json.write_text(json.dumps({"rows": rows, "checks": done}, indent=1))
    for s in (Path(n).stem for n in a.scenarios):
        for label, seeds in (("calibration", cal), ("validation", val)):
            lines, verdict = table(rows, seeds, s)
            print(f"\n### {s}, {label} seeds {seeds[0]}-{seeds[-1]}\n")
            print("Largest |recording - every step| over the seeds; **out**: beyond it.\n")
            print("\n".join(lines))
            kept = [p for p in PERIODS_S if verdict.get(f"every {p:g} s")]
            print(f"\ncoarsest period that keeps every metric: {max(kept, default=None)} s")
    for c in done:
        same = [r for r in rows if r["scenario"] == c["scenario"] and r["seed"] == c["seed"]]
        sub = same[0]["recordings"]["every 1 s"]
        diff = {k: (c["metrics"][k], sub[k]) for k in METRICS if c["metrics"][k] != sub[k]}
        print(f"\n{c['scenario']} seed {c['seed']}: the default's own session {c['recording']}")
        print("  equals the every-1-s subset on every metric" if not diff else f"  differs: {diff}")


if __name__ == "__main__":
    main()
