"""Metrics for open roads from a highway run directory (no SUMO).

From ``trajectories.parquet`` (read column by column, batch by batch) and SUMO's
``tripinfo.xml``, after the scenario's ``metrics.warmup_s`` (the road fills up first):

- ``speed_std_mps``: standard deviation of every car's speed sample on the road;
- ``mean_speed_mps``;
- ``flow_veh_per_h``: cars passing ``detector_x_m`` on the main road, per hour (on the
  closed ``ring`` layout, where nobody enters or leaves: density times mean speed,
  ``q = N v / L`` over all lanes);
- ``stop_and_go_share``: share of car-time slower than ``metrics.slow_mps`` (stop-and-go);
- ``travel_time_s``: mean trip duration of the cars that finished after the warm-up;
- ``fuel_ml_per_km``: fuel of those trips (SUMO's emission model, HBEFA by default)
  per kilometre driven, taking 745 g of gasoline per litre;
- ``equipped_share``: share of equipped cars among those seen.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from hsc_cosim.files import read_json

GASOLINE_G_PER_L = 745.0


def highway_metrics(
    run_dir: str | Path,
    run_info: dict | None = None,
    warmup_s: float | None = None,
    detector_x_m: float | None = None,
    slow_mps: float | None = None,
) -> dict:
    """Open-road metrics of ``run_dir`` (see the module docstring).

    ``warmup_s`` and ``slow_mps`` default to the scenario's ``metrics`` (120 s, 10 m/s).
    A session that ends before the warm-up has no window: its metrics are None and
    ``warnings`` says why.
    """
    run_dir = Path(run_dir)
    info = read_json(run_dir / "run.json") if run_info is None else run_info
    m = info["scenario"].get("metrics", {})
    warmup_s = m.get("warmup_s", 120.0) if warmup_s is None else warmup_s
    slow_mps = m.get("slow_mps", 10.0) if slow_mps is None else slow_mps
    length = info["road_length_m"]
    x_det = 0.9 * length if detector_x_m is None else detector_x_m
    n = s1 = s2 = slow = 0.0
    first_past: dict[str, float] = {}
    seen: dict[str, bool] = {}
    pf = pq.ParquetFile(run_dir / "trajectories.parquet")
    cols = ["t_s", "veh_id", "is_ego", "x_m", "y_m", "speed_mps"]
    for batch in pf.iter_batches(columns=cols, batch_size=500_000):
        b = batch.to_pandas()
        firsts = b.drop_duplicates("veh_id")
        seen.update(zip(firsts["veh_id"], firsts["is_ego"], strict=True))
        past = b[(b["x_m"] >= x_det) & (np.abs(b["y_m"]) < 50.0)]
        for vid, t in past.groupby("veh_id")["t_s"].min().items():
            first_past.setdefault(vid, t)
        v = b.loc[b["t_s"] >= warmup_s, "speed_mps"].to_numpy()
        n += v.size
        s1 += v.sum()
        s2 += np.square(v).sum()
        slow += np.count_nonzero(v < slow_mps)
    end = info.get("end_time_s") or info["scenario"]["duration_s"]
    warnings = []
    if end <= warmup_s or not n:
        warnings.append(f"no analysis window: the session ends at {end:g} s, not after the "
                        f"{warmup_s:g} s warm-up; the metrics are undefined")  # fmt: skip
        keys = ("speed_std_mps", "mean_speed_mps", "flow_veh_per_h", "stop_and_go_share",
                "travel_time_s", "fuel_ml_per_km")  # fmt: skip
        return {"penetration": info["penetration"], **dict.fromkeys(keys),
                "equipped_share": float(np.mean(list(seen.values()))) if seen else None,
                "vehicles": len(seen), "warnings": warnings}  # fmt: skip
    mean = s1 / n
    std = float(np.sqrt(max(s2 / n - mean * mean, 0.0)))
    passed = sum(1 for t in first_past.values() if t >= warmup_s)
    hours = max(end - warmup_s, 1e-9) / 3600.0
    flow = passed / hours
    if info.get("layout") == "ring":
        flow = len(seen) * float(mean) / length * 3600.0
    durations, fuel_mg, dist_m = [], 0.0, 0.0
    tripinfo = run_dir / "tripinfo.xml"
    if tripinfo.exists():
        for _, el in ET.iterparse(tripinfo):
            if el.tag != "tripinfo":
                continue
            if float(el.get("depart", 0.0)) >= warmup_s:
                durations.append(float(el.get("duration")))
                dist_m += float(el.get("routeLength", 0.0))
                em = el.find("emissions")
                if em is not None:
                    fuel_mg += float(em.get("fuel_abs", 0.0))
            el.clear()
    fuel_ml = fuel_mg / 1000.0 / GASOLINE_G_PER_L * 1000.0
    return {
        "penetration": info["penetration"],
        "speed_std_mps": std,
        "mean_speed_mps": float(mean),
        "flow_veh_per_h": flow,
        "stop_and_go_share": float(slow / n) if n else None,
        "travel_time_s": float(np.mean(durations)) if durations else None,
        "fuel_ml_per_km": fuel_ml / (dist_m / 1000.0) if dist_m else None,
        "equipped_share": float(np.mean(list(seen.values()))) if seen else None,
        "vehicles": len(seen),
        "warnings": warnings,
    }
