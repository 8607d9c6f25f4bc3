"""The ring session: the paper's single-lane ring on the session engine.

:func:`run_session` builds the ring and its routes, seats the ego's chain (a synthetic
participant, a pedal trace or a live pedal; :func:`make_ego`), and runs the engine's
:func:`hsc_cosim.engine.step_loop` with the ring's sensor, :class:`RingRoad`, which also
records every car from its own readings (no FCD output). Whatever ends the session, what
was recorded is written and ``run.json`` says how it ended.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hsc_cosim.metrics.trajectory import EGO_COLUMNS, RING_TRAJECTORY, ring_gaps
from hsc_cosim.models.chain import Chain, SingleCar, advance
from hsc_cosim.models.driver import participant
from hsc_cosim.models.kernels import ahead_of_time, entry_point, njit
from hsc_cosim.models.pedal_sources import PedalInput
from hsc_cosim.scenario.conditions import CONDITIONS, ring_stream
from hsc_cosim.scenario.schema import Scenario
from hsc_cosim.session.engine import (
    FailurePlan,
    Fleet,
    LoopState,
    Road,
    SessionHooks,
    step_loop,
)
from hsc_cosim.session.naming import default_out_dir
from hsc_cosim.session.record import RunRecord, RunResult, network_entry
from hsc_cosim.storage.atomic import FORMATS, TableStream, arrow_table, write_table
from hsc_cosim.storage.rundir import RUN_TREE, claimed
from hsc_cosim.sumo.bridge import SPEED_MODE_EXACT, SumoBridge, SumoError, sumo_path
from hsc_cosim.sumo.routes import EGO_ID, Placement, write_routes
from hsc_cosim.sumo_net.ring import RingNetwork, build_ring, ring_pose

if TYPE_CHECKING:  # pyarrow is imported after the loop (start-up stays short)
    import pyarrow as pa

EGO_TYPE = "t_ego"  # the ego's vType in the ring's routes (hsc_cosim.sumo.routes)


EGO_ROW = np.dtype([(c, "f8") for c in EGO_COLUMNS])
"""One row of the ego table as the session records it (``failure`` as 0.0 or 1.0)."""


def sumo_seed(scn: Scenario) -> int:
    """SUMO's ``--seed`` (per-step noise of models that have it, e.g. EIDM's errors).

    Like the cars' draws (each car's desired speed and acceleration, from the generator
    seeded by ``(seed, participant)``), it comes from the seed and the participant: every
    participant meets other traffic, the same in each of their conditions (a paired
    design), and one scenario, seed and participant give identical files.
    """
    return int(np.random.SeedSequence([scn.seed, scn.participant]).generate_state(1)[0] >> 1)


def session_rng(scn: Scenario, condition: str) -> np.random.Generator:
    """Within-session randomness of the driver: fixed by population seed, participant,
    scenario seed and condition, so a session is reproducible and conditions differ."""
    key = [scn.population.seed, scn.participant, scn.seed, ring_stream(condition)]
    return np.random.default_rng(key)


def make_ego(
    scn: Scenario,
    condition: str,
    pedal_input: PedalInput | None = None,
    on_substep: Callable[[SingleCar, float, float], None] | None = None,
) -> SingleCar:
    """The ego of a condition: a chain of one slot, the scenario's participant driving.

    ``manual`` and ``haptic``: the participant's foot on a passive or haptic pedal
    (``manual`` runs no controller); ``automated``: the automation, supervised by the
    participant. A ``pedal_input`` replaces the participant's foot (trace, live pedal).
    """
    cond = CONDITIONS[condition]
    if not cond.participant:
        raise ValueError(f"condition {condition!r} has no co-simulated pedals")
    chain = Chain(scn, 1)
    haptic, controller = cond.haptic, cond.controller
    if pedal_input is not None:
        chain.activate(
            0, "external", haptic=haptic, controller=controller, rng=session_rng(scn, condition)
        )  # a noisy sensor's errors
    else:
        kind = "supervised" if cond.automated else "driver"
        params = participant(scn.population, scn.participant)
        chain.activate(
            0,
            kind,
            haptic=haptic,
            controller=controller,
            params=params,
            rng=session_rng(scn, condition),
            speed_limit_mps=scn.network.speed_limit_mps,
        )
    return SingleCar(chain, pedal_input, on_substep)


def session_rows(scn: Scenario, failure_s: float | None) -> int:
    """Rows a session can record: its steps, or up to ``max_after_s`` after the failure."""
    n_rows = scn.n_steps
    if failure_s is not None:
        n_rows = max(n_rows, round((failure_s + scn.failure.max_after_s) / scn.step_length_s) + 1)
    return n_rows


def pedal_source_name(condition: str, pedal_input: PedalInput | None) -> str | None:
    if not CONDITIONS[condition].participant:
        return None
    if pedal_input is not None:
        return getattr(pedal_input, "name", type(pedal_input).__name__)
    return "SupervisedAutomation" if CONDITIONS[condition].automated else "SyntheticDriver"


DRIVERS = ("sumo", "synthetic", "live", "trace", "constant")
"""Who drove a run (``run.json`` ``driver``): SUMO's car-following model (``idm``), the
synthetic participant, a person on a live pedal, a recorded pedal trace, fixed pedals."""


def driver_kind(condition: str, pedal_input: PedalInput | None) -> str:
    """Who drives the ego (:data:`DRIVERS`); a supervised input is its inner one's."""
    if not CONDITIONS[condition].participant:
        return "sumo"
    if pedal_input is None:
        return "synthetic"
    return getattr(pedal_input, "kind", "constant")


def run_session(
    scn: Scenario,
    condition: str | None = None,
    out_dir: Path | None = None,
    fmt: str = "parquet",
    pedal_input: PedalInput | None = None,
    hooks: SessionHooks | None = None,
    force: bool = False,
    overrides: Sequence[str] = (),
) -> RunResult:
    """Run one session and write ``trajectories``, ``ego``, ``metrics.json``, ``run.json``.

    Parameters
    ----------
    scn : Scenario
        The validated scenario.
    condition : str, optional
        ``idm`` (the ego is one more SUMO car), ``manual``, ``haptic`` or ``automated``;
        default the scenario's.
    out_dir : Path, optional
        Run directory; default :func:`default_out_dir`. An existing non-empty one is
        refused unless ``force`` (then every file of the earlier run is replaced).
    fmt : {"parquet", "csv"}
        Table format.
    pedal_input : PedalInput, optional
        Replaces the participant's foot (a trace, a live pedal; the loop is unchanged).
    hooks : SessionHooks, optional
        Live sessions: per-sub-step callback, stop request (the run then ends with
        everything so far written and ``run.json`` marked interrupted), sumo-gui.
    force : bool
        Replace an earlier run in ``out_dir``.
    overrides : sequence of str
        The command line's ``KEY=VALUE`` settings, recorded in ``run.json``.

    Raises
    ------
    SessionError
        The session ended by an error; everything recorded until then is written and
        ``run.json`` says ``ended_by: error`` with the reason. A ``KeyboardInterrupt``
        is re-raised after the same (``ended_by: interrupted``).
    """
    hooks = hooks or SessionHooks()
    condition = condition or scn.condition
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, not {fmt!r}")
    out = Path(out_dir) if out_dir is not None else default_out_dir(scn, condition)
    sumo_path(out)
    with claimed(out, RUN_TREE, force, "run"):
        return _run(scn, condition, out, fmt, pedal_input, hooks, tuple(overrides))


def _run(
    scn: Scenario,
    condition: str,
    out: Path,
    fmt: str,
    pedal_input: PedalInput | None,
    hooks: SessionHooks,
    overrides: tuple[str, ...],
) -> RunResult:
    sumo_dir = out / "sumo"
    sumo_dir.mkdir()
    sumo_ego = not CONDITIONS[condition].participant
    failure_s = scn.failure.time_s if scn.failure_in(condition) else None
    record = RunRecord(
        out,
        scn,
        overrides,
        condition=condition,
        seed=scn.seed,
        sumo_seed=sumo_seed(scn),  # given to SumoBridge
        participant=None if sumo_ego or pedal_input is not None else scn.participant,
        population_seed=None if sumo_ego else scn.population.seed,
        pedal_source=pedal_source_name(condition, pedal_input),
        driver=driver_kind(condition, pedal_input),
        failure_time_s=failure_s,
        format=fmt,
        step_length_s=scn.step_length_s,
        substep_s=scn.substep_s,
        ego_id=EGO_ID,
    )
    state = LoopState()
    road: RingRoad | None = None
    car = None
    with record.running():
        ring, placement = _build(scn, sumo_dir, out, record.info, sumo_ego)
        fleet = None
        if not sumo_ego:
            car = make_ego(scn, condition, pedal_input, hooks.on_substep)
            fleet = Fleet(car.chain, car)
        bridge = SumoBridge(
            ring.net_file,
            sumo_dir / "ring.rou.xml",
            scn.step_length_s,
            record.info["sumo_seed"],
            sumo_dir / "sumo.log",
            None,
            equipped_type="" if sumo_ego else EGO_TYPE,
            speed_mode=SPEED_MODE_EXACT,
            gui=hooks.gui,
        )
        try:
            road = RingRoad(
                scn, ring, placement.veh_ids, bridge, fleet, session_rows(scn, failure_s)
            )
            record.info["kernel"] = road.kernel
            _drive(scn, road, bridge, fleet, state, failure_s, pedal_input, hooks)
        finally:
            record.closing(bridge)
    with record.ending():
        if road is not None and state.rows:
            rows, chunk = state.rows, scn.output.chunk_steps
            record.write(
                lambda: road.write_trajectories(out / "trajectories", fmt, rows, chunk).name,
                lambda: write_table(road.ego_table(rows), out / "ego", fmt).name,
            )
        if record.files and (sumo_dir / "sumo.log").exists():
            record.files.append("sumo/sumo.log")  # SUMO's warnings, hashed like the rest
        if record.files and "network" in record.info:
            record.files.append(record.info["network"])  # what a replay plays on, verified
        live = {"live": hooks.info(car)} if hooks.info is not None and car is not None else {}
        from hsc_cosim.metrics.ring import compute_metrics

        return record.finish(
            state.ended_by if road is not None else "error",
            compute_metrics,
            steps=state.rows,
            end_time_s=state.end_time_s,
            ego_contacts=state.contacts,
            **live,
        )


def _build(
    scn: Scenario, sumo_dir: Path, out: Path, info: dict, sumo_ego: bool
) -> tuple[RingNetwork, Placement]:
    """The ring's network and routes in ``sumo_dir`` (``info`` gets the ring's length, the
    network and the cars)."""
    net = scn.network
    ring = build_ring(
        sumo_dir, net.radius_m, net.lanes, net.speed_limit_mps, net.lane_width_m, net.arc_points
    )
    info["ring_length_m"] = ring.length_m
    info["network"] = network_entry(out, ring.net_file)
    rng = np.random.default_rng([scn.seed, scn.participant])  # the cars: see sumo_seed
    placement = write_routes(scn, ring, sumo_dir / "ring.rou.xml", rng, ego_is_sumo=sumo_ego)
    info["vehicles"] = list(placement.veh_ids)
    return ring, placement


def _drive(
    scn: Scenario,
    road: RingRoad,
    bridge: SumoBridge,
    fleet: Fleet | None,
    state: LoopState,
    failure_s: float | None,
    pedal_input: PedalInput | None,
    hooks: SessionHooks,
) -> None:
    """The ring's step loop: its failure plan, its live hooks, its end."""
    if hooks.attach is not None:
        hooks.attach(road)
    if hooks.gui:
        bridge.track(EGO_ID)
    plan = None
    if failure_s is not None:
        fc = scn.failure
        plan = FailurePlan(
            failure_s,
            fc.observe_s,
            fc.end_after_reaction_s,
            fc.max_after_s,
            scn.metrics.brake_threshold_frac,
        )
    step_loop(
        bridge,
        road,
        fleet,
        road.n_rows,
        state,
        plan,
        hooks.stop,
        getattr(pedal_input, "end_s", None),
        scn.collision_action == "stop",
        hooks.progress,
    )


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
    (:func:`sense_ring`), advance the chain's slot 0 through its ``n_sub`` sub-steps
    (:func:`hsc_cosim.models.chain.advance`) and record the row (:func:`record_ring`).

    Returns the gap, the leader's index, whether the chain's noise needs a refill, and
    whether the ego is in contact: then the chain has not run (the engine decides).
    """
    gap, j = sense_ring(
        k, t_s, dist_m, speed_mps, accel_mps2, step_s, ring0_m, dist0_m, lengths_m, loop_m, ego
    )
    if gap <= 0.0:
        return gap, j, False, True
    gap_m[0], lead_mps[0], failed_a[0] = gap, speed_mps[k, j], failed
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


def sample_ring_args() -> list[tuple[object, tuple]]:
    """Arguments of the default ring's kernels (:func:`ring_step`, :func:`sense_ring`),
    from which :func:`hsc_cosim.aot.build` compiles them ahead of time."""
    n, rows = 3, 2
    ego = np.full(rows, np.nan, dtype=EGO_ROW)
    sensor = (
        np.zeros((rows, n)),
        np.ones((rows, n)),
        np.zeros((rows, n)),
        0.1,
        np.array([0.0, 10.0, 20.0]),
        np.zeros(n),
        np.full(n, 4.0),
        30.0,
        ego,
    )
    chain = chain_args(make_ego(Scenario(), "haptic"))
    return [(sense_ring, (1, 0.1, *sensor)), (ring_step, (1, 0.1, False, *sensor, *chain))]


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
    the chain's sub-steps, the row) is one compiled call (:func:`ring_step`); a pedal
    input (trace, live pedal) is read in Python every sub-step (:meth:`Road.command`).
    """

    def __init__(
        self,
        scn: Scenario,
        ring: RingNetwork,
        veh_ids: Sequence[str],
        bridge: SumoBridge,
        fleet: Fleet | None,
        n_rows: int,
    ) -> None:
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
        self._compiled = car is not None and car.pedal_input is None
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
        if self._compiled:
            self._chain = chain_args(car)
            self._ring_step = (
                ahead_of_time(ring_step, 0, 0.0, False, *self._sensor, *self._chain) or ring_step
            )
        self.kernel = "numba" if self._sense_ring is sense_ring else "ahead of time"
        if fleet is not None:
            fleet.add(EGO_ID, 0)
            bridge.take_control(EGO_ID)

    def _read(self, k: int, t: float) -> tuple:
        """Read row ``k``: every car's odometer and speed (accelerations: :func:`sense_ring`);
        return the sensor kernel's arguments after ``k, t_s``."""
        self.bridge.read_cars(self.ids, self.dist_m[k], self.speed_m[k])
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

    def step(self, k: int, t: float, fleet: Fleet | None, failed: bool):
        """Row ``k`` of a synthetic ego in one compiled call (:func:`ring_step`); else
        :meth:`Road.step`."""
        if not self._compiled:
            return super().step(k, t, fleet, failed)
        car, ch = fleet.car, fleet.chain
        args = (k, t, failed, *self._read(k, t), *self._chain)
        gap, self.j, refill, contact = self._ring_step(*args)
        if self._ring_step is ring_step:
            self._ring_step = entry_point(ring_step, *args)
        self._gap[0] = gap
        if contact:  # the engine notes the contact, then asks for the command (or stops)
            fleet.gap_m[0], fleet.leader_speed_mps[0] = gap, self.speed_m[k, self.j]
            return (EGO_ID,), self._gap, None
        if refill:
            ch._refill(ch.substeps)
        car.failed = failed
        fleet.speed_mps[0] = ch.slots[0]["speed_mps"]
        return (EGO_ID,), self._gap, fleet.speed_mps[:1]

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
