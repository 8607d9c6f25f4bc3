"""An open-road session: SUMO traffic with a share of equipped cars.

On a road the tool builds (``kind: highway``, two layouts, ``network.layout``):
``onramp``, an open road with an on-ramp fed by flows (the bottleneck case), and
``ring``, a closed multi-lane ring filled at the start (no bottleneck: waves that form
there are phantom jams). Or on a researcher's own SUMO configuration (``kind: sumocfg``,
:func:`start_sumo` stages it; :func:`equipping` draws its equipped vehicles).

A share ``penetration`` of the cars is equipped (on the on-ramp road the flows draw
from a SUMO ``vTypeDistribution``, following SUMO's seed; on the ring each placed car is
drawn from the scenario's seed): their longitudinal
control is the chain over all equipped cars at once (:class:`hsc_cosim.chain.Chain`,
one compiled kernel for every slot), automated or driven by a synthetic participant of
the population (``manual``, ``haptic``; the k-th equipped car is participant k mod
``participants``); SUMO keeps their lane changes (LC2013). A jam
trigger slows one car near ``jam_trigger.position_m`` down for a while, so that
stop-and-go waves form without control. The session runs on the engine of every
network (:func:`hsc_cosim.engine.step_loop`): SUMO writes the FCD (every car, every
second by default, every step with ``output.recording: all``) as
Parquet itself; ``trajectories.parquet`` is converted from it batch by batch, so memory
stays flat.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import math
import shutil
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import sumolib

from hsc_cosim.models.chain import Chain
from hsc_cosim.models.driver import participant
from hsc_cosim.scenario.conditions import CONDITIONS, car_stream
from hsc_cosim.scenario.kinds import KINDS
from hsc_cosim.scenario.open_road import OpenRoadScenario, SumocfgScenario
from hsc_cosim.scenario.sumo_files import SumocfgError
from hsc_cosim.scenario.sumocfg import equipped, input_digests, read_sumocfg, sumo_errors
from hsc_cosim.session.engine import FailurePlan, Fleet, LoopState, Road, step_loop
from hsc_cosim.session.record import RunRecord, RunResult, network_entry, write_signals
from hsc_cosim.session.recording import (
    EMISSION_COLUMNS,
    TRAFFIC_COLUMNS,
    convert_edge_output,
    convert_fcd,
    open_road_table,
)
from hsc_cosim.storage.atomic import numbers, string_array
from hsc_cosim.storage.rundir import LOCK_NAME, RUN_TREE, claimed
from hsc_cosim.sumo.bridge import SPEED_MODE_RIGHT_OF_WAY, SPEED_MODE_RULES, SumoBridge
from hsc_cosim.sumo.launch import SumoError, sumo_messages, sumo_path
from hsc_cosim.sumo.staging import stage

if TYPE_CHECKING:
    import pyarrow as pa
from hsc_cosim.sumo.routes import EQUIPPED, build_road, edge_output_begin_s, write_edge_output

LOOKAHEAD_M = 500.0  # the built roads' look-ahead (a stopping distance from 40 m/s and more)


OPEN_ROAD_FCD = ("x", "y", "speed", "acceleration", "lane", "pos")


FCD_TYPES = {
    "id": "string",
    "x": "float64",
    "y": "float64",
    "speed": "float32",
    "acceleration": "float32",
    "lane": "string",
    "pos": "float32",
}
"""The types of SUMO's FCD Parquet columns (``vehicle_`` + name) for these attributes."""


def run_open_road_session(
    scn: OpenRoadScenario,
    out_dir: Path,
    *,
    bare: bool = False,
    force: bool = False,
    overrides: Sequence[str] = (),
    stop: threading.Event | None = None,
    progress: Callable[[float, float], None] | None = None,
    fmt: str = "parquet",
) -> RunResult:
    """Run one open-road session into ``out_dir``; ``bare`` leaves equipped cars to SUMO;
    a set ``stop`` ends it after the current step (``interrupted``); ``progress`` as in
    :func:`hsc_cosim.session.engine.step_loop`; ``fmt``: the trajectories' format.

    Writes ``trajectories.FMT`` (every car every ``recording_period_s``, ``is_ego``
    marking equipped cars; ``run.json`` ``recording`` says what was recorded), SUMO's
    ``tripinfo.xml``, SUMO's edge-based emissions from the metrics' warm-up on
    (``emissions.csv``, HBEFA, mg), ``metrics.json``
    (:func:`hsc_cosim.metrics.open_road.open_road_metrics`) and ``run.json`` (last). An
    existing run in ``out_dir`` is refused unless ``force``. Whatever ends the session,
    what was recorded is written and ``run.json`` says how it ended; an error is then
    re-raised as :class:`hsc_cosim.session.record.SessionError`. A configuration SUMO refuses to
    load is :class:`hsc_cosim.scenario.sumocfg.SumocfgError` (SUMO's reason, one line), and nothing
    of the run is left.
    """
    out = sumo_path(Path(out_dir))
    existed = out.exists()
    try:
        with claimed(out, RUN_TREE, force, "run"):  # idm: SUMO drives the equipped cars too
            try:
                return _run_open_road(
                    scn,
                    out,
                    bare or not CONDITIONS[scn.condition].participant,
                    tuple(overrides),
                    stop,
                    progress,
                    fmt,
                )
            except SumocfgError:  # before the first step: what was staged goes
                shutil.rmtree(out / "sumo", ignore_errors=True)
                raise
    except SumocfgError:
        if not existed:
            (out / LOCK_NAME).unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                out.rmdir()
        raise


def _run_open_road(
    scn: OpenRoadScenario,
    out: Path,
    bare: bool,
    overrides: tuple[str, ...],
    stop: threading.Event | None = None,
    progress: Callable | None = None,
    fmt: str = "parquet",
) -> RunResult:
    from hsc_cosim.metrics.open_road import open_road_metrics

    sumo_dir = out / "sumo"
    sumo_dir.mkdir()
    record = RunRecord(
        out,
        scn,
        overrides,
        kind=scn.kind,
        bare=bare,
        seed=scn.seed,
        penetration=scn.penetration,
        condition=scn.condition,
        driver="synthetic",  # the equipped cars' drivers (the others are SUMO's)
    )
    info = record.info
    info["recording"] = recording_entry(scn)
    fcd = sumo_dir / "fcd.parquet"
    state = LoopState()
    road = fleet = bridge = None
    with record.running(passing=(SumocfgError,)):  # SUMO refused it: nothing ran
        bridge, net_file, main_route = start_sumo(scn, out, sumo_dir, fcd, bare, info)
        info["network"] = network_entry(out, net_file)
        try:
            road = OpenRoad(scn, net_file, main_route, bridge, info, bare)
            fleet = Fleet(
                Chain(scn, scn.max_equipped),
                sync_speed=True,
                track_limits=KINDS[scn.kind].own_network,
            )
            road.traffic(fleet, *bridge.step())  # the first step: SUMO inserts its first cars
            failure = None
            if scn.failure.enabled:  # every equipped sensor fails; the session runs on
                failure = FailurePlan(scn.failure.time_s, math.inf, 0.0, math.inf, math.inf)
                info["failure_time_s"] = scn.failure.time_s
            step_loop(bridge, road, fleet, scn.n_steps, state, failure, stop, progress=progress)
        finally:
            if fleet is not None:
                info["safety_interventions"] = fleet.safety_interventions()
                info["kernel"] = fleet.chain.kernel
            record.closing(bridge)
    with record.ending():
        if bridge is not None:
            record.write(lambda: write_signals(out, bridge, road.equipped if road else ()))
        if road is not None and fcd.exists():
            table = road.trajectories(scn.step_length_s)
            record.write(lambda: convert_fcd(fcd, out / "trajectories", fmt, table, 500_000).name)
            info["trajectory_rows"] = road.rows
            info["equipped_unrecorded"] = road.unrecorded()
        fcd.unlink(missing_ok=True)  # converted (or unusable)
        record.files += [n for n in ("tripinfo.xml", "sumo/sumo.log") if (out / n).exists()]
        if record.files and not Path(info.get("network", "/")).is_absolute():  # built here
            record.files.append(info["network"])
        for name, columns in (("emissions", EMISSION_COLUMNS), ("edges", TRAFFIC_COLUMNS)):
            record.write(functools.partial(convert_edge_output, sumo_dir, out, name, columns))
        wall = time.perf_counter() - record.wall0
        t = state.end_time_s or 0.0
        return record.finish(
            state.ended_by,
            open_road_metrics,
            end_time_s=t,
            ego_contacts=state.contacts,
            real_time_factor=t / wall if wall > 0 else None,
        )


def recording_entry(scn: OpenRoadScenario) -> dict:
    """What the trajectories hold (``run.json`` ``recording``): the scenario's
    ``output.recording``, the period of the rows and which cars (every car)."""
    return {
        "setting": scn.output.recording,
        "period_s": scn.recording_period_s,
        "vehicles": "all",
    }


def start_sumo(
    scn: OpenRoadScenario, out: Path, sumo_dir: Path, fcd: Path, bare: bool, info: dict
) -> tuple[SumoBridge, Path, tuple[str, ...]]:
    """Start SUMO for an open-road session: the highway's built road, or a researcher's
    configuration staged into ``sumo_dir`` (:func:`hsc_cosim.sumo.staging.stage`). Returns the
    bridge, the network file and the main road's edges (the jam trigger's; none on a
    configuration's network). ``info`` gets what was built, staged and added."""
    mode = None if bare else SPEED_MODE_RIGHT_OF_WAY  # bare: SUMO drives them too
    if KINDS[scn.kind].own_network and not bare:  # junction foes, which getLeader cannot see
        mode = SPEED_MODE_RULES
    warm_s = edge_output_begin_s(scn)  # SUMO's time when the metrics start
    edges = None
    if warm_s < scn.start_s + scn.duration_s:  # else no window: the metrics say so
        edges = write_edge_output(
            sumo_dir / "edges.add.xml",
            warm_s,
            traffic=KINDS[scn.kind].own_network,
            emissions=scn.metrics.emissions,
        )
        info["edge_output_begin_s"] = warm_s
    period_s = scn.recording_period_s  # SUMO's FCD device: every car, every period_s
    common = dict(
        fcd_file=fcd,
        fcd_attributes=OPEN_ROAD_FCD,
        fcd_period_s=None if period_s == scn.step_length_s else period_s,
        tripinfo_file=out / "tripinfo.xml",
        speed_mode=mode,
    )
    if KINDS[scn.kind].own_network:
        cfg = read_sumocfg(scn.sumocfg)
        info["inputs"] = input_digests(cfg)
        staged, changes = stage(cfg, sumo_dir, SESSION_OPTIONS, [edges] if edges else [])
        keep = set(cfg.options) - SESSION_OPTIONS - {*changes["dropped"], *changes["overridden"]}
        bridge, refused = None, ""
        with sumo_messages() as said:  # SUMO's reason if it refuses to load the files
            try:
                bridge = SumoBridge(
                    None,
                    None,
                    scn.step_length_s,
                    scn.seed,
                    sumo_dir / "sumo.log",
                    equipped_type=equipping(scn),
                    config_file=staged,
                    keep=keep | {"time-to-teleport"},
                    begin_s=scn.begin_s,
                    end_s=scn.begin_s + scn.duration_s,
                    **common,
                )
            except SumoError as err:  # libsumo's own message: SUMO's reason after a first run
                refused = " ".join(str(err).removeprefix("SUMO did not start: ").split())
        if bridge is None:
            reason = sumo_errors(said[0]) or refused or "it did not start"
            raise SumocfgError(f"{cfg.path}: SUMO refuses it: {reason}")
        sys.stderr.write(said[0])  # its warnings, as SUMO printed them
        info["sumocfg"] = {"file": str(cfg.path), **changes, "added": bridge.args[2:]}
        bridge.watch_signals()
        return bridge, cfg.inputs["net-file"][0], scn.metrics.route
    hw = build_road(scn, sumo_dir, sumo_dir / "highway.rou.xml", info)
    bridge = SumoBridge(
        hw.net_file,
        sumo_dir / "highway.rou.xml",
        scn.step_length_s,
        scn.seed,
        sumo_dir / "sumo.log",
        equipped_type=EQUIPPED,
        additional_files=[edges] if edges else [],
        **common,
    )
    return bridge, hw.net_file, hw.main_route


SESSION_OPTIONS = frozenset(
    {
        "fcd-output",
        "fcd-output.attributes",
        "tripinfo-output",
        "log",
        "step-length",
        "seed",
        "begin",
        "end",
        "collision.check-junctions",
    }
)
"""A configuration's options the session sets itself (its outputs, its timing, the
collision checks its metrics count)."""


def lookahead_m(scn: OpenRoadScenario, reaction_s: float = 2.0) -> float:
    """How far ahead an equipped car's sensor looks for its leader (``getLeader``).

    On the built roads :data:`LOOKAHEAD_M`; on a configuration's network the distance
    in which the car stops from its top speed ``v`` (``vehicle.max_speed_mps``) at the
    safety layer's deceleration ``b`` (3 m/s^2 when the layer is off) after
    ``reaction_s``: ``v t + v^2 / (2 b)`` (a leader farther away cannot call for
    braking yet), at least 100 m.
    """
    if not KINDS[scn.kind].own_network:
        return LOOKAHEAD_M
    v, b = scn.vehicle.max_speed_mps, scn.controller.safety_decel_mps2 or 3.0
    return max(100.0, v * reaction_s + v * v / (2.0 * b))


def equipping(scn: SumocfgScenario) -> Callable[[str, str, str], bool]:
    """Whether a departing vehicle (id, vType, vClass) of a configuration is equipped:
    its type and class among ``equipped.types`` and ``equipped.classes`` (empty: any),
    and drawn at ``penetration`` per id and seed (:func:`hsc_cosim.scenario.sumocfg.equipped`:
    the sets of two rates are nested)."""
    types, classes = set(scn.equipped.types), set(scn.equipped.classes)
    seed, share = scn.seed, scn.penetration

    def is_equipped(vid: str, vtype: str, vclass: str) -> bool:
        return (
            (not types or vtype in types)
            and (not classes or vclass in classes)
            and equipped(vid, seed, share)
        )

    return is_equipped


def dead_end_lanes(net: sumolib.net.Net) -> dict[str, float]:
    """Lanes that end before the road does (the acceleration lane) and their lengths."""
    return {
        lane.getID(): lane.getLength()
        for edge in net.getEdges()
        if edge.getOutgoing()
        for lane in edge.getLanes()
        if not lane.getOutgoing()
    }


_NETWORKS: dict[str, tuple[dict[str, float], dict[str, float]]] = {}


def network_facts(net_file: Path) -> tuple[dict[str, float], dict[str, float]]:
    """A network's dead-end lanes (:func:`dead_end_lanes`) and every edge's length, read
    once per process for each network file's content: a study worker's sessions share
    their network (sumolib read SUMO's A10KW example, 509 edges, in 0.04 s)."""
    key = hashlib.sha256(Path(net_file).read_bytes()).hexdigest()
    if key not in _NETWORKS:
        net = sumolib.net.readNet(str(net_file), withInternal=False)
        lengths = {e.getID(): e.getLength() for e in net.getEdges()}
        _NETWORKS[key] = (dead_end_lanes(net), lengths)
    return _NETWORKS[key]


class OpenRoad(Road):
    """An open road: its equipped cars' sensor (``getLeader``), its entries and exits.

    Each equipped car's ``U`` is the speed limit of its lane, and the end of an
    acceleration lane is a standing obstacle. The k-th equipped car to enter is
    participant k mod ``participants`` (``manual``, ``haptic``) or the automation.
    The jam trigger slows one car down once (:meth:`sense`).
    """

    def __init__(
        self,
        scn: OpenRoadScenario,
        net_file: Path,
        main_route: Sequence[str],
        bridge: SumoBridge,
        info: dict,
        bare: bool = False,
    ) -> None:
        dead_ends, lengths = network_facts(net_file)
        self.dead_ends = dict(dead_ends)
        self.offsets: dict[str, float] = {}
        s = 0.0
        for e in main_route:
            self.offsets[e] = s
            s += lengths[e]
        self.main_route = tuple(main_route)
        if KINDS[scn.kind].own_network:  # the route of the time-space figure (metrics.route)
            info |= {"route_offsets_m": dict(self.offsets), "road_length_m": s}
        self.jam_trigger = getattr(scn, "jam_trigger", None)
        self.look_m = lookahead_m(scn)
        self.stop_lines = KINDS[scn.kind].own_network  # signals, stop signs, junction foes
        self.scn, self.bridge, self.info, self.bare = scn, bridge, info, bare
        self.condition = CONDITIONS[scn.condition]
        self.kind = "automated" if self.condition.automated else "driver"
        self.cond_index = car_stream(scn.condition)
        self.equipped = bridge.equipped_ids  # every equipped car that departed (SUMO's)
        self.recorded: set[str] = set()  # the equipped cars with a trajectory row
        self.waiting: list[str] = []  # equipped cars SUMO drives until controller.start_s
        self.number: dict[str, int] = {}  # each equipped car's place in the order of entry
        self.rows = 0
        info |= {
            "equipped_inserted": 0,
            "equipped_seated": 0,
            "equipped_over_slots": 0,
            "jam_trigger_vehicle": None,
        }

    def sense(self, k: int, t: float, fleet: Fleet) -> tuple[Sequence[str], np.ndarray]:
        """Trigger the jam when due; fill the equipped cars' readings (``fleet``)."""
        jt, info = self.jam_trigger, self.info
        if jt is not None and jt.enabled and info["jam_trigger_vehicle"] is None and t >= jt.time_s:
            slowed = self.bridge.slow_down_nearest(
                self.main_route, jt.position_m, jt.speed_mps, jt.duration_s, self.offsets
            )
            info["jam_trigger_vehicle"] = slowed or ""
        if self.waiting and t >= self.scn.controller.start_s - 1e-9:  # the chains take over
            for vid in self.waiting:  # each car's mean speed so far starts its running mean
                self._seat(fleet, vid, self.bridge.speed_mps(vid), self.bridge.mean_speed_mps(vid))
            self.waiting.clear()
        n = len(fleet.ids)
        if n:
            self.bridge.leaders(
                fleet.ids,
                self.look_m,
                fleet.speed_mps[:n],
                fleet.gap_m[:n],
                fleet.leader_speed_mps[:n],
                fleet.limit_mps[:n],
                self.dead_ends,
                self.stop_lines,
            )
        self.sensed_k = k
        return fleet.ids, fleet.gap_m[:n]

    def leader_id(self, vid: str) -> str:
        return self.bridge.leader_id(vid, self.look_m)

    def unrecorded(self) -> list[str]:
        """``run.json`` ``equipped_unrecorded``: the equipped cars without a trajectory row
        (recorded every second, a car that stayed less than a second), which the metrics
        count as equipped (:func:`hsc_cosim.metrics.open_road.with_unrecorded`)."""
        return sorted(self.equipped - self.recorded)

    def traffic(self, fleet: Fleet, departed, depart_speeds, arrived) -> None:
        """Free the slots of cars that left; seat the equipped cars that entered."""
        for vid in arrived:
            fleet.remove(vid)
            if vid in self.waiting:
                self.waiting.remove(vid)
        waiting = self.bridge.time_s() < self.scn.controller.start_s - 1e-9
        for vid, v0 in zip(departed, depart_speeds, strict=True):
            self.info["equipped_inserted"] += 1
            self.number[vid] = self.info["equipped_inserted"]
            if self.bare:
                continue
            if waiting:  # SUMO drives it until the chains take over
                self.waiting.append(vid)
            else:
                self._seat(fleet, vid, v0)

    def _seat(self, fleet: Fleet, vid: str, v0: float, mean_mps: float | None = None) -> None:
        """Give ``vid`` a slot of the chain, its participant and the control of its speed
        (``mean_mps``: its mean speed so far, if it drove before)."""
        scn, info = self.scn, self.info
        slot = fleet.add(vid)
        if slot is None:
            info["equipped_over_slots"] += 1  # more equipped cars than slots: SUMO drives
            return
        self.bridge.take_control(vid)
        info["equipped_seated"] += 1
        params = rng = None
        n_eq = self.number[vid]
        k = (n_eq - 1) % scn.participants + 1  # the k-th equipped car: participant k mod N
        if self.kind == "driver" or scn.sensor.noisy:  # a participant's or a radar's noise
            rng = np.random.default_rng([scn.population.seed, k, scn.seed, self.cond_index, n_eq])
        if self.kind == "driver":
            params = participant(scn.population, k)
        limit_mps = (
            scn.network.speed_limit_mps
            if not KINDS[scn.kind].own_network  # the desired speed's
            else self.bridge.allowed_speed_mps(vid)
        )  # reference: the car's limit
        fleet.chain.activate(
            slot,
            self.kind,
            v0,
            self.condition.haptic,
            self.condition.controller,
            params,
            rng,
            limit_mps,
            mean_mps,
        )

    def trajectories(self, step_s: float) -> Callable[[pa.Table], pa.Table]:
        """Trajectory rows from SUMO's FCD (:func:`hsc_cosim.session.recording.
        open_road_table`); ``t_s`` is SUMO's time when the state is read (FCD's label plus
        one step, as on the ring). Built in Arrow, column
        by column (no Python object per row). SUMO writes a time step without a car as a
        row without a vehicle (no ``vehicle_*`` columns at all when no car ever drove):
        such rows are left out, so the table holds cars only (none: no rows)."""
        import pyarrow as pa
        import pyarrow.compute as pc

        def table(b: pa.Table) -> pa.Table:
            if "vehicle_id" not in b.column_names:  # no car in the whole session
                columns = {f"vehicle_{a}": pa.nulls(0, t) for a, t in FCD_TYPES.items()}
                b = pa.table({"timestep_time": pa.nulls(0, pa.float64()), **columns})
            b = b.filter(pc.is_valid(b["vehicle_id"]))
            self.rows += b.num_rows
            equipped = string_array(sorted(self.equipped))
            ids = b["vehicle_id"]
            ego = pc.is_in(ids, value_set=equipped)
            self.recorded.update(pc.unique(ids.filter(ego)).to_pylist())
            return open_road_table(
                {
                    "t_s": numbers(b["timestep_time"]) + step_s,
                    "veh_id": ids,
                    "is_ego": ego,
                    "x_m": b["vehicle_x"],
                    "y_m": b["vehicle_y"],
                    "speed_mps": b["vehicle_speed"],
                    "accel_mps2": b["vehicle_acceleration"],
                    "lane": b["vehicle_lane"],
                    "pos_m": b["vehicle_pos"],
                }
            )

        return table
