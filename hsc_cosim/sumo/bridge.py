"""The one module that talks to SUMO (through libsumo).

libsumo runs one simulation per process; :class:`SumoBridge` owns it, for every network
(the ring, an open road). On the single-lane ring the session reads every car's odometer,
speed and acceleration each step (three getters a car: the gaps are geometry, exact even
when the ego drives into its leader, where ``getLeader`` is not, and the rows are the
trajectories); on an open road SUMO writes every car's trajectory itself (FCD output, as
Parquet) and the session reads each equipped car's leader (``getLeader``).
"""

from __future__ import annotations

import contextlib
import math
import subprocess
from collections.abc import Callable, Collection, Sequence
from pathlib import Path

import libsumo
import numpy as np

# the base of a step listener, re-exported (libsumo imports traci itself)
from traci import StepListener as StepListener

from hsc_cosim.models.traffic_rules import TLS_YELLOW_MIN_DECEL_MPS2, stop_decel_mps2
from hsc_cosim.scenario.sumo_options import sumo_time_s
from hsc_cosim.sumo.launch import SumoError, replay_args, session_args
from hsc_cosim.sumo.signals import SignalWatch
from hsc_cosim.sumo.way_ahead import Car, Lane, WayAhead

_lib = libsumo.libsumo._libsumo  # the compiled getters behind libsumo.vehicle's wrappers
# the simulation's API (libsumo, or TraCI to a sumo-gui process) and the calls of the step
# loop, set by _use_libsumo (below, and before each start) or _use_traci
_sim = libsumo
GUI_CLOSE_TIMEOUT_S = 10.0
INVALID_ANGLE = libsumo.constants.INVALID_DOUBLE_VALUE  # moveToXY: take the lane's angle
SPEED_MODE_EXACT = 32  # every check off: setSpeed is applied as given
# open roads: setSpeed as given, but junction right of way (merges) stays SUMO's
SPEED_MODE_RIGHT_OF_WAY = 8
# a configuration's network: every rule SUMO's own drivers keep caps the command: the safe
# speed (bit 0: leaders, lane ends, foes at junctions, which no gap sensor of ours sees),
# right of way (bit 3) and red lights (bit 4); acceleration and deceleration stay the chain's
SPEED_MODE_RULES = 25
SPEED_MODE_SUMO = 31  # SUMO's default: every check on


class SumoBridge:
    """Start, step, sense and command one libsumo simulation.

    Parameters
    ----------
    equipped_type : str or callable
        Cars of this vType (or for whose id, vType and vClass it returns True) are
        reported when they depart; :meth:`take_control` switches one to ``speed_mode``
        when our chain starts to drive it.
    speed_mode : int, optional
        :data:`SPEED_MODE_EXACT` (the ring: ``setSpeed`` applied as given, contacts
        detected by us) or :data:`SPEED_MODE_RIGHT_OF_WAY` (open roads); None leaves
        the equipped cars to SUMO (a bare run).
    others
        SUMO's files and options (:func:`hsc_cosim.sumo.launch.session_args`).

    SUMO runs without teleports (``--time-to-teleport -1``) and reports collisions
    without resolving them (``--collision.action warn``). A car that teleports (where a
    configuration allows it) leaves the chain: it is reported as gone and SUMO drives it
    from then on.
    """

    def __init__(
        self,
        net_file: Path | None,
        route_file: Path | None,
        step_length_s: float,
        seed: int,
        log_file: Path,
        fcd_file: Path | None = None,
        fcd_attributes: Sequence[str] = ("x", "y", "speed", "acceleration"),
        fcd_period_s: float | None = None,
        tripinfo_file: Path | None = None,
        equipped_type: str | Callable[[str, str, str], bool] = "equipped",
        speed_mode: int | None = SPEED_MODE_RIGHT_OF_WAY,
        gui: bool = False,
        additional_files: Sequence[Path] = (),
        config_file: Path | None = None,
        keep: Collection[str] = (),
        begin_s: float | None = None,
        end_s: float | None = None,
    ) -> None:
        args = session_args(
            net_file,
            route_file,
            step_length_s,
            seed,
            log_file,
            fcd_file=fcd_file,
            fcd_attributes=fcd_attributes,
            fcd_period_s=fcd_period_s,
            tripinfo_file=tripinfo_file,
            gui=gui,
            additional_files=additional_files,
            config_file=config_file,
            keep=keep,
            begin_s=begin_s,
            end_s=end_s,
        )
        self.args = args[1:]
        """SUMO's command line (a configuration's run lists what the session added)."""
        _start(args, gui)
        self._setup(step_length_s, equipped_type, speed_mode)

    @classmethod
    def attached(
        cls,
        equipped_type: str | Callable[[str, str, str], bool],
        speed_mode: int | None = SPEED_MODE_RIGHT_OF_WAY,
    ) -> SumoBridge:
        """The simulation a researcher's script has started (libsumo, or TraCI's current
        connection), stepped by that script (:class:`hsc_cosim.session.listener.EquippedCars`);
        :class:`SumoError` if none runs."""
        _use_running()
        bridge = cls.__new__(cls)
        bridge.args = []
        bridge._setup(_sim.simulation.getDeltaT(), equipped_type, speed_mode)
        there = _sim.vehicle.getIDCount()  # the cars already there are the session's too
        bridge.inserted = bridge.in_network = bridge.max_running = there
        return bridge

    def _setup(
        self,
        step_length_s: float,
        equipped_type: str | Callable[[str, str, str], bool],
        speed_mode: int | None,
    ) -> None:
        self.is_equipped = (
            equipped_type
            if callable(equipped_type)
            else lambda v, vtype, vclass: vtype == equipped_type
        )
        self.step_length_s = step_length_s
        self.begin_s = sumo_time_s(_sim.simulation.getOption("begin"))  # as SUMO reads it
        self.min_gaps_m: dict[str, float] = {}  # equipped cars' minGap, read once each
        self.cars: dict[str, Car] = {}  # decels, top speed, factor, accel, length
        self.lanes: dict[str, Lane] = {}  # length, limit, next
        foes = lambda vid, within_m: _sim.vehicle.getJunctionFoes(vid, within_m)  # noqa: E731
        self.way = WayAhead(step_length_s, self._lane, foes, self.speed_mps)
        self.signals: SignalWatch | None = None  # the lights, once watched (if any)
        self.yellow_min_decel = TLS_YELLOW_MIN_DECEL_MPS2
        self.speed_mode = speed_mode
        self.teleports = 0
        # (time, collider, victim, lane, whether the collider is equipped)
        self.sumo_collisions: list[tuple[float, str, str, str, bool]] = []
        self.equipped_ids: set[str] = set()  # every equipped car that departed
        self.inserted = 0
        self.max_running = self.in_network = 0
        self.controlled: set[str] = set()  # the cars our chain drives
        self.released = 0  # of them, given back to SUMO when they teleported

    @staticmethod
    def simulation_loaded() -> bool:
        """Whether this process already runs a libsumo simulation (libsumo runs one per
        process: a second ``start`` would replace the first under its owner)."""
        return bool(libsumo.simulation.isLoaded())

    @staticmethod
    def mean_speed_mps(vid: str) -> float:
        """``vid``'s mean speed since it departed: its odometer over the time since."""
        elapsed = _sim.simulation.getTime() - _sim.vehicle.getDeparture(vid)
        return _sim.vehicle.getDistance(vid) / elapsed if elapsed > 0 else _get_speed(vid)

    @staticmethod
    def track(vid: str, zoom: float = 800.0) -> None:
        """sumo-gui's main view follows ``vid``, zoomed in on it (a driver's chase view)."""
        _sim.gui.trackVehicle("View #0", vid)
        _sim.gui.setZoom("View #0", zoom)

    @staticmethod
    def time_s() -> float:
        """SUMO's time: that of the step to come (one step after FCD's label of the state)."""
        return _sim.simulation.getTime()

    def step(self, noted: bool = True) -> tuple[list[str], list[float], list[str]]:
        """Advance one step; return the equipped cars that departed (with their insertion
        speeds) and the cars that arrived or started to teleport (given back to SUMO).
        Teleports and SUMO's collisions are counted. Without ``noted`` nothing is (the ring
        of an environment that records nothing: no car departs, arrives or teleports after
        the start, and the ego's sensor finds its contacts)."""
        _step(0.0)
        return self.stepped() if noted else ([], [], [])

    def stepped(self) -> tuple[list[str], list[float], list[str]]:
        """What the step just made changed: :meth:`step`'s return, whoever stepped."""
        sim, veh = _sim.simulation, _sim.vehicle
        if self.signals is not None:
            self.signals.read(sim.getTime())
        teleported = sim.getStartingTeleportNumber()
        self.teleports += teleported
        departed = sim.getDepartedIDList()
        equipped = [
            v for v in departed if self.is_equipped(v, veh.getTypeID(v), veh.getVehicleClass(v))
        ]
        self.equipped_ids.update(equipped)
        if sim.getCollidingVehiclesNumber():
            t, eq = sim.getTime(), self.equipped_ids
            self.sumo_collisions.extend(
                (t, c.collider, c.victim, c.lane, c.collider in eq) for c in sim.getCollisions()
            )
        arrived = sim.getArrivedNumber()
        if not departed and not arrived and not teleported:
            return [], [], []
        self.inserted += len(departed)
        self.in_network += len(departed) - arrived  # the count changes only so
        self.max_running = max(self.max_running, self.in_network)
        gone = list(sim.getArrivedIDList()) if arrived else []
        if teleported:
            jumping = list(sim.getStartingTeleportIDList())
            for v in jumping:
                if v in self.controlled:
                    self.released += 1
                    with contextlib.suppress(_sim.TraCIException):  # gone if it jumped off
                        veh.setSpeedMode(v, SPEED_MODE_SUMO)  # its route's end
                        veh.setSpeed(v, -1.0)  # SUMO's own speed again
            gone += jumping
        for v in gone:
            self.min_gaps_m.pop(v, None)
            self.cars.pop(v, None)
            self.way.halts.pop(v, None)
            self.controlled.discard(v)
        return equipped, [_get_speed(v) for v in equipped], gone

    def watch_signals(self) -> None:
        """Watch every traffic light from now on (:attr:`signals`, a
        :class:`~hsc_cosim.sumo.signals.SignalWatch`; None on a network without one) and
        read SUMO's ``tls.yellow.min-decel``."""
        tl = _sim.trafficlight
        self.yellow_min_decel = float(_sim.simulation.getOption("tls.yellow.min-decel"))
        ids = tl.getIDList()
        if ids:
            self.signals = SignalWatch(
                {k: [list(map(list, link)) for link in tl.getControlledLinks(k)] for k in ids},
                _sim.simulation.getTime(),
                tl.getRedYellowGreenState,
                _lane_ids,
                _sim.vehicle.getLaneID,
                _sim.TraCIException,
            )

    def release_all(self) -> int:
        """Give every car our chain drives back to SUMO, as a car that teleports is
        (:meth:`stepped`): SUMO's default speed mode (:data:`SPEED_MODE_SUMO`) and its
        own speed (``setSpeed(-1)``). Returns how many were still there; none once the
        simulation is closed."""
        cars, self.controlled = sorted(self.controlled), set()
        released = 0
        for v in cars:
            try:
                _sim.vehicle.setSpeedMode(v, SPEED_MODE_SUMO)
                _sim.vehicle.setSpeed(v, -1.0)
            except _sim.TraCIException:  # it has left
                continue
            except _sim.FatalTraCIError:  # the simulation is closed: nothing to give back
                break
            released += 1
        return released

    def take_control(self, vid: str) -> None:
        """From now on ``vid`` moves at the speeds we set (its speed mode); SUMO drove it
        before (its car-following model)."""
        if self.speed_mode is not None:
            _sim.vehicle.setSpeedMode(vid, self.speed_mode)
            self.controlled.add(vid)

    @staticmethod
    def read_cars(
        ids: Sequence[str],
        dist: np.ndarray,
        speed: np.ndarray,
        accel: np.ndarray | None = None,
        only: tuple[int, ...] | None = None,
    ) -> None:
        """Fill ``dist`` and ``speed`` (and ``accel``: SUMO's acceleration over the last
        step) with every car's odometer and speed, ``ids`` order: what SUMO's FCD output
        would write of them, without its cost. With ``only``, the odometers of those cars
        alone (a sensor's car and its leader on a single lane, where their order is fixed)."""
        try:
            if only is None:
                dist[:] = list(map(_get_distance, ids))
            else:
                for i in only:
                    dist[i] = _get_distance(ids[i])
            speed[:] = list(map(_get_speed, ids))
            if accel is not None:
                accel[:] = list(map(_get_acceleration, ids))
        except _sim.TraCIException as err:
            raise SumoError(
                f"SUMO lost a car at t={_sim.simulation.getTime():.1f} s: {err}"
            ) from None

    @staticmethod
    def speed_mps(vid: str) -> float:
        return _get_speed(vid)

    @staticmethod
    def allowed_speed_mps(vid: str) -> float:
        """The speed ``vid`` may drive on its lane (the limit times its speed factor)."""
        return _sim.vehicle.getAllowedSpeed(vid)

    @staticmethod
    def road_positions(ids: Sequence[str]) -> tuple[list[str], np.ndarray, np.ndarray]:
        """Road ids, lane positions and lengths of ``ids`` (the ring's start)."""
        veh = _sim.vehicle
        roads = [veh.getRoadID(v) for v in ids]
        return (
            roads,
            np.array([veh.getLanePosition(v) for v in ids]),
            np.array([veh.getLength(v) for v in ids]),
        )

    @staticmethod
    def every_car() -> tuple[list[str], list, list, list, list, list, list]:
        """Ids, x, y, speed, acceleration, lane and lane position of every car: what
        SUMO's FCD output writes, where a script's own simulation writes none."""
        veh = _sim.vehicle
        ids = list(veh.getIDList())
        xy = list(map(veh.getPosition, ids))
        return (
            ids,
            [p[0] for p in xy],
            [p[1] for p in xy],
            list(map(_get_speed, ids)),
            list(map(_get_acceleration, ids)),
            list(map(veh.getLaneID, ids)),
            list(map(veh.getLanePosition, ids)),
        )

    @staticmethod
    def running() -> set[str]:
        return set(_sim.vehicle.getIDList())

    def leaders(
        self,
        ids: Sequence[str],
        look_m: float,
        speed_mps: np.ndarray,
        gap_m: np.ndarray,
        leader_speed_mps: np.ndarray,
        limit_mps: np.ndarray,
        dead_end_lanes: dict[str, float],
        stop_lines: bool = False,
    ) -> None:
        """Fill speeds, gaps, leader speeds and lane speed limits of ``ids`` in place.

        ``getLeader`` measures from the follower's front plus its minGap, so the
        bumper-to-bumper gap is its distance plus the follower's minGap. Without a
        leader within ``look_m`` the gap reads ``look_m`` and the leader speed the
        car's allowed speed there (the lane's limit). On a lane that ends (an
        acceleration lane, in ``dead_end_lanes`` with its length) its end counts as a
        standing obstacle; with ``stop_lines`` so does the stop line ahead where SUMO's
        driver would stop (the rear of a car standing one minGap beyond it: SUMO's drivers
        stop at the line, our laws keep their standstill gap behind a leader), and the
        speed limits ahead lower ``limit_mps`` (:meth:`ahead`).
        """
        veh = _sim.vehicle
        for j, vid in enumerate(ids):
            speed_mps[j] = _get_speed(vid)
            limit_mps[j] = veh.getAllowedSpeed(vid)
            leader = veh.getLeader(vid, look_m)
            if leader and leader[0]:
                gap_m[j] = leader[1] + self.min_gap(vid)
                leader_speed_mps[j] = _get_speed(leader[0])
            else:
                gap_m[j] = look_m
                leader_speed_mps[j] = limit_mps[j]
            if dead_end_lanes:
                lane = veh.getLaneID(vid)
                if lane in dead_end_lanes:
                    to_end = dead_end_lanes[lane] - veh.getLanePosition(vid)
                    if to_end < gap_m[j]:
                        gap_m[j], leader_speed_mps[j] = to_end, 0.0
            if stop_lines:
                to_line, limit_mps[j] = self.ahead(
                    vid, float(speed_mps[j]), float(gap_m[j]), float(limit_mps[j])
                )
                to_line += self.min_gap(vid)  # seen as a car standing a minGap beyond it
                if to_line < gap_m[j]:
                    gap_m[j], leader_speed_mps[j] = to_line, 0.0

    def min_gap(self, vid: str) -> float:
        """``vid``'s minGap (its vType's: read once)."""
        mg = self.min_gaps_m.get(vid)
        if mg is None:
            mg = self.min_gaps_m[vid] = _sim.vehicle.getMinGap(vid)
        return mg

    def ahead(
        self, vid: str, speed_mps: float, gap_m: float, limit_mps: float
    ) -> tuple[float, float]:
        """What ``vid`` keeps ahead on its way, as SUMO's drivers do
        (:meth:`hsc_cosim.sumo.way_ahead.WayAhead.stop_and_limit`, from its links, lanes
        and junction foes): the distance from its front to the stop line where SUMO's own
        driver would stop now, or to the end of a lane it must leave (``inf`` if none),
        and ``limit_mps`` lowered for the limits ahead.
        """
        veh = _sim.vehicle
        lane = veh.getLaneID(vid)
        if not lane or lane[0] == ":":  # on a junction: past the line
            return math.inf, limit_mps
        car = self.cars.get(vid)
        if car is None:  # a car's vType and speed factor: read once
            d, e = veh.getDecel(vid), veh.getEmergencyDecel(vid)
            car = self.cars[vid] = (
                d,
                stop_decel_mps2(d, e, self.yellow_min_decel),
                veh.getMaxSpeed(vid),
                veh.getSpeedFactor(vid),
                veh.getAccel(vid),
                veh.getLength(vid),
            )
        at_m, way = veh.getLanePosition(vid), self.way
        if way.clear(lane, at_m, car[0], gap_m, limit_mps):  # its links cannot matter
            return math.inf, limit_mps
        links, t_s = veh.getNextLinks(vid), _sim.simulation.getTime()
        return way.stop_and_limit(vid, lane, at_m, links, car, speed_mps, gap_m, limit_mps, t_s)

    def _lane(self, lane: str) -> Lane:
        """A lane's length, speed limit and the lanes its links lead to (read once)."""
        known = self.lanes.get(lane)
        if known is None:
            lanes = _sim.lane
            leads_to = frozenset(link[0] for link in lanes.getLinks(lane))
            known = self.lanes[lane] = (lanes.getLength(lane), lanes.getMaxSpeed(lane), leads_to)
        return known

    @staticmethod
    def leader_id(vid: str, look_m: float) -> str:
        """SUMO's leader of ``vid`` within ``look_m`` ("" if none)."""
        leader = _sim.vehicle.getLeader(vid, look_m)
        return leader[0] if leader else ""

    @staticmethod
    def set_speeds(ids: Sequence[str], speed_mps: Sequence[float]) -> None:
        """The cars move at exactly these speeds (floats) during the next step (their
        speed mode)."""
        for vid, v in zip(ids, speed_mps, strict=True):
            _set_speed(vid, v)

    @staticmethod
    def slow_down_nearest(
        edge_ids: Sequence[str],
        position_m: float,
        speed_mps: float,
        duration_s: float,
        offsets_m: dict[str, float],
    ) -> str | None:
        """Make the car nearest ``position_m`` on the main road slow down; return its id."""
        veh = _sim.vehicle
        best, best_d = None, float("inf")
        for e in edge_ids:
            for vid in _sim.edge.getLastStepVehicleIDs(e):
                d = abs(offsets_m[e] + veh.getLanePosition(vid) - position_m)
                if d < best_d:
                    best, best_d = vid, d
        if best is not None:
            veh.slowDown(best, speed_mps, duration_s)
        return best

    @staticmethod
    def close() -> None:
        """End the simulation (its output files complete). sumo-gui is given
        ``GUI_CLOSE_TIMEOUT_S`` to quit, then killed."""
        if _sim is libsumo:
            with contextlib.suppress(libsumo.FatalTraCIError):
                libsumo.close()
            return
        process = getattr(_sim.getConnection(), "_process", None)
        with contextlib.suppress(_sim.FatalTraCIError, OSError):
            _sim.close(wait=False)
        if process is not None:
            try:
                process.wait(GUI_CLOSE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _start(args: list[str], gui: bool) -> None:
    """Start SUMO with ``args``: libsumo, or sumo-gui over TraCI (started, quitting at the
    end); :class:`SumoError` if it refuses."""
    if gui:
        args += ["--start", "true", "--quit-on-end", "true"]
        _use_traci(args)
    else:
        _use_libsumo()
    try:
        _sim.start(args)
    except _sim.TraCIException as err:  # pragma: no cover - SUMO's own message
        raise SumoError(f"SUMO did not start: {err}") from None


def _use_libsumo() -> None:
    global _sim, _get_distance, _get_speed, _get_acceleration, _set_speed, _step, _lane_ids
    _sim, _lane_ids = libsumo, _lib.lane_getLastStepVehicleIDs
    _get_distance, _get_speed = _lib.vehicle_getDistance, _lib.vehicle_getSpeed
    _get_acceleration = _lib.vehicle_getAcceleration
    _set_speed, _step = _lib.vehicle_setSpeed, _lib.simulation_step  # no step listeners: ours


_use_libsumo()


def _use_traci(args: list[str]) -> None:
    """sumo-gui runs as its own process, driven over TraCI: libsumo's built-in GUI (1.28)
    hangs for ever in ``close`` once the window has been up for a while (it joins its
    GUI thread), so a GUI session could never write its records."""
    import sumo

    args[0] = str(Path(sumo.SUMO_HOME) / "bin" / "sumo-gui")
    _use_traci_calls()


def _use_running() -> None:
    """The calls of the simulation a script has started: libsumo's, else TraCI's."""
    if libsumo.simulation.isLoaded():
        _use_libsumo()
        return
    import traci

    try:
        traci.getConnection()
    except traci.TraCIException:
        raise SumoError(
            "no SUMO simulation is running: start it (libsumo.start or "
            "traci.start) before attaching the equipped cars"
        ) from None
    _use_traci_calls()


def _use_traci_calls() -> None:
    global _sim, _get_distance, _get_speed, _get_acceleration, _set_speed, _step, _lane_ids
    import traci

    _sim, _lane_ids = traci, traci.lane.getLastStepVehicleIDs
    v = traci.vehicle
    _get_distance, _get_speed, _get_acceleration = v.getDistance, v.getSpeed, v.getAcceleration
    _set_speed, _step = v.setSpeed, traci.simulationStep


class ReplayBridge:
    """SUMO playing a recorded session back (``hsc-cosim replay``): every car put each
    step where the run recorded it (``moveToXY``, front bumper, any lane), at its recorded
    speed; cars appear and go as they did. In sumo-gui (TraCI, as :class:`SumoBridge`)
    or headless (libsumo, for checks).
    """

    def __init__(
        self, net_file: Path, step_length_s: float, log_file: Path, gui: bool = False
    ) -> None:
        args = replay_args(net_file, step_length_s, log_file, gui)
        _start(args, gui)
        edges = [e for e in _sim.edge.getIDList() if not e.startswith(":")]
        _sim.route.add("replay", edges[:1])
        _sim.vehicletype.setSpeedFactor("DEFAULT_VEHTYPE", 1.0)
        self.present: set[str] = set()

    def place(
        self,
        ids: Sequence[str],
        x: np.ndarray,
        y: np.ndarray,
        angle_deg: np.ndarray,
        speed: np.ndarray,
        length_m: dict[str, float],
    ) -> None:
        """Put the cars of the next step where they were (an angle NaN: the lane's); remove
        the ones gone."""
        veh = _sim.vehicle
        for vid in self.present - set(ids):
            veh.remove(vid)
        for i, vid in enumerate(ids):
            if vid not in self.present:
                veh.add(vid, "replay", departSpeed="0")
                veh.setSpeedMode(vid, 0)
                veh.setLaneChangeMode(vid, 0)
                if vid in length_m:
                    veh.setLength(vid, length_m[vid])
            angle = float(angle_deg[i]) if np.isfinite(angle_deg[i]) else INVALID_ANGLE
            veh.moveToXY(vid, "", -1, float(x[i]), float(y[i]), angle, 2)
            veh.setSpeed(vid, float(speed[i]))
        self.present = set(ids)

    @staticmethod
    def step() -> None:
        _sim.simulationStep()

    @staticmethod
    def positions(ids: Sequence[str]) -> np.ndarray:
        """Where SUMO has the cars (front bumpers), ``ids`` order."""
        return np.array([_sim.vehicle.getPosition(v) for v in ids])

    close = staticmethod(SumoBridge.close)
