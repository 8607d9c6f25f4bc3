"""Stern et al. (2018)'s measures of a ring session, computed from every car's trajectory.

Stern, Cui, Delle Monache et al., "Dissipation of stop-and-go waves via control of
autonomous vehicles: Field experiments", Transportation Research Part C 89 (2018), define
for every vehicle of an experiment alike:

- **braking events**: the number of times a vehicle's acceleration falls below ``-tau``,
  where ``tau`` is the mean over all vehicles of the standard deviation of their
  acceleration in the *uncontrolled* interval, recomputed per experiment; averaged over the
  vehicles, and per vehicle per kilometre (their ``kappa``);
- the **speed standard deviation** of all vehicles over the interval;
- the **throughput** as density times mean speed.

``tau`` comes from another session (the uncontrolled one of the same traffic), so a session
keeps what any ``tau`` needs: each car's descents (:func:`descents`), from which
:func:`braking_events` counts exactly what the rising edges of ``accel < -tau`` would.
"""

from __future__ import annotations

import numpy as np

DESCENT_FLOOR_MPS2 = 0.05
"""Descents that stay above ``-DESCENT_FLOOR_MPS2`` are not kept: exact for any ``tau`` of
at least this (an uncontrolled ring's ``tau`` is about 0.5 m/s²)."""

START_MPS2 = 1e9
"""The level a car's first acceleration descends from: a car below ``-tau`` when the
interval starts has fallen below it once (as :func:`hsc_cosim.metrics.ring.rising_edges`
counts an initially true signal)."""


STERN_METRICS = (
    (
        "accel_std_mps2",
        "acceleration std",
        "m/s²",
        "mean over the {cars} cars of each car's acceleration standard deviation in the "
        "window: Stern's tau when the session is its experiment's uncontrolled one",
    ),
    ("vehicle_km", "distance driven", "km", "the distance every car drove in the window, summed"),
    (
        "speed_std_all_mps",
        "speed std of all cars",
        "m/s",
        "standard deviation of every car's speed at every instant of the window together",
    ),
    (
        "density_throughput_veh_per_h",
        "throughput (density x speed)",
        "veh/h",
        "the ring's density ({cars} cars over its length) times the mean speed of all cars "
        "in the window",
    ),
)
"""The per-session measures (key, label, unit, definition) the metrics registry lists."""


def descents(accel_mps2: np.ndarray, floor_mps2: float = DESCENT_FLOOR_MPS2) -> np.ndarray:
    """The descents of every car's acceleration: ``(m, M)`` pairs, one per maximal run of
    non-increasing steps that falls (from its first value ``M`` to its last ``m``), each
    car's first value descending from :data:`START_MPS2`; only those with ``m`` below
    ``-floor_mps2``.

    ``accel_mps2`` is ``(steps, cars)``. Within such a run the acceleration crosses a level
    ``c`` downwards (``a[k-1] >= c > a[k]``) once exactly when ``m < c <= M``, and outside
    the runs never, so the pairs count every level's crossings (:func:`braking_events`).
    """
    a = np.asarray(accel_mps2, dtype=float)
    out = []
    for car in a.T:
        x = np.concatenate(([START_MPS2], car))
        falls = np.diff(x) <= 0.0  # non-increasing steps
        # runs of non-increasing steps: [start, end) in step indices
        edges = np.diff(np.concatenate(([0], falls.view(np.int8), [0])))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        top, bottom = x[starts], x[ends]
        keep = (bottom < top) & (bottom < -floor_mps2)
        out.append(np.column_stack((bottom[keep], top[keep])))
    return np.concatenate(out) if out else np.zeros((0, 2))


def braking_events(pairs: np.ndarray, tau_mps2: float) -> int:
    """How many times the accelerations of :func:`descents` fall below ``-tau_mps2``
    (the rising edges of ``accel < -tau`` of every car, summed)."""
    p = np.asarray(pairs, dtype=float).reshape(-1, 2)
    c = -float(tau_mps2)
    return int(np.count_nonzero((p[:, 0] < c) & (c <= p[:, 1])))


def session_measures(
    speed_mps: np.ndarray, accel_mps2: np.ndarray, step_s: float, loop_m: float
) -> dict:
    """What a session holds of Stern et al.'s measures over its window: ``speed_mps`` and
    ``accel_mps2`` are ``(steps, cars)``.

    ``accel_std_mps2`` (the mean over the cars of each car's acceleration standard
    deviation: ``tau`` when the session is the uncontrolled one), ``vehicle_km`` (the
    distance every car drove, summed), ``speed_std_all_mps`` (the standard deviation of
    every car's speed at every instant together), ``density_throughput_veh_per_h``
    (density ``cars / loop`` times the mean speed) and ``braking_descents`` (the descents
    and their floor, for any ``tau``).
    """
    v = np.asarray(speed_mps, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    density_veh_per_km = v.shape[1] / (loop_m / 1000.0)
    return {
        "accel_std_mps2": float(np.std(a, axis=0).mean()),
        "vehicle_km": float(v.sum() * step_s / 1000.0),
        "speed_std_all_mps": float(np.std(v)),
        "density_throughput_veh_per_h": float(density_veh_per_km * v.mean() * 3.6),
        "braking_descents": {
            "floor_mps2": DESCENT_FLOOR_MPS2,
            "pairs_mps2": descents(a).tolist(),
        },
    }


def events_at(measures: dict, tau_mps2: float, n_cars: int) -> tuple[float, float] | None:
    """A session's braking events per vehicle and per vehicle per km (``kappa``) at the
    ``tau`` of its experiment's uncontrolled session; None if ``tau`` is below the kept
    descents' floor (the count would be incomplete) or nothing was driven."""
    d = measures.get("braking_descents")
    km = measures.get("vehicle_km")
    if not d or not km or tau_mps2 < d["floor_mps2"] or n_cars < 1:
        return None
    n = braking_events(np.asarray(d["pairs_mps2"], dtype=float), tau_mps2)
    return n / n_cars, n / km
