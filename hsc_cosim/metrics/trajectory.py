"""The trajectory tables' schemas, and the ring's geometry of trajectories (leaders and
gaps from ring coordinates).

A run's ``trajectories`` table has the columns of :data:`RING_TRAJECTORY` (the ring,
recorded by :class:`hsc_cosim.session.ring_road.RingRoad`) or :data:`OPEN_ROAD_TRAJECTORY` (an
open road or a configuration's network: SUMO's FCD converted, or a script's cars read by
the step listener); the ring's ego table has :data:`EGO_COLUMNS`.
"""

from __future__ import annotations

import numpy as np

RING_TRAJECTORY: dict[str, str] = {
    "t_s": "float64",
    "veh_id": "dictionary",
    "is_ego": "bool",
    "s_m": "float64",
    "ring_m": "float32",
    "x_m": "float32",
    "y_m": "float32",
    "speed_mps": "float32",
    "accel_mps2": "float32",
    "gap_m": "float32",
    "leader_id": "dictionary",
}
"""The ring's trajectory columns and their Arrow types: per step every car in placement
order; ``s_m`` the distance driven since the start, ``ring_m`` the ring coordinate;
float32 positions (30 micrometres at the ring's 264 m), time and ``s_m`` float64; car ids
a dictionary of the ring's cars."""

OPEN_ROAD_TRAJECTORY: dict[str, str] = {
    "t_s": "float64",
    "veh_id": "string",
    "is_ego": "bool",
    "x_m": "float32",
    "y_m": "float32",
    "speed_mps": "float32",
    "accel_mps2": "float32",
    "lane": "string",
    "pos_m": "float32",
}
"""An open road's trajectory columns and their Arrow types (SUMO's FCD output's 32-bit
floats): ``t_s`` SUMO's time when the state is read, ``is_ego`` an equipped car, ``lane``
and ``pos_m`` its lane and position on it."""

EGO_COLUMNS: tuple[str, ...] = (
    "t_s",
    "gap_m",
    "sensed_gap_m",
    "leader_speed_mps",
    "speed_mps",
    "v_cmd_mps",
    "accelerator_target",
    "brake_target",
    "accelerator",
    "brake",
    "accelerator_force_n",
    "brake_pedal_force_n",
    "accelerator_stiffness_n_per_rad",
    "driver_brake",
    "drive_force_n",
    "brake_force_n",
    "accel_mps2",
    "applied_speed_mps",
    "failure",
)


def ring_gaps(
    ring_m: np.ndarray, lengths_m: np.ndarray, loop_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bumper-to-bumper gap to, and index of, each car's leader on a single-lane ring.

    The leader is the car whose front bumper is the nearest ahead; the gap is that
    distance minus the leader's length, so overlapping cars (a collision) give a gap
    of at most zero. ``ring_m`` has shape ``(..., n)``; both outputs have its shape.

    For a ``(steps, n)`` table the leader is the next car in the sorted order of each
    step (``n log n``); steps where two cars stand at exactly the same place are solved
    by comparing every pair, as for any other shape.
    """
    r = np.asarray(ring_m, dtype=float)
    n = r.shape[-1]
    if r.ndim != 2 or n < 2:
        return _ring_gaps_pairwise(r, lengths_m, loop_m)
    order = np.argsort(r, axis=1, kind="stable")
    ahead_sorted = np.roll(order, -1, axis=1)
    leader = np.empty_like(order)
    np.put_along_axis(leader, order, ahead_sorted, axis=1)
    dist = (np.take_along_axis(r, leader, axis=1) - r) % loop_m
    tied = (np.diff(np.take_along_axis(r, order, axis=1), axis=1) == 0).any(axis=1)
    if tied.any():
        g, lead = _ring_gaps_pairwise(r[tied], lengths_m, loop_m)
        dist[tied], leader[tied] = g + lengths_m[lead], lead
    return dist - lengths_m[leader], leader


def _ring_gaps_pairwise(
    ring_m: np.ndarray, lengths_m: np.ndarray, loop_m: float
) -> tuple[np.ndarray, np.ndarray]:
    ahead = (ring_m[..., None, :] - ring_m[..., :, None]) % loop_m
    n = ring_m.shape[-1]
    ahead[..., np.arange(n), np.arange(n)] = np.inf
    leader = ahead.argmin(axis=-1)
    dist = np.take_along_axis(ahead, leader[..., None], axis=-1)[..., 0]
    return dist - lengths_m[leader], leader
