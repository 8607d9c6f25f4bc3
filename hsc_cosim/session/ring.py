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

from hsc_cosim.models.chain import Chain, SingleCar
from hsc_cosim.models.driver import participant
from hsc_cosim.models.pedal_sources import PedalInput
from hsc_cosim.models.slots import SUPERVISED
from hsc_cosim.scenario.conditions import CONDITIONS, ring_stream
from hsc_cosim.scenario.schema import RingScenario, ScenarioError
from hsc_cosim.session.engine import FailurePlan, Fleet, LoopState, SessionHooks, step_loop
from hsc_cosim.session.naming import default_out_dir
from hsc_cosim.session.record import RunRecord, RunResult, network_entry
from hsc_cosim.session.ring_road import (
    EGO_ROW,
    RingRoad,
    chain_args,
    drive_ring,
    observe_ring,
    ring_step,
    sense_ring,
)
from hsc_cosim.storage.atomic import FORMATS, write_table
from hsc_cosim.storage.rundir import RUN_TREE, claimed
from hsc_cosim.sumo.bridge import SPEED_MODE_EXACT, SumoBridge
from hsc_cosim.sumo.launch import sumo_path
from hsc_cosim.sumo.routes import EGO_ID, Placement, write_routes
from hsc_cosim.sumo_net.ring import RingNetwork, build_ring

if TYPE_CHECKING:  # pyarrow is imported after the loop (start-up stays short)
    pass


EGO_TYPE = "t_ego"  # the ego's vType in the ring's routes (hsc_cosim.sumo.routes)


def sumo_seed(scn: RingScenario) -> int:
    """SUMO's ``--seed`` (per-step noise of models that have it, e.g. EIDM's errors).

    Like the cars' draws (each car's desired speed and acceleration, from the generator
    seeded by ``(seed, participant)``), it comes from the seed and the participant: every
    participant meets other traffic, the same in each of their conditions (a paired
    design), and one scenario, seed and participant give identical files.
    """
    return int(np.random.SeedSequence([scn.seed, scn.participant]).generate_state(1)[0] >> 1)


def session_rng(scn: RingScenario, condition: str) -> np.random.Generator:
    """Within-session randomness of the driver: fixed by population seed, participant,
    scenario seed and condition, so a session is reproducible and conditions differ."""
    key = [scn.population.seed, scn.participant, scn.seed, ring_stream(condition)]
    return np.random.default_rng(key)


def make_ego(
    scn: RingScenario,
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


def session_rows(scn: RingScenario, failure_s: float | None) -> int:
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
    scn: RingScenario,
    condition: str | None = None,
    out_dir: Path | None = None,
    *,
    fmt: str = "parquet",
    pedal_input: PedalInput | None = None,
    hooks: SessionHooks | None = None,
    force: bool = False,
    overrides: Sequence[str] = (),
) -> RunResult:
    """Run one session and write ``trajectories``, ``ego``, ``metrics.json``, ``run.json``.

    Parameters
    ----------
    scn : RingScenario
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
    if scn.output.keep == "metrics" and driver_kind(condition, pedal_input) == "live":
        raise ScenarioError(
            "output.keep: metrics would discard a person's drive: a session on a live pedal "
            "keeps every file (output.keep: all)"
        )
    out = Path(out_dir) if out_dir is not None else default_out_dir(scn, condition)
    sumo_path(out)
    with claimed(out, RUN_TREE, force, "run"):
        return _run(scn, condition, out, fmt, pedal_input, hooks, tuple(overrides))


def _record(
    scn: RingScenario,
    condition: str,
    out: Path,
    fmt: str,
    pedal_input: PedalInput | None,
    overrides: tuple[str, ...],
    failure_s: float | None,
) -> RunRecord:
    """The ring session's ``run.json`` record, with what is known before it runs."""
    sumo_ego = not CONDITIONS[condition].participant
    return RunRecord(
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


def _run(
    scn: RingScenario,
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
    record = _record(scn, condition, out, fmt, pedal_input, overrides, failure_s)
    state = LoopState()
    road: RingRoad | None = None
    car = None
    with record.running():
        ring, placement = _build(scn, sumo_dir, out, record.info, sumo_ego)
        fleet = None
        if not sumo_ego:
            car = make_ego(scn, condition, pedal_input, hooks.on_substep)
            fleet = Fleet(car.chain, car)
        bridge = ring_bridge(scn, ring, sumo_dir, sumo_ego, hooks.gui)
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
        extra = {"live": hooks.info(car)} if hooks.info is not None and car is not None else {}
        if car is not None and car.s["kind"] == SUPERVISED:  # the automated condition
            taken = bool(car.s["intervened"])  # the supervising participant took over
            extra["takeover_s"] = float(car.s["intervene_s"]) if taken else None
        from hsc_cosim.metrics.ring import compute_metrics

        return record.finish(
            state.ended_by if road is not None else "error",
            compute_metrics,
            steps=state.rows,
            end_time_s=state.end_time_s,
            ego_contacts=state.contacts,
            **extra,
        )


def _build(
    scn: RingScenario, sumo_dir: Path, out: Path, info: dict, sumo_ego: bool
) -> tuple[RingNetwork, Placement]:
    """The ring's network and routes in ``sumo_dir`` (``info`` gets the ring's length, the
    network and the cars)."""
    ring, placement = ring_files(scn, sumo_dir, sumo_ego)
    info["ring_length_m"] = ring.length_m
    info["network"] = network_entry(out, ring.net_file)
    info["vehicles"] = list(placement.veh_ids)
    return ring, placement


def ring_files(
    scn: RingScenario, sumo_dir: Path, sumo_ego: bool, ring: RingNetwork | None = None
) -> tuple[RingNetwork, Placement]:
    """The ring's network (built unless ``ring`` is given) and its routes in ``sumo_dir``:
    the cars placed and drawn from the scenario's seed and participant (see
    :func:`sumo_seed`)."""
    net = scn.network
    if ring is None:
        ring = build_ring(
            sumo_dir, net.radius_m, net.lanes, net.speed_limit_mps, net.lane_width_m, net.arc_points
        )
    rng = np.random.default_rng([scn.seed, scn.participant])
    placement = write_routes(scn, ring, sumo_dir / "ring.rou.xml", rng, ego_is_sumo=sumo_ego)
    return ring, placement


def ring_bridge(
    scn: RingScenario, ring: RingNetwork, sumo_dir: Path, sumo_ego: bool, gui: bool = False
) -> SumoBridge:
    """SUMO started on the ring's files in ``sumo_dir`` (:func:`ring_files`), the ego in
    speed mode 32 (our chain's speeds applied as given) unless SUMO drives it."""
    return SumoBridge(
        ring.net_file,
        sumo_dir / "ring.rou.xml",
        scn.step_length_s,
        sumo_seed(scn),
        sumo_dir / "sumo.log",
        None,
        equipped_type="" if sumo_ego else EGO_TYPE,
        speed_mode=SPEED_MODE_EXACT,
        gui=gui,
    )


def _drive(
    scn: RingScenario,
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


def sample_ring_args() -> list[tuple[object, tuple]]:
    """Arguments of the default ring's kernels (:func:`ring_step`, :func:`sense_ring`,
    :func:`drive_ring`), from which :func:`hsc_cosim.aot.build` compiles them ahead of
    time."""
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
    chain = chain_args(make_ego(RingScenario(), "haptic"))
    return [
        (sense_ring, (1, 0.1, *sensor)),
        (ring_step, (1, 0.1, False, *sensor, *chain)),
        (drive_ring, (1, 0.1, False, ego, *chain)),
        (observe_ring, (1, 0.1, *sensor, 0.1, np.zeros(5))),
    ]
