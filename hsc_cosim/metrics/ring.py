"""The paper's metrics (section IV) for one run directory.

Everything is computed from the exported files (``trajectories``, ``ego``, ``run.json``),
so old runs can be re-analysed without SUMO. Metric definitions and their parameters
(``scenario.metrics`` in ``run.json``):

- analysis window: from the transient (75 s) to the silent failure (haptic, automated)
  or the end of the session;
- ``ego_speed_std_mps``: population std of the ego speed over the window;
- ``braking_instances``: the paper's brake presses, rising edges of the brake pedal above
  ``brake_threshold_frac`` in the window; none (null) for the ``idm`` ego, which has no
  pedals (Stern et al.'s braking events, below, count every car's decelerations alike);
- ``platoon_speed_std_mps``: mean over all cars (ego included) of each car's speed std;
- ``jam_lifetime_s``: the paper's "first moment at which none of the cars had zero
  speed anymore", read as *never again*: from the transient to the last instant a car
  stands (speed below ``standstill_speed_mps``); the window length (405 s) if a car
  still stands in the window's last ``sustained_window_s``; 0 if none stands;
- ``jam_lifetime_first_free_s``: the literal first instant with no car standing; in
  SUMO a living stop-and-go wave has such instants, so it is nearly always 0 (kept
  for comparison, see ``docs/calibration.md``);
- ``jam_dissipated``: ``jam_lifetime_s`` below the window length (the paper's count of
  participants who did not dissipate the jam);
- ``throughput_veh_per_min``: crossings of the ring origin over the session per minute;
- ``collisions``: events where a car's bumper-to-bumper gap reaches 0 (rising edges);
- Stern et al. (2018)'s measures over the window, every car alike
  (:mod:`hsc_cosim.metrics.stern`): ``accel_std_mps2`` (their ``tau`` when the session is
  the uncontrolled one), ``vehicle_km``, ``speed_std_all_mps``,
  ``density_throughput_veh_per_h`` and ``braking_descents`` (what counts the braking
  events at any ``tau``: the analysis pairs a session with its experiment's uncontrolled
  one);
- safety after the silent failure (null without one): ``failure_time_s``;
  ``reaction_time_s`` from the failure to the driver's first brake press
  (``driver_brake`` above ``brake_threshold_frac``); ``min_gap_after_failure_m``, the
  ego's minimum gap in the ``failure.observe_s`` (15 s) after it; and
  ``collision_after_failure``, the gap reaching 0 after it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hsc_cosim.metrics.stern import session_measures
from hsc_cosim.storage.atomic import read_json
from hsc_cosim.storage.rundir import COMPLETE_ENDINGS, read_columns

TRAJECTORY_COLUMNS = ("t_s", "veh_id", "speed_mps", "accel_mps2", "gap_m", "ring_m")
EGO_METRIC_COLUMNS = ("t_s", "speed_mps", "brake", "accel_mps2", "gap_m", "driver_brake")
"""The columns of ``trajectories`` and ``ego`` the metrics read."""

METRIC_KEYS = (
    "ego_speed_std_mps",
    "braking_instances",
    "platoon_speed_std_mps",
    "jam_lifetime_s",
    "jam_lifetime_first_free_s",
    "jam_dissipated",
    "throughput_veh_per_min",
    "collisions",
    "teleports",
    "failure_time_s",
    "reaction_time_s",
    "min_gap_after_failure_m",
    "collision_after_failure",
)
EXTRA_KEYS = (
    "mean_speed_mps",
    "ego_mean_speed_mps",
    "ego_mean_gap_m",
    "accel_std_mps2",
    "vehicle_km",
    "speed_std_all_mps",
    "density_throughput_veh_per_h",
)


def rising_edges(active: np.ndarray) -> int:
    """Number of False -> True transitions (an initially True signal counts once)."""
    a = np.asarray(active, dtype=bool)
    if a.size == 0:
        return 0
    return int(a[0]) + int(np.count_nonzero(a[1:] & ~a[:-1]))


def jam_lifetimes(
    t_s: np.ndarray, standing: np.ndarray, start_s: float, end_s: float, sustained_s: float
) -> tuple[float, float]:
    """Jam lifetime and first-free lifetime from a per-instant "some car stands" flag.

    Returns ``(lifetime, first_free)`` as defined in the module docstring.
    """
    window = end_s - start_s
    inside = (t_s >= start_s) & (t_s <= end_s)
    t, stand = t_s[inside], standing[inside]
    free = np.flatnonzero(~stand)
    first_free = float(t[free[0]] - start_s) if free.size else window
    if not stand.any():
        lifetime = 0.0
    elif stand[t > end_s - sustained_s].any():
        lifetime = window
    else:
        lifetime = float(t[np.flatnonzero(stand)[-1]] - start_s)
    return lifetime, first_free


def origin_crossings(ring_m: np.ndarray, loop_m: float) -> int:
    """Forward passes of ring coordinate 0, ``ring_m`` of shape ``(steps, cars)``."""
    return int(np.count_nonzero(np.diff(ring_m, axis=0) < -0.5 * loop_m))


def contact_events(gap_m: np.ndarray) -> int:
    """Collisions: rising edges of ``gap <= 0`` per car, ``gap_m`` of shape ``(steps, cars)``."""
    contact = gap_m <= 0.0
    first = np.count_nonzero(contact[0])
    return int(first + np.count_nonzero(contact[1:] & ~contact[:-1]))


def failure_metrics(
    ego: Mapping[str, np.ndarray], failure_s: float | None, scenario: dict, brake_threshold: float
) -> dict:
    """Safety metrics after the silent failure (all None without a failure)."""
    if failure_s is None:
        return dict.fromkeys(METRIC_KEYS[-4:])
    t = ego["t_s"]
    gap = ego["gap_m"]
    after = t >= failure_s - 1e-9
    brake = np.nan_to_num(ego["driver_brake"][after]) > brake_threshold
    pressed = np.flatnonzero(brake)
    observe = after & (t <= failure_s + scenario["failure"]["observe_s"] + 1e-9)
    return {
        "failure_time_s": float(failure_s),
        "reaction_time_s": float(t[after][pressed[0]] - failure_s) if pressed.size else None,
        "min_gap_after_failure_m": _stat(np.min, gap[observe]),
        "collision_after_failure": bool((gap[after] <= 0.0).any()),
    }


def brake_presses(brake: np.ndarray, threshold: float, warnings: list[str]) -> int | None:
    """The paper's braking instances: rising edges of the brake pedal above ``threshold``;
    None for an ego without pedals (the ``idm`` ego: NaN), with a warning."""
    if np.isnan(brake).all():
        warnings.append(
            "the ego has no pedals (idm): no braking instances (brake presses); Stern et "
            "al.'s braking events count its decelerations as every car's"
        )
        return None
    return rising_edges(brake > threshold)


def _stat(fn, values: np.ndarray) -> float | None:
    """``fn(values)`` as a float, or None (JSON null) for an empty window."""
    return float(fn(values)) if values.size else None


def _wide(traj: Mapping[str, np.ndarray], column: str, veh_ids: list[str]) -> np.ndarray:
    """``(steps, cars)`` array of a trajectory column, cars in run order.

    The files are written step by step with the cars in run order, so the column is a
    reshape; a table in any other order (edited, or from elsewhere) is pivoted.
    """
    n = len(veh_ids)
    ids = traj["veh_id"]
    if len(ids) % n == 0 and (ids.reshape(-1, n) == np.asarray(veh_ids, dtype=object)).all():
        return traj[column].astype(float).reshape(-1, n)
    import pandas as pd

    table = pd.DataFrame(traj).pivot(index="t_s", columns="veh_id", values=column)
    return table[veh_ids].to_numpy(dtype=float)


def compute_metrics(run_dir: str | Path, run_info: dict | None = None) -> dict:
    """The paper's metrics for the run in ``run_dir`` (keys as in :data:`METRIC_KEYS`).

    A metric that the data cannot give is None (JSON null), never a made-up number, and
    ``warnings`` says why: no analysis window (the session ends before the transient),
    a window shorter than ``sustained_window_s`` (no jam lifetime), a session that did
    not run to its end.
    """
    run_dir = Path(run_dir)
    if run_info is None:
        run_info = read_json(run_dir / "run.json")
    m = run_info["scenario"]["metrics"]
    veh_ids = run_info["vehicles"]
    traj = read_columns(run_dir, "trajectories", TRAJECTORY_COLUMNS, run_info)
    ego = read_columns(run_dir, "ego", EGO_METRIC_COLUMNS, run_info)
    t = np.unique(traj["t_s"])
    speed = _wide(traj, "speed_mps", veh_ids)
    gap = _wide(traj, "gap_m", veh_ids)
    start = m["transient_s"]
    failure_s = run_info.get("failure_time_s")
    end = float(t[-1]) if failure_s is None else min(float(t[-1]), failure_s)
    warnings = []
    ended = run_info.get("ended_by")
    if ended not in COMPLETE_ENDINGS:
        warnings.append(
            f"the session ended by {ended} at {float(t[-1]):g} s: metrics cover "
            "only what was recorded"
        )
    out: dict = dict.fromkeys(METRIC_KEYS) | dict.fromkeys(EXTRA_KEYS)
    out |= {"collisions": contact_events(gap), "teleports": int(run_info["teleports"])}
    out |= failure_metrics(ego, failure_s, run_info["scenario"], m["brake_threshold_frac"])
    win = (t >= start) & (t <= end)
    ego_t = ego["t_s"]
    ego_win = (ego_t >= start) & (ego_t <= end)
    if np.count_nonzero(win) < 2:
        warnings.append(
            f"no analysis window: the data end at {end:g} s, not after the "
            f"{start:g} s transient; the paper's metrics are undefined"
        )
        return out | {"warnings": warnings}
    ego_speed = ego["speed_mps"][ego_win]
    presses = brake_presses(ego["brake"][ego_win], m["brake_threshold_frac"], warnings)
    minutes = (end - t[0] + run_info["step_length_s"]) / 60.0
    ring = _wide(traj, "ring_m", veh_ids)
    out |= {
        "ego_speed_std_mps": _stat(np.std, ego_speed),
        "braking_instances": presses,
        "platoon_speed_std_mps": _stat(lambda v: np.std(v, axis=0).mean(), speed[win]),
        "throughput_veh_per_min": origin_crossings(ring[t <= end], run_info["ring_length_m"])
        / minutes,
        "mean_speed_mps": _stat(np.mean, speed[win]),
        "ego_mean_speed_mps": _stat(np.mean, ego_speed),
        "ego_mean_gap_m": _stat(np.mean, ego["gap_m"][ego_win]),
        **session_measures(
            speed[win],
            _wide(traj, "accel_mps2", veh_ids)[win],
            run_info["step_length_s"],
            run_info["ring_length_m"],
        ),
    }
    if end - start < m["sustained_window_s"]:
        warnings.append(
            f"the analysis window ({end - start:g} s) is shorter than "
            f"metrics.sustained_window_s ({m['sustained_window_s']:g} s): no jam "
            "lifetime"
        )
    else:
        standing = (speed < m["standstill_speed_mps"]).any(axis=1)
        lifetime, first_free = jam_lifetimes(t, standing, start, end, m["sustained_window_s"])
        out |= {
            "jam_lifetime_s": lifetime,
            "jam_lifetime_first_free_s": first_free,
            "jam_dissipated": bool(lifetime < end - start),
        }
    return out | {"warnings": warnings}
