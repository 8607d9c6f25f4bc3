"""Metrics for open roads from a highway run directory (no SUMO).

From ``trajectories.parquet`` (read column by column, batch by batch) and SUMO's
``tripinfo.xml``, after the scenario's ``metrics.warmup_s`` (the road fills up first):

- ``speed_std_mps``: standard deviation of every car's speed sample on the road;
- ``mean_speed_mps``;
- ``flow_veh_per_h``: cars passing ``detector_x_m`` on the main road, per hour (on the
  closed ``ring`` layout, where nobody enters or leaves: density times mean speed,
  ``q = N v / L`` over all lanes);
- ``stop_and_go_share``: share of car-time slower than ``metrics.slow_mps`` (stop-and-go);
- ``travel_time_s``: mean trip duration of the cars that finished after the warm-up
  (None on the closed ring, where no trip ends);
- ``fuel_ml_per_km``: fuel burnt on the road after the warm-up (SUMO's edge-based
  emission output converted to ``emissions.csv``: HBEFA, mg) per kilometre driven then
  (every car's speed samples times the recording's period), taking 745 g of gasoline
  per litre;
- ``collisions``: contacts of equipped cars with their leaders (gap at most 0, our
  sensor) and collisions SUMO saw of plain cars (one per pair of cars: SUMO reports a
  collision every step while the cars overlap), after the warm-up;
- ``emergency_brakings``: brakings of plain cars at their emergency deceleration after
  the warm-up (SUMO's "performs emergency braking" warnings, one per braking);
  ``equipped_emergency_brakings`` the same of equipped cars;
- ``safety_interventions``: steps in which the safety layer capped an equipped car's
  command (the whole session);
- ``equipped_share``: share of equipped cars among those seen;
- with ``failure.enabled``: the same three counts from the silent failure on
  (``collisions_after_failure``, ``emergency_brakings_after_failure``,
  ``equipped_emergency_brakings_after_failure``).
"""

from __future__ import annotations

import csv
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from hsc_cosim.metrics.lights import Moves, signals_of
from hsc_cosim.models.traffic_rules import signal_passes
from hsc_cosim.storage.atomic import arrow_array, numbers, read_json, table_batches
from hsc_cosim.storage.rundir import listed, recording_period_s

GASOLINE_G_PER_L = 745.0
_EMERGENCY = re.compile(r"Vehicle '([^']+)' performs emergency braking.*?time=(\d+(?:\.\d+)?)")


def starts(events: list[tuple[str, float]], apart_s: float = 1.0) -> list[tuple[str, float]]:
    """The first of every run of ``(key, time_s)`` events of one key less than ``apart_s``
    apart, in time order: SUMO repeats a warning every step while its cause lasts."""
    out: list[tuple[str, float]] = []
    last: dict[str, float] = {}
    for key, t in sorted(events):
        if t - last.get(key, -math.inf) >= apart_s:
            out.append((key, t))
        last[key] = t
    return sorted(out, key=lambda e: (e[1], e[0]))


def emergency_brakings(log_file: Path) -> list[tuple[str, float]]:
    """``(vehicle, time_s)`` of every emergency braking in SUMO's log, each at its start
    (SUMO warns once per step while a car brakes at its emergency deceleration)."""
    if not log_file.exists():
        return []
    with log_file.open(encoding="utf-8", errors="replace") as f:
        return starts([(m[1], float(m[2])) for line in f if (m := _EMERGENCY.search(line))])


def _listed(run_dir: Path, name: str, info: dict, warnings: list[str]) -> Path | None:
    """The run's file ``name`` if its manifest lists it, else None and a warning (what
    it feeds is then unknown, never zero)."""
    try:
        return listed(run_dir, name, info)
    except FileNotFoundError:
        warnings.append(f"run.json lists no {name}: what it gives is undefined")
        return None


MIN_DRIVEN_KM = 0.1
"""Below this distance driven after the warm-up, fuel per kilometre is undefined (the
fuel of cars that stand, over next to no distance, grows without bound)."""


def _driven_enough(km: float, warnings: list[str]) -> bool:
    """Whether ``km`` driven after the warm-up make a fuel per kilometre; if not, say so."""
    if km >= MIN_DRIVEN_KM:
        return True
    least_m = 1000.0 * MIN_DRIVEN_KM
    warnings.append(
        f"the cars drove {1000.0 * km:.0f} m after the warm-up (less than "
        f"{least_m:g} m): fuel and CO2 per km are undefined"
    )
    return False


def road_fuel_mg(emissions_csv: Path) -> float | None:
    """Fuel of every edge in ``emissions.csv`` (SUMO's edge-based output, mg); None
    without it."""
    if not emissions_csv.exists():
        return None
    with emissions_csv.open(encoding="utf-8", newline="") as f:
        return sum(float(r["fuel_mg"]) for r in csv.DictReader(f))


@dataclass
class _RoadSamples:
    """Speed sums of the samples after the warm-up, each car's first time past the flow
    detector, and whether each car seen is equipped (its ``is_ego``)."""

    n: float = 0.0
    s1: float = 0.0
    s2: float = 0.0
    slow: float = 0.0
    first_past: dict[str, float] = field(default_factory=dict)
    seen: dict[str, bool] = field(default_factory=dict)


def _road_samples(
    run_dir: Path, info: dict, warmup_s: float, slow_mps: float, x_det: float
) -> _RoadSamples:
    """One pass over a highway's ``trajectories.parquet``, batch by batch."""
    import pyarrow.compute as pc

    s = _RoadSamples()
    cols = ["t_s", "veh_id", "is_ego", "x_m", "y_m", "speed_mps"]
    for batch in table_batches(listed(run_dir, "trajectories", info), cols, 500_000):
        b = batch.filter(pc.is_valid(batch["veh_id"]))  # a step without a car: no sample
        code, names, firsts = _firsts(b)
        s.seen.update(firsts)
        t, x, y = numbers(b["t_s"]), numbers(b["x_m"]), numbers(b["y_m"])
        past = (x >= x_det) & (np.abs(y) < 50.0)
        first_t = np.full(len(names), np.inf)
        np.minimum.at(first_t, code[past], t[past])
        for k in np.flatnonzero(np.isfinite(first_t)):
            s.first_past.setdefault(names[k], float(first_t[k]))
        v = numbers(b["speed_mps"])[t >= warmup_s]
        s.n += v.size
        s.s1 += v.sum()
        s.s2 += np.square(v).sum()
        s.slow += np.count_nonzero(v < slow_mps)
    return s


def _firsts(batch: pa.RecordBatch) -> tuple[np.ndarray, list[str], list[tuple[str, bool]]]:
    """Rows' car codes, the cars' ids by code, and ``(id, is_ego)`` in order of entry."""
    import pyarrow.compute as pc

    cars = pc.dictionary_encode(batch["veh_id"])
    code, names = numbers(cars.indices).astype(np.int64), cars.dictionary.to_pylist()
    ego = numbers(batch["is_ego"])
    first = np.sort(np.unique(code, return_index=True)[1])
    return code, names, [(names[code[i]], bool(ego[i])) for i in first]


def _highway_flow(
    info: dict, s: _RoadSamples, warmup_s: float, end_s: float, x_det: float, warnings: list[str]
) -> float | None:
    """Cars past the detector after the warm-up per hour (the closed ring: ``N v / L``)."""
    passed = sum(1 for t in s.first_past.values() if t >= warmup_s)
    hours = max(end_s - warmup_s, 1e-9) / 3600.0
    flow: float | None = passed / hours
    if info.get("layout") == "ring":
        flow = len(s.seen) * float(s.s1 / s.n) / info["road_length_m"] * 3600.0
    elif not s.first_past:  # nobody got there: the flow is unknown, not zero
        flow = None
        warnings.append(
            f"no car reached the flow detector at {x_det:g} m in the session: "
            "flow_veh_per_h is undefined"
        )
    return flow


def _completed_trips(
    run_dir: Path, info: dict, warmup_s: float, warnings: list[str]
) -> list[tuple[str | None, float, float]]:
    """Each trip that departed after the warm-up (SUMO's ``tripinfo.xml``, written on
    arrival): the car, its duration and its ``timeLoss`` (NaN without)."""
    trips = []
    tripinfo = _listed(run_dir, "tripinfo.xml", info, warnings)
    if tripinfo is not None:
        for _, el in ET.iterparse(tripinfo):
            if el.tag == "tripinfo" and float(el.get("depart", 0.0)) >= warmup_s:
                trips.append(
                    (el.get("id"), float(el.get("duration")), float(el.get("timeLoss", "nan")))
                )
            el.clear()
    return trips


def _highway_fuel(run_dir: Path, info: dict, km: float, warnings: list[str]) -> float | None:
    """Fuel burnt on the road after the warm-up per kilometre driven then (ml/km)."""
    emissions = None
    if info["scenario"]["metrics"].get("emissions", True):
        emissions = _listed(run_dir, "emissions.csv", info, warnings)
    else:
        warnings.append("metrics.emissions is false: no fuel_ml_per_km")
    fuel_mg = road_fuel_mg(emissions) if emissions is not None else None
    if fuel_mg is not None and _driven_enough(km, warnings):
        return float(fuel_mg / GASOLINE_G_PER_L / km)
    return None


def _no_window(end_s: float, warmup_s: float) -> str:
    """The warning of a session with no analysis window."""
    return (
        f"no analysis window: the session ends at {end_s:g} s, not after the "
        f"{warmup_s:g} s warm-up; the metrics are undefined"
    )


def open_road_metrics(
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
    if info.get("kind") == "sumocfg":
        return network_metrics(run_dir, info)
    m = info["scenario"].get("metrics", {})
    warmup_s = m.get("warmup_s", 120.0) if warmup_s is None else warmup_s
    slow_mps = m.get("slow_mps", 10.0) if slow_mps is None else slow_mps
    x_det = 0.9 * info["road_length_m"] if detector_x_m is None else detector_x_m
    s = _road_samples(run_dir, info, warmup_s, slow_mps, x_det)
    end = info.get("end_time_s") or info["scenario"]["duration_s"]
    no_vehicle(s.seen, end)
    warnings = []
    seen = cars_seen(info, s.seen)
    if end <= warmup_s or not s.n:
        warnings.append(_no_window(end, warmup_s))
        keys = (
            "speed_std_mps",
            "mean_speed_mps",
            "flow_veh_per_h",
            "stop_and_go_share",
            "travel_time_s",
            "fuel_ml_per_km",
        )
        return {
            "penetration": info["penetration"],
            **dict.fromkeys(keys),
            **seen,
            "warnings": warnings,
        }
    mean = s.s1 / s.n
    flow = _highway_flow(info, s, warmup_s, end, x_det, warnings)
    durations = [d for _, d, _ in _completed_trips(run_dir, info, warmup_s, warnings)]
    km = s.s1 * recording_period_s(info) / 1000.0  # every car's speed, every sample
    fuel = _highway_fuel(run_dir, info, km, warnings)
    return {
        "penetration": info["penetration"],
        "speed_std_mps": float(np.sqrt(max(s.s2 / s.n - mean * mean, 0.0))),
        "mean_speed_mps": float(mean),
        "flow_veh_per_h": flow,
        "stop_and_go_share": float(s.slow / s.n) if s.n else None,
        "travel_time_s": float(np.mean(durations)) if durations else None,
        "fuel_ml_per_km": fuel,
        **event_counts(run_dir, info, with_unrecorded(s.seen, info), warmup_s, warnings),
        "safety_interventions": info.get("safety_interventions", 0),
        **seen,
        "warnings": warnings,
    }


def cars_seen(info: dict, seen: dict[str, bool]) -> dict[str, float | int | None]:
    """``vehicles`` and ``equipped_share``: the cars in the network during the session
    (``seen``, each car's ``is_ego``, when every step is recorded; else SUMO's counts of
    insertions in ``run.json``: a car inserted in the last period has no row)."""
    n = info.get("vehicles_inserted")
    if recording_period_s(info) > info["scenario"]["step_length_s"] + 1e-9 and n:
        return {"equipped_share": info["equipped_inserted"] / n, "vehicles": n}
    return {
        "equipped_share": float(np.mean(list(seen.values()))) if seen else None,
        "vehicles": len(seen),
    }


def no_vehicle(seen: dict[str, bool], end_s: float) -> None:
    """Refuse a session in which no car was ever in the network: its metrics are undefined
    (``ValueError``, one line; the session fails with it)."""
    if not seen:
        raise ValueError(
            f"no vehicle was in the network during the session (to {end_s:g} s): "
            "its metrics are undefined"
        )


def event_counts(
    run_dir: Path, info: dict, seen: dict[str, bool], warmup_s: float, warnings: list[str]
) -> dict[str, int | None]:
    """Collisions and emergency brakings after the warm-up (and after the failure), plain
    and equipped cars apart (``seen``: each car's ``is_ego``); see the module docstring."""
    fail_s = info.get("failure_time_s")
    contacts = [c["t_s"] for c in info.get("ego_contacts", [])]  # equipped cars: our sensor's
    sumo = {True: [], False: []}  # SUMO's collisions by the collider's group, once a pair
    junction = {True: [], False: []}  # of them, those on a junction
    for c in info.get("sumo_collisions", []):
        ego = c.get("collider_equipped", seen.get(c["collider"], False))  # older runs: rows
        sumo[ego].append((f"{c['collider']}>{c['victim']}", c["t_s"]))
        if c.get("lane", "").startswith(":"):
            junction[ego].append((f"{c['collider']}>{c['victim']}", c["t_s"]))
    contacts += [t for _, t in starts(sumo[False])]  # plain cars: SUMO's, once per collision
    contacts += [t for _, t in starts(junction[True])]  # equipped: SUMO's foes at junctions
    log = _listed(run_dir, "sumo/sumo.log", info, warnings)
    brakings = emergency_brakings(log) if log is not None else None
    events = {
        "collisions": contacts,
        "emergency_brakings": None
        if brakings is None
        else [t for vid, t in brakings if not seen.get(vid, False)],
        "equipped_emergency_brakings": None
        if brakings is None
        else [t for vid, t in brakings if seen.get(vid, False)],
    }
    if info.get("kind") == "sumocfg":  # SUMO checks a configuration's junctions
        events |= {
            "junction_collisions": [t for _, t in starts(junction[False])],
            "equipped_junction_collisions": [t for _, t in starts(junction[True])],
        }
    counts = {k: None if ts is None else sum(t >= warmup_s for t in ts) for k, ts in events.items()}
    if fail_s is not None:
        counts |= {
            f"{k}_after_failure": None if ts is None else sum(t >= fail_s for t in ts)
            for k, ts in events.items()
        }
    return counts


class _Moments:
    """Running count, sum, sum of squares and slow count of speed samples, by index."""

    def __init__(self, n: int) -> None:
        self.n, self.s1, self.s2, self.slow = (np.zeros(n) for _ in range(4))

    def add(self, index: np.ndarray, v: np.ndarray, slow_mps: float, n: int) -> None:
        self.n += np.bincount(index, minlength=n)[:n]
        self.s1 += np.bincount(index, v, minlength=n)[:n]
        self.s2 += np.bincount(index, v * v, minlength=n)[:n]
        self.slow += np.bincount(index, v < slow_mps, minlength=n)[:n]

    def summary(self, i: int) -> dict[str, float | None]:
        """Mean, standard deviation and slow share of index ``i`` (None without samples)."""
        n = self.n[i]
        if not n:
            return {"mean_speed_mps": None, "speed_std_mps": None, "stop_and_go_share": None}
        mean = self.s1[i] / n
        return {
            "mean_speed_mps": float(mean),
            "speed_std_mps": float(np.sqrt(max(self.s2[i] / n - mean * mean, 0.0))),
            "stop_and_go_share": float(self.slow[i] / n),
        }


def _network_samples(
    run_dir: Path, info: dict, warmup_s: float, slow_mps: float, moves: Moves
) -> tuple[_Moments, _Moments, dict[str, int], dict[str, bool]]:
    """One pass over a configuration's ``trajectories.parquet``: the speed moments of all,
    plain and equipped cars, and by edge (internal junction lanes left out), the edges'
    indices, whether each car seen is equipped; ``moves`` gathers the lane changes."""
    import pyarrow.compute as pc

    groups = _Moments(3)  # all, plain, equipped
    edge_ids: dict[str, int] = {}
    edges = _Moments(0)
    seen: dict[str, bool] = {}
    columns = ["t_s", "veh_id", "is_ego", "speed_mps", "lane"]
    for batch in table_batches(listed(run_dir, "trajectories", info), columns, 500_000):
        moves.add(batch)
        for vid, ego in _firsts(batch.filter(pc.is_valid(batch["veh_id"])))[2]:
            seen.setdefault(vid, ego)
        keep = (numbers(batch["t_s"]) >= warmup_s) & numbers(pc.is_valid(batch["lane"]))
        b = batch.filter(arrow_array(keep))  # a step without a car (a null lane): no sample
        if not b.num_rows:
            continue
        v = numbers(b["speed_mps"]).astype(float)
        ego = numbers(b["is_ego"]).astype(np.int64)
        groups.add(np.zeros(v.size, dtype=np.int64), v, slow_mps, 3)
        groups.add(1 + ego, v, slow_mps, 3)
        lanes = pc.dictionary_encode(b["lane"])  # a record batch's column: one array
        codes = []
        for lane in lanes.dictionary.to_pylist():
            edge = lane.rpartition("_")[0] if not lane.startswith(":") else ""
            codes.append(edge_ids.setdefault(edge, len(edge_ids)) if edge else -1)
        idx = np.asarray(codes, dtype=np.int64)[numbers(lanes.indices).astype(np.int64)]
        if len(edge_ids) > edges.n.size:
            grown = _Moments(len(edge_ids))
            for name in ("n", "s1", "s2", "slow"):
                getattr(grown, name)[: edges.n.size] = getattr(edges, name)
            edges = grown
        on = idx >= 0
        edges.add(idx[on], v[on], slow_mps, len(edge_ids))
    return groups, edges, edge_ids, seen


def with_unrecorded(seen: dict[str, bool], info: dict) -> dict[str, bool]:
    """A copy of ``seen`` (each car with a row: its ``is_ego``) with the equipped cars that
    have no row (``run.json`` ``equipped_unrecorded``: recorded every second, a car that
    stayed less than a second), so that their events and trips count as equipped."""
    return seen | dict.fromkeys(info.get("equipped_unrecorded", ()), True)


def _edge_flow(
    run_dir: Path, info: dict, hours: float, per_edge: dict, warnings: list[str]
) -> float | None:
    """The edges' flows (``edges.csv``) weighted by their lengths: the distance driven over
    the edges' length and the time (Edie 1963); each edge's flow and density go to
    ``per_edge``."""
    driven_km = length_km = 0.0
    table = _listed(run_dir, "edges.csv", info, warnings)
    if table is not None:
        with table.open(encoding="utf-8", newline="") as f:
            for r in csv.DictReader(f):
                sampled, speed, density = (
                    float(r[k] or 0.0) for k in ("sampled_s", "speed_mps", "density_veh_per_km")
                )
                if density <= 0:
                    continue
                span_h = (float(r["end_s"]) - float(r["begin_s"])) / 3600.0
                driven_km += sampled * speed / 1000.0
                length_km += sampled / 3600.0 / span_h / density  # L = time spent / (T k)
                per_edge.setdefault(r["edge"], {}).update(
                    flow_veh_per_h=density * speed * 3.6, density_veh_per_km=density
                )
    return driven_km / hours / length_km if length_km > 0 else None


def _trip_means(
    run_dir: Path, info: dict, warmup_s: float, seen: dict[str, bool], warnings: list[str]
) -> dict[str, float | None]:
    """Mean travel time and time loss of the completed trips: all, plain and equipped."""
    trips: dict[str, list[tuple[float, float]]] = {"": [], "plain_": [], "equipped_": []}
    for vid, duration, loss in _completed_trips(run_dir, info, warmup_s, warnings):
        trips[""].append((duration, loss))
        trips["equipped_" if seen.get(vid, False) else "plain_"].append((duration, loss))
    out = {}
    for prefix, rows in trips.items():
        a = np.array(rows).reshape(-1, 2)
        out[prefix + "travel_time_s"] = float(a[:, 0].mean()) if rows else None
        out[prefix + "time_loss_s"] = float(a[:, 1].mean()) if rows else None
    return out


def _network_emissions(
    run_dir: Path, info: dict, km: float, warnings: list[str]
) -> dict[str, float | None]:
    """Fuel and CO2 per kilometre driven after the warm-up (SUMO's edge-based emissions)."""
    out: dict[str, float | None] = {"fuel_ml_per_km": None, "co2_g_per_km": None}
    if info["scenario"]["metrics"].get("emissions", True):
        emissions = _listed(run_dir, "emissions.csv", info, warnings)
        if emissions is not None and _driven_enough(km, warnings):
            with emissions.open(encoding="utf-8", newline="") as f:
                rows = list(csv.DictReader(f))
            out["fuel_ml_per_km"] = sum(float(r["fuel_mg"]) for r in rows) / GASOLINE_G_PER_L / km
            out["co2_g_per_km"] = sum(float(r["co2_mg"]) for r in rows) / 1000.0 / km
    else:
        warnings.append("metrics.emissions is false: no fuel_ml_per_km, co2_g_per_km")
    return out


def network_metrics(run_dir: str | Path, run_info: dict | None = None) -> dict:
    """Metrics of a session on a SUMO configuration's network, ``metrics.warmup_s`` after
    its begin on, from SUMO's own outputs.

    - ``speed_std_mps``, ``mean_speed_mps``, ``stop_and_go_share``: every car's speed
      samples (SUMO's FCD, ``trajectories.parquet``), car-time slower than
      ``metrics.slow_mps`` the last; ``plain_`` and ``equipped_`` the same of each group,
      and by edge in ``per_edge`` (internal junction lanes left out);
    - ``flow_veh_per_h``: the edges' flows (SUMO's edge-based traffic output,
      ``edges.csv``: density times speed, also in ``per_edge`` with the density) weighted
      by their lengths, i.e. the distance driven over the edges' length and the time
      (Edie 1963);
    - ``travel_time_s``, ``time_loss_s``: mean duration and time loss of the trips that
      departed after the warm-up (SUMO's ``tripinfo.xml``), all, ``plain_`` and
      ``equipped_``;
    - ``fuel_ml_per_km``, ``co2_g_per_km``: SUMO's edge-based emissions
      (``emissions.csv``, HBEFA) per kilometre driven, 745 g of gasoline per litre;
    - ``collisions``, ``emergency_brakings``, ``equipped_emergency_brakings``: as on the
      highway (:func:`event_counts`), the collisions of equipped cars with foes on a
      junction among them; ``junction_collisions``, ``equipped_junction_collisions``:
      SUMO's collisions on junctions (``collision.check-junctions``) by plain and by
      equipped colliders; ``teleports``: SUMO's, the whole session, ``equipped_teleports``
      of them equipped cars';
    - ``signal_passes``, ``red_light_passes`` and their ``equipped_`` counterparts: the
      crossings of a stop line a traffic light controls, and those on red or red-yellow
      (the light's state in the step that moved the car onto the junction,
      ``signals.json``; :func:`hsc_cosim.models.traffic_rules.signal_passes`);
    - ``plain_vehicle_h``, ``equipped_vehicle_h``: the hours each group drove (the
      exposure of the rules' rates in a study's report).
    """
    run_dir = Path(run_dir)
    info = read_json(run_dir / "run.json") if run_info is None else run_info
    m = info["scenario"]["metrics"]
    begin_s = info["scenario"]["begin_s"]
    warmup_s, slow_mps = begin_s + m["warmup_s"], m["slow_mps"]  # SUMO's time
    step_s = recording_period_s(info)  # each speed sample's time
    warnings: list[str] = []
    signals = signals_of(run_dir, info)
    moves = Moves({a for a, _ in signals[0]} if signals and signals[2] is None else set())
    groups, edges, edge_ids, seen = _network_samples(run_dir, info, warmup_s, slow_mps, moves)
    end = info.get("end_time_s") or (begin_s + info["scenario"]["duration_s"])
    no_vehicle(seen, end)
    group_of = with_unrecorded(seen, info)  # each car's group for its trip and events
    out: dict = {"penetration": info["penetration"]}
    for prefix, i in (("", 0), ("plain_", 1), ("equipped_", 2)):
        out |= {prefix + k: v for k, v in groups.summary(i).items()}
    if end <= warmup_s:
        warnings.append(_no_window(end, warmup_s))
    elif not groups.n[0]:
        warnings.append(
            f"no analysis window: no vehicle was in the network after the "
            f"{warmup_s:g} s warm-up; the metrics are undefined"
        )
    per_edge = {e: edges.summary(i) for e, i in edge_ids.items()}
    hours = max(end - warmup_s, 1e-9) / 3600.0
    out["flow_veh_per_h"] = _edge_flow(run_dir, info, hours, per_edge, warnings)
    out |= _trip_means(run_dir, info, warmup_s, group_of, warnings)
    out |= _network_emissions(run_dir, info, groups.s1[0] * step_s / 1000.0, warnings)
    if signals is not None:
        table, states, crossings = signals
        out |= signal_passes(
            moves.moves if crossings is None else crossings, table, states, warmup_s
        )
    out |= {
        "plain_vehicle_h": float(groups.n[1]) * step_s / 3600.0,
        "equipped_vehicle_h": float(groups.n[2]) * step_s / 3600.0,
    }
    out |= event_counts(run_dir, info, group_of, warmup_s, warnings)
    if end <= warmup_s or not groups.n[0]:  # no window: nothing in it is measured, not even 0
        out = {k: None if k != "penetration" else v for k, v in out.items()}
        per_edge = {}
    return out | {
        "teleports": info.get("teleports"),
        "equipped_teleports": info.get("equipped_teleported"),
        "safety_interventions": info.get("safety_interventions", 0),
        **cars_seen(info, seen),
        "per_edge": dict(sorted(per_edge.items())),
        "warnings": warnings,
    }
