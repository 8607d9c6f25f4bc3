"""The session engine: one step loop for every network, and the ring session on it.

:func:`step_loop` runs every session (the ring's ego, an open road's equipped cars, a
live pedal, a pedal trace): a road's sensor reads what the equipped cars' chains need,
the chain (:mod:`hsc_cosim.chain`) advances them, their speeds are set, SUMO steps.
The ring records every car from its sensor's own readings (:class:`RingRoad`); an open
road's trajectories are SUMO's FCD output, converted after the session batch by batch
(:func:`convert_fcd`). :func:`run_session` is the ring; :mod:`hsc_cosim.highway` the
open road.

Whatever ends a session (its duration, the driver's takeover, a collision, Ctrl-C, an
error in SUMO or in our code), what was recorded is written and ``run.json`` says how
it ended (``ended_by``, and ``error`` with the reason).
"""

from __future__ import annotations

import itertools
import math
import os
import platform
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hsc_cosim import __version__, source_digest
from hsc_cosim.chain import Chain, SingleCar
from hsc_cosim.config import CONDITIONS, Scenario
from hsc_cosim.demand import EGO_ID, write_routes
from hsc_cosim.driver import participant
from hsc_cosim.files import (
    FORMATS,
    RUN_TREE,
    DirectoryError,
    TableStream,
    claimed,
    manifest,
    shielded,
    write_json,
    write_table,
)
from hsc_cosim.pedal_sources import PedalInput
from hsc_cosim.sumo_bridge import (
    SPEED_MODE_EXACT,
    SumoBridge,
    SumoError,
    sumo_path,
    sumo_version,
)
from hsc_cosim.sumo_net.ring import RingNetwork, build_ring, ring_pose
from hsc_cosim.trajectory import EGO_COLUMNS, leader_of, ring_gaps

if TYPE_CHECKING:  # pandas and pyarrow are imported after the loop (start-up stays short)
    import pandas as pd
    import pyarrow as pa

EGO_TYPE = "t_ego"  # the ego's vType in the ring's routes (hsc_cosim.demand)


class StopRequest(threading.Event):
    """A request to end a session after its current step, and why (its ``ended_by``):
    ``interrupted`` (Ctrl-C, SIGTERM) unless another reason is given (``pedal_lost``)."""

    def __init__(self) -> None:
        super().__init__()
        self.reason = "interrupted"

    def request(self, reason: str = "interrupted") -> None:
        """End the session after its current step (the first reason given stands)."""
        if not self.is_set():
            self.reason = reason
            self.set()


@dataclass
class SessionHooks:
    """What a live session adds to a run: a per-sub-step callback, a stop request, a GUI.

    ``info(chain)`` returns a dict stored as ``run.json``'s ``live`` entry.
    """

    on_substep: Callable[[SingleCar, float, float], None] | None = None
    stop: threading.Event | None = None
    info: Callable[[SingleCar], dict] | None = None
    gui: bool = False
    attach: Callable[[RingRoad], None] | None = None
    """Called with the session's road once it is built (the scene stream reads it)."""
    progress: Callable[[float, float], None] | None = None
    """Called every :data:`PROGRESS_STEPS` steps with the simulated time and the end."""


PROGRESS_STEPS = 1000
"""Steps between two calls of a session's progress callback."""


@dataclass(frozen=True)
class RunResult:
    """Where a session was written and its headline outcome."""

    out_dir: Path
    run_info: dict
    metrics: dict


CHAIN_COLUMNS = (
    "sensed_gap_m", "v_cmd_mps", "accelerator_target", "brake_target", "accelerator", "brake",
    "accelerator_force_n", "brake_pedal_force_n", "drive_force_n", "brake_force_n",
    "accel_mps2", "accelerator_stiffness_n_per_rad", "driver_brake",
)  # fmt: skip
"""The ego table's columns copied from the chain's slot every step (same names)."""


NAMED_KEYS = ("seed", "participant", "population.seed", "penetration", "condition")
"""Settings every default run directory's name already carries."""


def settings_label(overrides: Sequence[str]) -> str:
    """The command line's other settings as part of a directory name: ``key=value`` joined
    by ``+`` when short and plain, else ``set-`` and 8 hex digits of their SHA-256 (the
    full list is ``run.json``'s ``overrides``); empty without any. (No comma: SUMO reads
    one in a file name as a list separator.)"""
    import hashlib

    rest = [o for o in overrides if o.split("=", 1)[0] not in NAMED_KEYS]
    if not rest:
        return ""
    plain = "+".join(rest)
    if len(plain) <= 48 and re.fullmatch(r"[A-Za-z0-9._=+-]+", plain):
        return plain
    return "set-" + hashlib.sha256("\n".join(rest).encode()).hexdigest()[:8]


def default_out_dir(scn: Scenario, condition: str, trace: Path | None = None,
                    overrides: Sequence[str] = ()) -> Path:  # fmt: skip
    """``results/<name>-<condition>-seed<S>[-p<K>-pop<P> | -trace-<file>][-<settings>]``:
    one per session.

    Every setting that makes a different session names a different directory (the ``idm``
    baseline has no participant; other command-line settings: :func:`settings_label`).
    """
    parts = [scn.name, condition, f"seed{scn.seed}"]
    if trace is not None:
        parts.append("trace-" + re.sub(r"[^A-Za-z0-9._-]", "_", trace.stem)[:40])
    elif condition != "idm":
        parts += [f"p{scn.participant}", f"pop{scn.population.seed}"]
    label = settings_label(overrides)
    return Path("results") / "-".join([*parts, label] if label else parts)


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
    key = [scn.population.seed, scn.participant, scn.seed, CONDITIONS.index(condition)]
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
    if condition == "idm":
        raise ValueError("condition 'idm' has no co-simulated pedals")
    chain = Chain(scn, 1)
    haptic, controller = condition == "haptic", condition != "manual"
    if pedal_input is not None:
        chain.activate(0, "external", haptic=haptic, controller=controller)
    else:
        kind = "supervised" if condition == "automated" else "driver"
        params = participant(scn.population, scn.participant)
        chain.activate(0, kind, haptic=haptic, controller=controller, params=params,
                       rng=session_rng(scn, condition),
                       speed_limit_mps=scn.network.speed_limit_mps)  # fmt: skip
    return SingleCar(chain, pedal_input, on_substep)


class SessionError(RuntimeError):
    """A session that ended by an error; what was recorded is written (``out_dir``)."""

    def __init__(self, message: str, out_dir: Path) -> None:
        super().__init__(message)
        self.out_dir = out_dir


def session_rows(scn: Scenario, failure_s: float | None) -> int:
    """Rows a session can record: its steps, or up to ``max_after_s`` after the failure."""
    n_rows = scn.n_steps
    if failure_s is not None:
        n_rows = max(n_rows, round((failure_s + scn.failure.max_after_s) / scn.step_length_s) + 1)
    return n_rows


def pedal_source_name(condition: str, pedal_input: PedalInput | None) -> str | None:
    if condition == "idm":
        return None
    if pedal_input is not None:
        return getattr(pedal_input, "name", type(pedal_input).__name__)
    return "SupervisedAutomation" if condition == "automated" else "SyntheticDriver"


DRIVERS = ("sumo", "synthetic", "live", "trace", "constant")
"""Who drove a run (``run.json`` ``driver``): SUMO's car-following model (``idm``), the
synthetic participant, a person on a live pedal, a recorded pedal trace, fixed pedals."""


def driver_kind(condition: str, pedal_input: PedalInput | None) -> str:
    """Who drives the ego (:data:`DRIVERS`); a supervised input is its inner one's."""
    if condition == "idm":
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
    wall0 = time.perf_counter()
    sumo_dir = out / "sumo"
    sumo_dir.mkdir()
    sumo_ego = condition == "idm"
    failure_s = scn.failure.time_s if scn.failure_in(condition) else None
    info: dict = {
        "scenario": scn.model_dump(mode="json"),
        "overrides": list(overrides),
        "condition": condition,
        "seed": scn.seed,
        "sumo_seed": sumo_seed(scn),  # given to SumoBridge below
        "participant": None if sumo_ego or pedal_input is not None else scn.participant,
        "population_seed": None if sumo_ego else scn.population.seed,
        "pedal_source": pedal_source_name(condition, pedal_input),
        "driver": driver_kind(condition, pedal_input),
        "failure_time_s": failure_s,
        "format": fmt,
        "step_length_s": scn.step_length_s,
        "substep_s": scn.substep_s,
        "ego_id": EGO_ID,
        "versions": versions(),
    }
    state = LoopState()
    road: RingRoad | None = None
    car = None
    error: BaseException | None = None
    try:
        net = scn.network
        ring = build_ring(sumo_dir, net.radius_m, net.lanes, net.speed_limit_mps,
                          net.lane_width_m, net.arc_points)  # fmt: skip
        info["ring_length_m"] = ring.length_m
        rng = np.random.default_rng([scn.seed, scn.participant])  # the cars: see sumo_seed
        placement = write_routes(scn, ring, sumo_dir / "ring.rou.xml", rng, ego_is_sumo=sumo_ego)
        info["vehicles"] = list(placement.veh_ids)
        fleet = None
        if not sumo_ego:
            car = make_ego(scn, condition, pedal_input, hooks.on_substep)
            fleet = Fleet(car.chain, car)
        bridge = SumoBridge(ring.net_file, sumo_dir / "ring.rou.xml", scn.step_length_s,
                            info["sumo_seed"], sumo_dir / "sumo.log", None,
                            equipped_type="" if sumo_ego else EGO_TYPE,
                            speed_mode=SPEED_MODE_EXACT, gui=hooks.gui)  # fmt: skip
        try:
            road = RingRoad(scn, ring, placement.veh_ids, bridge, fleet,
                            session_rows(scn, failure_s))  # fmt: skip
            if hooks.attach is not None:
                hooks.attach(road)
            if hooks.gui:
                bridge.track(EGO_ID)
            plan = None
            if failure_s is not None:
                fc = scn.failure
                plan = FailurePlan(failure_s, fc.observe_s, fc.end_after_reaction_s,
                                   fc.max_after_s, scn.metrics.brake_threshold_frac)  # fmt: skip
            step_loop(bridge, road, fleet, road.n_rows, state, plan, hooks.stop,
                      getattr(pedal_input, "end_s", None),
                      scn.collision_action == "stop", hooks.progress)  # fmt: skip
        finally:
            with shielded(f"what was recorded in {out}"):
                record_bridge(info, bridge)
    except BaseException as err:  # write what was recorded, then re-raise
        error = err
    with shielded(f"what was recorded in {out}"):  # a second Ctrl-C never loses them
        files = []
        if road is not None and state.rows:
            try:
                files.append(road.write_trajectories(out / "trajectories", fmt, state.rows,
                                                     scn.output.chunk_steps).name)  # fmt: skip
                files.append(write_table(road.ego_table(state.rows), out / "ego", fmt).name)
            except Exception as err:  # e.g. a full disk: the files are incomplete
                files.clear()
                error = error or err
        if files and (sumo_dir / "sumo.log").exists():
            files.append("sumo/sumo.log")  # SUMO's warnings and collisions, hashed like the rest
        info |= {
            "steps": state.rows,
            "end_time_s": state.end_time_s,
            "ego_contacts": state.contacts,
            "wall_time_s": time.perf_counter() - wall0,
        }
        if hooks.info is not None and car is not None:
            info["live"] = hooks.info(car)
        ended_by = state.ended_by if road is not None else "error"
        from hsc_cosim.metrics import (
            compute_metrics,  # after the loop: pandas is not on its path
        )

        metrics = finish_run(out, info, files, ended_by, error, compute_metrics)
    return RunResult(out, info, metrics)


def record_bridge(info: dict, bridge: SumoBridge) -> None:
    """Close SUMO (its output files complete) and note its teleports and collisions."""
    bridge.close()
    info |= {
        "teleports": bridge.teleports,
        "vehicles_inserted": bridge.inserted,
        "max_vehicles_in_network": bridge.max_running,
        "sumo_collisions": [
            {"t_s": t, "collider": a, "victim": b} for t, a, b in bridge.sumo_collisions
        ],
    }


class RingRoad:
    """The single-lane ring: the sensor of its ego and its own trajectory columns.

    Every step every car's odometer, speed and acceleration are read (SumoBridge.read_cars)
    into preallocated rows and kept (float64: the distance grows to kilometres and is
    checked to the bit against the applied speeds); the ring coordinate of a car is its
    initial one plus that distance, modulo the loop, and the ego's leader is the car whose
    front bumper is the nearest ahead (:func:`leader_of`): geometry, exact even when the
    ego drives into its leader. The trajectories are these rows (:meth:`write_trajectories`),
    positions from the ring's lane geometry (:meth:`RingNetwork.xy`): SUMO's FCD output,
    which would cost SUMO half its step, is not needed.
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
        self.u_mps = scn.controller.u_mps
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
        self.ego = {c: np.full(n_rows, np.nan) for c in EGO_COLUMNS}
        self.ego["failure"][:] = 0.0
        self.k, self.t_s = 0, 0.0  # the row sensed last
        self._gap = np.zeros(1)  # the watched car's gap, returned every step (no allocation)
        if fleet is not None:
            fleet.add(EGO_ID, 0)
            bridge.take_control(EGO_ID)

    def sense(self, k: int, t: float, fleet: Fleet | None) -> tuple[Sequence[str], np.ndarray]:
        """Read row ``k``; fill the ego's gap, leader speed and ``U``; return the watched
        cars (the ego) and their gaps."""
        d, v, a = self.dist_m[k], self.speed_m[k], self.accel_m[k]
        self.bridge.read_cars(self.ids, d, v, a)
        self.k, self.t_s = k, t
        ring = (self.ring0_m + d - self.dist0_m) % self.loop_m
        gap, j = leader_of(ring, self.lengths_m, self.loop_m, 0)
        lead = v[j]
        e = self.ego
        e["t_s"][k], e["gap_m"][k], e["leader_speed_mps"][k] = t, gap, lead
        e["speed_mps"][k], e["accel_mps2"][k] = v[0], a[0]
        self.leader = self.ids[j]
        if fleet is not None:
            fleet.gap_m[0], fleet.leader_speed_mps[0], fleet.limit_mps[0] = gap, lead, self.u_mps
        self._gap[0] = gap
        return (EGO_ID,), self._gap

    def leader_id(self, vid: str) -> str:
        return self.leader

    def poses(self, t_s: float, ego_speed_mps: float) -> tuple[list[str], np.ndarray]:
        """Every car's pose at ``t_s``, the ego first, then the others nearest first.

        From the last sensed step, each car moved on at its speed over that step (the
        ego at ``ego_speed_mps``, the chain's). Rows ``x, y, yaw, speed, length``: the
        front bumper's position (SUMO's) and :func:`hsc_cosim.sumo_net.ring.ring_pose`'s yaw.
        """
        k = self.k
        d = self.dist_m[k]
        speed = (d - self.dist_m[k - 1]) / self.dt_s if k else np.zeros(self.n_veh)
        speed[0] = ego_speed_mps
        ring = (self.ring0_m + d - self.dist0_m + speed * max(t_s - self.t_s, 0.0)) % self.loop_m
        ahead = (ring - ring[0]) % self.loop_m
        order = np.argsort(np.minimum(ahead, self.loop_m - ahead), kind="stable")
        x, y, yaw = ring_pose(ring[order], self.loop_m / (2.0 * np.pi))
        rows = np.column_stack([x, y, yaw, speed[order], self.lengths_m[order]])
        return [self.ids[i] for i in order], rows

    def record(self, k: int, fleet: Fleet, speeds: np.ndarray, failed: bool) -> None:
        """The ego table's row ``k``: the chain's signals and the applied speed."""
        s, e = fleet.chain.slots[0], self.ego
        for name in CHAIN_COLUMNS:
            e[name][k] = s[name]
        e["applied_speed_mps"][k] = speeds[0]
        e["failure"][k] = float(failed)

    def traffic(self, fleet, departed, depart_speeds, arrived) -> None:
        """Nobody enters or leaves the ring."""

    def ego_table(self, rows: int) -> pd.DataFrame:
        import pandas as pd

        df = pd.DataFrame({c: v[:rows] for c, v in self.ego.items()})
        df["failure"] = df["failure"].astype(bool)
        return df

    def write_trajectories(self, stem: Path, fmt: str, rows: int, chunk_steps: int) -> Path:
        """Write the first ``rows`` rows as ``stem.fmt``, ``chunk_steps`` steps a chunk
        (a Parquet row group or a CSV append: memory stays flat however long the run).

        Columns: ``t_s, veh_id, is_ego, s_m`` (distance driven since the start),
        ``ring_m, x_m, y_m, speed_mps, accel_mps2, gap_m, leader_id``; rows by step, the
        cars in placement order. Positions, speeds and gaps are float32 (about 7
        significant digits: 30 micrometres at the ring's 264 m); time and ``s_m`` float64.
        """
        import pandas as pd

        ids = np.asarray(self.ids, dtype=object)
        n, f32 = self.n_veh, np.float32
        cats = list(self.ids)
        stream = TableStream(stem, fmt)
        try:
            for k0 in range(0, rows, max(1, chunk_steps or rows)):
                k1 = min(rows, k0 + (chunk_steps or rows))
                m = k1 - k0
                dist = self.dist_m[k0:k1]
                ring = (self.ring0_m + dist - self.dist0_m) % self.loop_m
                gap, leader = ring_gaps(ring, self.lengths_m, self.loop_m)
                x, y = self.ring.xy(ring)
                stream.write(pd.DataFrame({
                    "t_s": np.repeat(self.ego["t_s"][k0:k1], n),
                    "veh_id": pd.Categorical(np.tile(ids, m), categories=cats),
                    "is_ego": np.tile(np.arange(n) == 0, m),
                    "s_m": (dist - self.dist0_m).ravel(),
                    "ring_m": ring.ravel().astype(f32),
                    "x_m": x.ravel().astype(f32),
                    "y_m": y.ravel().astype(f32),
                    "speed_mps": self.speed_m[k0:k1].ravel().astype(f32),
                    "accel_mps2": self.accel_m[k0:k1].ravel().astype(f32),
                    "gap_m": gap.ravel().astype(f32),
                    "leader_id": pd.Categorical(ids[leader.ravel()], categories=cats),
                }))  # fmt: skip
            return stream.close()
        finally:
            stream.abort()


def versions() -> dict[str, str]:
    """The software a run was made with (``run.json`` ``versions``)."""
    return {
        "hsc_cosim": __version__,
        "source_digest": source_digest(),
        "sumo": sumo_version(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def finish_run(
    out: Path,
    info: dict,
    files: list[str],
    ended_by: str,
    error: BaseException | None,
    metrics_of: Callable[[Path, dict], dict],
) -> dict:
    """Write ``metrics.json`` (if the tables were written) and ``run.json`` (last).

    ``run.json`` gets how the session ended (``error`` overrides ``ended_by``) and the
    size and SHA-256 of every file; then ``error`` is re-raised
    (:func:`raise_session_error`). Returns the metrics.
    """
    if error is not None:
        ended_by = "interrupted" if isinstance(error, KeyboardInterrupt) else "error"
        info["error"] = f"{type(error).__name__}: {error}"
    info |= {"ended_by": ended_by, "interrupted": ended_by == "interrupted"}
    metrics: dict = {}
    try:
        info["files"] = manifest(out, files)  # the metrics read only what is listed
    except OSError as err:
        raise_session_error(err, out, False)
    if files:  # the tables were written
        try:
            metrics = metrics_of(out, info)
        except Exception as err:  # a partial run's data may not support every metric
            metrics = {"warnings": [f"metrics not computed: {type(err).__name__}: {err}"]}
        if "collisions" in metrics:
            info["collisions"] = metrics["collisions"]
    try:
        if files:
            write_json(metrics, out / "metrics.json")
            info["files"] |= manifest(out, ["metrics.json"])
        write_json(info, out / "run.json")
    except OSError as err:  # a full disk: say so, naming the run
        raise_session_error(err, out, False)
    raise_session_error(error, out, bool(files))
    return metrics


def raise_session_error(error: BaseException | None, out: Path, recorded: bool) -> None:
    """Re-raise what ended a session after its files were written.

    ``KeyboardInterrupt`` as it is; a failed write (a full disk) as ``OSError`` naming
    the run directory; anything else as :class:`SessionError`.
    """
    if error is None:
        return
    if isinstance(error, KeyboardInterrupt):
        raise error
    if isinstance(error, OSError) and not isinstance(error, DirectoryError) and error.errno:
        raise OSError(error.errno, os.strerror(error.errno), str(out)) from error
    where = f"; what was recorded is in {out}" if recorded else ""
    raise SessionError(f"{type(error).__name__}: {error}{where}", out) from error


class Fleet:
    """The equipped cars of a session: which SUMO car drives in which chain slot.

    The first ``len(ids)`` entries of ``gap_m``, ``leader_speed_mps``, ``limit_mps``
    and ``speed_mps`` are the sensor's readings of the cars in ``ids`` order; a
    road fills them each step (:meth:`RingRoad.sense`). ``car`` (the ring's ego) runs
    its one slot sub-step by sub-step with a pedal input and live callbacks.
    ``sync_speed``: the chain continues from SUMO's speed of each car (open roads,
    where SUMO may not realise a command: a lane end, yielding at a merge).
    """

    def __init__(self, chain: Chain, car: SingleCar | None = None, sync_speed: bool = False):
        n = chain.slots.shape[0]
        self.chain, self.car, self.sync_speed = chain, car, sync_speed
        self.ids: list[str] = []
        self.slot_of: dict[str, int] = {}
        self.free = list(range(n - 1, -1, -1))
        self.gap_m, self.leader_speed_mps = np.zeros(n), np.zeros(n)
        self.limit_mps, self.speed_mps = np.zeros(n), np.zeros(n)
        # the chain's inputs by slot; empty slots keep stale values, the chain ignores them
        self._gap, self._lead = np.zeros(n), np.zeros(n)
        self._limit = np.full(n, np.nan)
        self._failed = np.zeros(n, dtype=bool)
        self._slots = np.zeros(0, dtype=np.int64)
        self.left_interventions = 0

    def safety_interventions(self) -> int:
        """Times the safety layer started to cap a command, cars gone and present."""
        present = self.chain.slots["safety_interventions"][self._slots].sum()
        return self.left_interventions + int(present)

    def add(self, vid: str, slot: int | None = None) -> int | None:
        """Seat ``vid`` in ``slot`` (default: a free one); None when every slot is taken."""
        if slot is None:
            if not self.free:
                return None
            slot = self.free.pop()
        elif slot in self.free:
            self.free.remove(slot)
        self.slot_of[vid] = slot
        self._index()
        return slot

    def remove(self, vid: str) -> None:
        slot = self.slot_of.pop(vid, None)
        if slot is not None:
            self.left_interventions += int(self.chain.slots["safety_interventions"][slot])
            self.chain.deactivate(slot)
            self.free.append(slot)
            self._index()

    def _index(self) -> None:
        self.ids = list(self.slot_of)
        self._slots = np.fromiter(self.slot_of.values(), dtype=np.int64, count=len(self.ids))

    def command(self, t_s: float, failed: bool) -> np.ndarray:
        """Advance every equipped car one SUMO step; return their speeds (``ids`` order)."""
        k = len(self.ids)
        if self.car is not None:
            self.speed_mps[0] = self.car.step(t_s, float(self.gap_m[0]),
                                              float(self.leader_speed_mps[0]), failed)  # fmt: skip
            return self.speed_mps[:1]
        slots = self._slots
        self._gap[slots], self._lead[slots] = self.gap_m[:k], self.leader_speed_mps[:k]
        self._limit[slots] = self.limit_mps[:k]
        self._failed[:] = failed
        if self.sync_speed:
            self.chain.speed_mps[slots] = self.speed_mps[:k]
        self.chain.step(t_s, self._gap, self._lead, self._failed, self._limit)
        return self.chain.speed_mps[slots]


@dataclass
class LoopState:
    """What the step loop has recorded so far (kept if the loop raises)."""

    ended_by: str = "duration"
    rows: int = 0
    end_time_s: float | None = None
    contacts: list[dict] = field(default_factory=list)


@dataclass(frozen=True)
class FailurePlan:
    """The silent failure of the ego's sensor and when the session then ends.

    From ``time_s`` the controller's sensor fails; the session ends
    ``end_after_reaction_s`` after the driver's first brake press (``driver_brake``
    above ``brake_on``), but not before ``observe_s`` after the failure, and at the
    latest ``max_after_s`` after it.
    """

    time_s: float
    observe_s: float
    end_after_reaction_s: float
    max_after_s: float
    brake_on: float


def step_loop(
    bridge: SumoBridge,
    road,
    fleet: Fleet | None,
    n_rows: int,
    state: LoopState,
    failure: FailurePlan | None = None,
    stop: threading.Event | None = None,
    input_end_s: float | None = None,
    stop_on_contact: bool = False,
    progress: Callable[[float, float], None] | None = None,
) -> None:
    """The one step loop of every session (ring, open road, live, trace replay).

    Per step: the road's sensor reads what the equipped cars' chains need
    (``road.sense``), contacts of the watched cars (gap at most zero) are noted, the
    chain advances every equipped car and their speeds are set; then SUMO steps and
    the road seats cars that entered and frees those that left (``road.traffic``).
    Row ``k`` holds the state after ``k`` steps and the command for the next step.
    The session's ego is the fleet's first car: the failure (``failure``) acts on it.
    A set ``stop`` event ends the loop after the current step (``interrupted``); a
    pedal input that ends at ``input_end_s`` ends it there (``trace_end``); with
    ``stop_on_contact`` the first contact ends it (``collision``). A non-finite
    speed from the chain raises ``FloatingPointError``. ``progress(t_s, end_s)`` is
    called every :data:`PROGRESS_STEPS` steps.
    """
    reaction_s = None
    end_s = failure.time_s + failure.max_after_s if failure is not None else math.inf
    in_contact: set[str] = set()
    record = getattr(road, "record", None)
    for k in range(n_rows):
        if stop is not None and stop.is_set():
            state.ended_by = getattr(stop, "reason", "interrupted")
            return
        t = bridge.time_s()
        if input_end_s is not None and t > input_end_s + 1e-9:
            state.ended_by = "trace_end"
            return
        watched, gaps = road.sense(k, t, fleet)
        state.rows, state.end_time_s = k + 1, t
        if progress is not None and k % PROGRESS_STEPS == 0:
            progress(t, t + (n_rows - k) * bridge.step_length_s)
        if (gaps <= 0.0).any() or in_contact:
            touching = {v for v, g in zip(watched, gaps, strict=True) if g <= 0.0}
            for vid in sorted(touching - in_contact):
                gap = float(gaps[list(watched).index(vid)])
                state.contacts.append({"t_s": t, "vehicle": vid,
                                       "leader": road.leader_id(vid), "gap_m": gap})  # fmt: skip
            if touching - in_contact and stop_on_contact:
                state.ended_by = "collision"
                return
            in_contact = touching
        if fleet is not None and fleet.ids:
            failed = failure is not None and t >= failure.time_s - 1e-9
            speeds = fleet.command(t, failed)
            if record is not None:
                record(k, fleet, speeds, failed)
            if not np.isfinite(speeds).all():
                raise FloatingPointError(f"t = {t:.1f} s: the chain gave a non-finite speed")
            if failed:
                brake = float(fleet.chain.slots["driver_brake"][fleet.slot_of[fleet.ids[0]]])
                if reaction_s is None and brake > failure.brake_on:
                    reaction_s = t
                    end_s = max(failure.time_s + failure.observe_s,
                                t + failure.end_after_reaction_s)  # fmt: skip
                if t >= end_s - 1e-9:
                    state.ended_by = "takeover" if reaction_s is not None else "no_takeover"
                    return
            bridge.set_speeds(fleet.ids, speeds)
        if k + 1 < n_rows:
            road.traffic(fleet, *bridge.step())


def convert_fcd(
    fcd_file: Path,
    stem: Path,
    fmt: str,
    table: Callable[[pa.Table], pd.DataFrame | pa.Table | None],
    chunk_rows: int,
) -> Path:
    """SUMO's FCD Parquet -> ``stem.fmt``, ``chunk_rows`` FCD rows at a time.

    ``table`` turns a chunk of SUMO's FCD (columns named as SUMO names them,
    ``timestep_time, vehicle_id, vehicle_x`` ...) into trajectory rows (None: none); each chunk is
    one Parquet row group (or CSV append), so memory stays flat however long the run.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    stream = TableStream(stem, fmt)
    try:
        buf: list[pa.RecordBatch] = []
        held = 0
        batches = pq.ParquetFile(fcd_file).iter_batches(batch_size=chunk_rows)
        for batch in itertools.chain(batches, [None]):  # None: the end, flush the rest
            if batch is not None:
                buf.append(batch)
                held += batch.num_rows
            while held >= chunk_rows or (batch is None and held):
                whole = pa.Table.from_batches(buf)
                n = min(chunk_rows, held)
                part = whole.slice(0, n)
                buf, held = whole.slice(n).to_batches(), held - n
                rows = table(part)
                if rows is not None:
                    stream.write(rows)
        return stream.close()
    finally:
        stream.abort()
