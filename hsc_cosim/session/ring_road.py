"""The ring road of a session: the compiled step that senses, drives and records the
ego each SUMO step, and :class:`RingRoad`, the session engine's road for the ring.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hsc_cosim.metrics.trajectory import EGO_COLUMNS, RING_TRAJECTORY, ring_gaps
from hsc_cosim.models.chain import SingleCar, advance
from hsc_cosim.models.kernels import ahead_of_time, entry_point, njit
from hsc_cosim.scenario.schema import RingScenario
from hsc_cosim.session.engine import Fleet, Road
from hsc_cosim.storage.atomic import TableStream, arrow_table
from hsc_cosim.sumo.bridge import SumoBridge
from hsc_cosim.sumo.launch import SumoError
from hsc_cosim.sumo.routes import EGO_ID
from hsc_cosim.sumo_net.ring import RingNetwork, ring_pose

if TYPE_CHECKING:  # pyarrow is imported after the loop (start-up stays short)
    import pyarrow as pa

EGO_ROW = np.dtype([(c, "f8") for c in EGO_COLUMNS])
"""One row of the ego table as the session records it (``failure`` as 0.0 or 1.0)."""


@njit(cache=True)
def sense_ring(
    k, t_s, dist_m, speed_mps, accel_mps2, step_s, ring0_m, dist0_m, lengths_m, loop_m, ego
) -> tuple[float, int]:
    """The ego's (car 0's) gap to and index of its leader at row ``k``, recorded in ``ego``.

    A car's ring coordinate is its initial one plus its odometer since, modulo the loop;
    the leader is the car whose front bumper is the nearest ahead and the gap that
    distance minus the leader's length (at most zero in contact), as
    :func:`hsc_cosim.metrics.trajectory.ring_gaps` gives for every car. Row ``k`` (from 1) of
    every car's acceleration is SUMO's: its speed change over the step ``step_s``
    (SUMO's Euler update, ``SPEED2ACCEL``; equal to ``getAcceleration`` to the bit).
    """
    d, v = dist_m[k], speed_mps[k]
    if k > 0:
        accel_mps2[k] = (v - speed_mps[k - 1]) / step_s
    r0 = (ring0_m[0] + d[0] - dist0_m[0]) % loop_m
    best, j = np.inf, 0
    for i in range(1, d.shape[0]):
        ahead = ((ring0_m[i] + d[i] - dist0_m[i]) % loop_m - r0) % loop_m
        if ahead < best:
            best, j = ahead, i
    gap = best - lengths_m[j]
    e = ego[k]
    e.t_s, e.gap_m, e.leader_speed_mps = t_s, gap, v[j]
    e.speed_mps, e.accel_mps2 = v[0], accel_mps2[k, 0]
    return gap, j


@njit(cache=True)
def observe_ring(
    k,
    t_s,
    dist_m,
    speed_mps,
    accel_mps2,
    step_s,
    ring0_m,
    dist0_m,
    lengths_m,
    loop_m,
    ego,
    still_mps,
    out,
) -> int:
    """:func:`sense_ring` of row ``k`` and the spread of the cars' speeds in one call:
    ``out`` gets the ego's gap, its speed and its leader's, the standard deviation of
    every car's speed (population) and how many cars are slower than ``still_mps``.
    Returns the leader's index. An environment's observation and reward terms."""
    gap, j = sense_ring(
        k, t_s, dist_m, speed_mps, accel_mps2, step_s, ring0_m, dist0_m, lengths_m, loop_m, ego
    )
    v = speed_mps[k]
    n = v.shape[0]
    mean = 0.0
    for i in range(n):
        mean += v[i]
    mean /= n
    sq, standing = 0.0, 0
    for i in range(n):
        sq += (v[i] - mean) ** 2
        if v[i] < still_mps:
            standing += 1
    out[0], out[1], out[2] = gap, v[0], v[j]
    out[3], out[4] = math.sqrt(sq / n), standing
    return j


@njit(cache=True)
def record_ring(k, slots, applied_speed_mps, failed, ego) -> None:
    """The ego table's row ``k``: the chain's signals (slot 0) and the applied speed."""
    s, e = slots[0], ego[k]
    e.sensed_gap_m, e.v_cmd_mps = s.sensed_gap_m, s.v_cmd_mps
    e.accelerator_target, e.brake_target = s.accelerator_target, s.brake_target
    e.accelerator, e.brake = s.accelerator, s.brake
    e.accelerator_force_n, e.brake_pedal_force_n = s.accelerator_force_n, s.brake_pedal_force_n
    e.drive_force_n, e.brake_force_n = s.drive_force_n, s.brake_force_n
    e.accel_mps2 = s.accel_mps2
    e.accelerator_stiffness_n_per_rad, e.driver_brake = (
        s.accelerator_stiffness_n_per_rad,
        s.driver_brake,
    )
    e.applied_speed_mps = applied_speed_mps
    e.failure = 1.0 if failed else 0.0


@njit(cache=True)
def drive_ring(
    k,
    t_s,
    failed,
    ego,
    slots,
    delay,
    noise,
    used,
    blocks,
    gap_m,
    lead_mps,
    failed_a,
    u_mps,
    ext,
    n_sub,
    car,
    c,
) -> bool:
    """Advance the chain's slot 0 through its ``n_sub`` sub-steps from the sensed
    ``gap_m``, ``lead_mps`` and ``failed_a`` (:func:`hsc_cosim.models.chain.advance`) and
    record row ``k`` (:func:`record_ring`); whether the chain's noise needs a refill."""
    refill = advance(
        slots,
        delay,
        noise,
        used,
        blocks,
        gap_m,
        lead_mps,
        failed_a,
        u_mps,
        ext,
        t_s,
        n_sub,
        n_sub,
        car,
        c,
        True,
    )
    record_ring(k, slots, slots[0].speed_mps, failed, ego)
    return refill


@njit(cache=True)
def ring_step(
    k,
    t_s,
    failed,
    dist_m,
    speed_mps,
    accel_mps2,
    step_s,
    ring0_m,
    dist0_m,
    lengths_m,
    loop_m,
    ego,
    slots,
    delay,
    noise,
    used,
    blocks,
    gap_m,
    lead_mps,
    failed_a,
    u_mps,
    ext,
    n_sub,
    car,
    c,
) -> tuple[float, int, bool, bool]:
    """One SUMO step of the ring's synthetic ego in one call: sense row ``k``
    (:func:`sense_ring`), then :func:`drive_ring`.

    Returns the gap, the leader's index, whether the chain's noise needs a refill, and
    whether the ego is in contact: then the chain has not run (the engine decides).
    """
    gap, j = sense_ring(
        k, t_s, dist_m, speed_mps, accel_mps2, step_s, ring0_m, dist0_m, lengths_m, loop_m, ego
    )
    if gap <= 0.0:
        return gap, j, False, True
    gap_m[0], lead_mps[0], failed_a[0] = gap, speed_mps[k, j], failed
    refill = drive_ring(
        k,
        t_s,
        failed,
        ego,
        slots,
        delay,
        noise,
        used,
        blocks,
        gap_m,
        lead_mps,
        failed_a,
        u_mps,
        ext,
        n_sub,
        car,
        c,
    )
    return gap, j, refill, False


def chain_args(car: SingleCar) -> tuple:
    """The ego's chain as :func:`ring_step` takes it, after the sensor's arguments."""
    ch = car.chain
    return (
        ch.slots,
        ch.delay,
        ch.noise,
        ch.used,
        ch.blocks,
        car._gap,
        car._lead,
        car._failed,
        ch._u,
        ch.ext,
        ch.substeps,
        ch.car,
        ch.c,
    )


class RingRoad(Road):
    """The single-lane ring: the sensor of its ego and its own trajectory columns.

    Every step every car's odometer, speed and acceleration are read (SumoBridge.read_cars)
    into preallocated rows and kept (float64: the distance grows to kilometres and is
    checked to the bit against the applied speeds); the ring coordinate of a car is its
    initial one plus that distance, modulo the loop, and the ego's leader is the car whose
    front bumper is the nearest ahead (:func:`sense_ring`): geometry, exact even when the
    ego drives into its leader. The trajectories are these rows (:meth:`write_trajectories`),
    positions from the ring's lane geometry (:meth:`RingNetwork.xy`): SUMO's FCD output,
    which would cost SUMO half its step, is not needed. A synthetic ego's step (sensing,
    the chain's sub-steps, the row) is one compiled call (:func:`ring_step`), two around a
    plugin law asked once per step; with a plugin asked every sub-step or a pedal input
    (trace, live pedal) the chain runs in Python sub-step by sub-step (:meth:`Road.command`).
    """

    def __init__(
        self,
        scn: RingScenario,
        ring: RingNetwork,
        veh_ids: Sequence[str],
        bridge: SumoBridge,
        fleet: Fleet | None,
        n_rows: int,
        every_odometer: bool = True,
    ) -> None:
        self.every_odometer = every_odometer
        self.ids = tuple(veh_ids)
        self.n_veh = len(self.ids)
        self.n_rows = n_rows
        self.loop_m = ring.length_m
        self.bridge = bridge
        self.dt_s = scn.step_length_s
        self.sumo_step_s = round(scn.step_length_s * 1000) / 1000  # SUMO's TS (ms resolution)
        bridge.step()  # inserts every car (all depart at t = 0)
        missing = [v for v in self.ids if v not in bridge.running()]
        if missing:
            raise SumoError(f"SUMO could not insert {len(missing)} cars, e.g. {missing[0]}")
        roads, pos, self.lengths_m = bridge.road_positions(self.ids)
        self.ring = ring
        self.ring0_m = np.array([ring.road_offsets_m[r] for r in roads]) + pos
        self.dist_m = np.full((n_rows, self.n_veh), np.nan)
        self.speed_m = np.full((n_rows, self.n_veh), np.nan)
        self.accel_m = np.full((n_rows, self.n_veh), np.nan)
        bridge.read_cars(self.ids, self.dist_m[0], self.speed_m[0], self.accel_m[0])
        self.dist0_m = self.dist_m[0].copy()
        self.ego = np.full(n_rows, np.nan, dtype=EGO_ROW)
        self.ego["failure"] = 0.0
        self.k, self.t_s, self.j = 0, 0.0, 0  # the row sensed last, its time, the leader
        self._gap = np.zeros(1)  # the watched car's gap, returned every step (no allocation)
        car = fleet.car if fleet is not None else None
        # compiled unless a pedal input or a user's law acts between the sub-steps
        self._compiled = car is not None and car.pedal_input is None and not car.chain.python_laws
        self._sensor = (
            self.dist_m,
            self.speed_m,
            self.accel_m,
            self.sumo_step_s,
            self.ring0_m,
            self.dist0_m,
            self.lengths_m,
            self.loop_m,
            self.ego,
        )
        self._sense_ring = ahead_of_time(sense_ring, 0, 0.0, *self._sensor) or sense_ring
        self._ring_step = ring_step  # compiled ahead of time, or numba's entry point
        self._drive_ring = drive_ring
        self._observe_ring = (
            ahead_of_time(observe_ring, 0, 0.0, *self._sensor, 0.0, np.zeros(5)) or observe_ring
        )
        if self._compiled:
            self._chain = chain_args(car)
            self._step_args = (*self._sensor, *self._chain)
            self._ring_step = (
                ahead_of_time(ring_step, 0, 0.0, False, *self._sensor, *self._chain) or ring_step
            )
            self._drive_ring = (
                ahead_of_time(drive_ring, 0, 0.0, False, self.ego, *self._chain) or drive_ring
            )
        self.kernel = "numba" if self._sense_ring is sense_ring else "ahead of time"
        if fleet is not None:
            fleet.add(EGO_ID, 0)
            bridge.take_control(EGO_ID)
            # the ego's slot (a view) and its speed's entry in the fleet's commands
            self._ego_slot, self._speed_out = fleet.chain.slots[0], fleet.speed_mps[:1]
            self._car = fleet.car

    def _read(self, k: int, t: float) -> tuple:
        """Read row ``k``: every car's odometer and speed (accelerations: :func:`sense_ring`);
        return the sensor kernel's arguments after ``k, t_s``. A row is read once: SUMO's
        state does not change before it steps (an environment senses the row for its
        observation, then steps the chain on it). Without ``every_odometer`` (nothing
        recorded) a row after the first holds the odometers of the ego and of its leader
        only, NaN elsewhere: on the single lane no car comes between them (no lane
        changes, no teleports, no insertions after the start), so :func:`sense_ring` finds
        the same leader and gap; the ego that drives through its leader touches it first."""
        if k != self.sensed_k:
            if self.every_odometer or k == 0:
                self.bridge.read_cars(self.ids, self.dist_m[k], self.speed_m[k])
            else:
                self.bridge.read_cars(self.ids, self.dist_m[k], self.speed_m[k], None, (0, self.j))
            self.k = self.sensed_k = k
            self.t_s = t
        return self._sensor

    def sense(self, k: int, t: float, fleet: Fleet | None) -> tuple[Sequence[str], np.ndarray]:
        """Read row ``k``; fill the ego's gap and leader speed; return the watched cars
        (the ego) and their gaps."""
        gap, self.j = self._sense_ring(k, t, *self._read(k, t))
        if fleet is not None:
            fleet.gap_m[0], fleet.leader_speed_mps[0] = gap, self.speed_m[k, self.j]
        self._gap[0] = gap
        return (EGO_ID,), self._gap

    def observe(self, k: int, t: float, fleet: Fleet | None, still_mps: float, out: np.ndarray):
        """:meth:`sense` row ``k`` with the spread of the cars' speeds in ``out``
        (:func:`observe_ring`): an environment's observation and reward terms."""
        self.j = self._observe_ring(k, t, *self._read(k, t), still_mps, out)
        if self._observe_ring is observe_ring:
            self._observe_ring = entry_point(observe_ring, k, t, *self._sensor, still_mps, out)
        if fleet is not None and not self._compiled:  # the compiled step senses itself
            fleet.gap_m[0], fleet.leader_speed_mps[0] = out[0], out[2]
        self._gap[0] = out[0]

    def _chain_step(self, k: int, t: float, failed: bool) -> tuple[float, bool, bool]:
        """The ego's compiled step from row ``k`` (:func:`ring_step`, then its entry point):
        the gap, whether the chain's noise needs a refill, and a contact."""
        step = self._ring_step
        gap, self.j, refill, contact = step(k, t, failed, *self._step_args)
        if step is ring_step:
            self._ring_step = entry_point(ring_step, k, t, failed, *self._step_args)
        return gap, refill, contact

    def step(self, k: int, t: float, fleet: Fleet | None, failed: bool):
        """Row ``k`` of a synthetic ego in one compiled call (:func:`ring_step`), or two
        around a plugin law asked once per step (:func:`sense_ring`, the law,
        :func:`drive_ring`); else :meth:`Road.step`."""
        if not self._compiled:
            return super().step(k, t, fleet, failed)
        car, ch = fleet.car, fleet.chain
        if ch.law is None:
            self._read(k, t)
            gap, refill, contact = self._chain_step(k, t, failed)
        else:
            gap, self.j = self._sense_ring(k, t, *self._read(k, t))
            contact = gap <= 0.0
            if not contact:
                car._gap[0], car._lead[0], car._failed[0] = gap, self.speed_m[k, self.j], failed
                ch._ask_law(t, car._gap, car._lead, car._failed, ch._u)
                args = (k, t, failed, self.ego, *self._chain)
                refill = self._drive_ring(*args)
                if self._drive_ring is drive_ring:
                    self._drive_ring = entry_point(drive_ring, *args)
        self._gap[0] = gap
        if contact:  # the engine notes the contact, then asks for the command (or stops)
            fleet.gap_m[0], fleet.leader_speed_mps[0] = gap, self.speed_m[k, self.j]
            return (EGO_ID,), self._gap, None
        if refill:
            ch._refill(ch.substeps)
        car.failed = failed
        out = self._speed_out
        out[0] = self._ego_slot["speed_mps"]
        return (EGO_ID,), self._gap, out

    def advance_observed(self, k: int, t: float, still_mps: float, out: np.ndarray) -> float:
        """An environment's SUMO step from row ``k`` (sensed, the ego not in contact):
        the ego's compiled step (:func:`ring_step`, no failure), its speed set, SUMO's
        step (counted only when every odometer is recorded), row ``k + 1`` read and
        observed into ``out`` (:meth:`observe`); returns SUMO's time of row ``k + 1``.
        What :meth:`step`, the session engine and :meth:`observe` do, in one call."""
        if not self._compiled:
            raise RuntimeError("advance_observed: the ego's chain is not compiled")
        _, refill, _ = self._chain_step(k, t, False)
        if refill:
            ch = self._car.chain
            ch._refill(ch.substeps)
        v = float(self._ego_slot["speed_mps"])
        if not math.isfinite(v):
            raise FloatingPointError(f"t = {t:.1f} s: the chain gave a non-finite speed")
        self._speed_out[0] = v
        bridge = self.bridge
        bridge.set_speeds((EGO_ID,), (v,))
        bridge.step(self.every_odometer)
        t = bridge.time_s()
        self.observe(k + 1, t, None, still_mps, out)
        return t

    def leader_id(self, vid: str) -> str:
        return self.ids[self.j]

    def poses(self, t_s: float, ego_speed_mps: float) -> tuple[list[str], np.ndarray]:
        """Every car's pose at ``t_s``, the ego first, then the others nearest first.

        From the last sensed step, each car moved on at the speed read then (the ego at
        ``ego_speed_mps``, the chain's). Rows ``x, y, yaw, speed, length``: the
        front bumper's position (SUMO's) and :func:`hsc_cosim.sumo_net.ring.ring_pose`'s yaw.
        """
        k = self.k
        d = self.dist_m[k]
        speed = self.speed_m[k].copy()
        speed[0] = ego_speed_mps
        ring = (self.ring0_m + d - self.dist0_m + speed * max(t_s - self.t_s, 0.0)) % self.loop_m
        ahead = (ring - ring[0]) % self.loop_m
        order = np.argsort(np.minimum(ahead, self.loop_m - ahead), kind="stable")
        x, y, yaw = ring_pose(ring[order], self.loop_m / (2.0 * np.pi))
        rows = np.column_stack([x, y, yaw, speed[order], self.lengths_m[order]])
        return [self.ids[i] for i in order], rows

    def record(self, k: int, fleet: Fleet, speeds: np.ndarray, failed: bool) -> None:
        """The ego table's row ``k``: the chain's signals and the applied speed."""
        record_ring(k, fleet.chain.slots, float(speeds[0]), failed, self.ego)

    def traffic(self, fleet, departed, depart_speeds, arrived) -> None:
        """Nobody enters or leaves the ring."""

    def ego_table(self, rows: int) -> pa.Table:
        """The ego table's first ``rows`` rows (:data:`EGO_COLUMNS`; ``failure`` bool)."""
        e = self.ego[:rows]
        return arrow_table({c: e[c] != 0.0 if c == "failure" else e[c] for c in EGO_COLUMNS})

    def write_trajectories(self, stem: Path, fmt: str, rows: int, chunk_steps: int) -> Path:
        """Write the first ``rows`` rows as ``stem.fmt``, ``chunk_steps`` steps a chunk
        (a Parquet row group or a CSV append: memory stays flat however long the run).

        Columns: :data:`~hsc_cosim.metrics.trajectory.RING_TRAJECTORY`; rows by step, the
        cars in placement order. Built in Arrow, column by column.
        """
        n = self.n_veh
        index = np.int8 if n < 128 else np.int16  # as pandas' categorical codes

        def cars(i: np.ndarray) -> tuple[np.ndarray, Sequence[str]]:
            return i.ravel().astype(index), self.ids

        stream = TableStream(stem, fmt)
        try:
            chunk = chunk_steps or rows
            for k0 in range(0, rows, chunk):
                k1 = min(rows, k0 + chunk)
                m = k1 - k0
                dist = self.dist_m[k0:k1]
                ring = (self.ring0_m + dist - self.dist0_m) % self.loop_m
                gap, leader = ring_gaps(ring, self.lengths_m, self.loop_m)
                x, y = self.ring.xy(ring)
                columns = {
                    "t_s": np.repeat(self.ego["t_s"][k0:k1], n),
                    "veh_id": cars(np.tile(np.arange(n), m)),
                    "is_ego": np.tile(np.arange(n) == 0, m),
                    "s_m": (dist - self.dist0_m).ravel(),
                    "ring_m": ring.ravel(),
                    "x_m": x.ravel(),
                    "y_m": y.ravel(),
                    "speed_mps": self.speed_m[k0:k1].ravel(),
                    "accel_mps2": self.accel_m[k0:k1].ravel(),
                    "gap_m": gap.ravel(),
                    "leader_id": cars(leader),
                }
                stream.write(
                    arrow_table(
                        {
                            c: columns[c] if kind == "dictionary" else columns[c].astype(kind)
                            for c, kind in RING_TRAJECTORY.items()
                        }
                    )
                )
            return stream.close()
        finally:
            stream.abort()
