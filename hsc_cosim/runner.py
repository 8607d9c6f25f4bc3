"""One session: build the ring and traffic, run the step loop, write the run directory."""

from __future__ import annotations

import math
import platform
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.metrics import compute_metrics
from hsc_cosim import __version__
from hsc_cosim.chain import Chain, SingleCar
from hsc_cosim.config import CONDITIONS, Scenario
from hsc_cosim.demand import EGO_ID, write_routes
from hsc_cosim.driver import participant
from hsc_cosim.pedal_sources import PedalInput
from hsc_cosim.sumo_bridge import SumoBridge, sumo_version
from hsc_cosim.trajectory import Recorder, TableStream, leader_of, write_json, write_table
from sumo_net.ring import build_ring


@dataclass
class SessionHooks:
    """What a live session adds to a run: a per-sub-step callback, a stop request, a GUI.

    ``info(chain)`` returns a dict stored as ``run.json``'s ``live`` entry.
    """

    on_substep: Callable[[SingleCar, float, float], None] | None = None
    stop: threading.Event | None = None
    info: Callable[[SingleCar], dict] | None = None
    gui: bool = False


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


def default_out_dir(scn: Scenario, condition: str) -> Path:
    return Path("results") / f"{scn.name}-{condition}-{scn.seed}"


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


def run_session(
    scn: Scenario,
    condition: str | None = None,
    out_dir: Path | None = None,
    fmt: str = "parquet",
    pedal_input: PedalInput | None = None,
    hooks: SessionHooks | None = None,
) -> RunResult:
    """Run one session and write ``trajectories``, ``ego``, ``run.json``, ``metrics.json``.

    Parameters
    ----------
    scn : Scenario
        The validated scenario.
    condition : str, optional
        ``idm`` (the ego is one more SUMO car) or ``automated``; default the scenario's.
    out_dir : Path, optional
        Run directory; default ``results/<scenario>-<condition>-<seed>``.
    fmt : {"parquet", "csv"}
        Table format.
    pedal_input : PedalInput, optional
        Replaces the participant's foot (a trace, a live pedal; the loop is unchanged).
    hooks : SessionHooks, optional
        Live sessions: per-sub-step callback, stop request (the run then ends with
        everything so far written and ``run.json`` marked interrupted), sumo-gui.
    """
    hooks = hooks or SessionHooks()
    condition = condition or scn.condition
    out = Path(out_dir) if out_dir is not None else default_out_dir(scn, condition)
    sumo_dir = out / "sumo"
    sumo_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("run.json", "metrics.json"):
        (out / stale).unlink(missing_ok=True)
    wall0 = time.perf_counter()

    net = scn.network
    ring = build_ring(
        sumo_dir, net.radius_m, net.lanes, net.speed_limit_mps, net.lane_width_m, net.arc_points
    )
    rng = np.random.default_rng(scn.seed)
    sumo_ego = condition == "idm"
    placement = write_routes(scn, ring, sumo_dir / "ring.rou.xml", rng, ego_is_sumo=sumo_ego)
    chain = None
    if not sumo_ego:
        chain = make_ego(scn, condition, pedal_input, hooks.on_substep)
    failure_s = scn.failure.time_s if scn.failure_in(condition) else None

    bridge = SumoBridge(
        ring,
        sumo_dir / "ring.rou.xml",
        placement.veh_ids,
        scn.step_length_s,
        scn.seed,
        sumo_dir / "sumo.log",
        sumo_controlled_ego=sumo_ego,
        ego_id=EGO_ID,
        gui=hooks.gui,
    )
    stream = TableStream(out / "trajectories", fmt)
    lengths = bridge.lengths_m

    def flush(r: Recorder) -> None:
        stream.write(r.trajectories(placement.veh_ids, 0, lengths, ring.length_m))

    try:
        rec, ended_by, contacts = step_loop(
            scn, bridge, chain, ring.length_m, failure_s, hooks.stop,
            scn.output.chunk_steps or None, flush,
        )  # fmt: skip
        teleports = bridge.teleports
        sumo_collisions = bridge.sumo_collisions
        flush(rec)
        stream.close()
    except BaseException:
        stream.abort()
        raise
    finally:
        bridge.close()
    write_table(rec.ego_table(), out / "ego", fmt)
    run_info = {
        "scenario": scn.model_dump(mode="json"),
        "condition": condition,
        "seed": scn.seed,
        "participant": None if sumo_ego else scn.participant,
        "population_seed": None if sumo_ego else scn.population.seed,
        "pedal_source": None
        if chain is None
        else (
            type(pedal_input).__name__
            if pedal_input is not None
            else ("SupervisedAutomation" if condition == "automated" else "SyntheticDriver")
        ),
        "failure_time_s": failure_s,
        "format": fmt,
        "step_length_s": scn.step_length_s,
        "substep_s": scn.substep_s,
        "ring_length_m": ring.length_m,
        "vehicles": list(placement.veh_ids),
        "ego_id": EGO_ID,
        "steps": rec.rows,
        "end_time_s": float(rec.ego["t_s"][rec.rows - 1]),
        "ended_by": ended_by,
        "ego_contacts": contacts,
        "sumo_collisions": [{"t_s": t, "collider": a, "victim": b} for t, a, b in sumo_collisions],
        "teleports": teleports,
        "versions": {
            "hsc_cosim": __version__,
            "sumo": sumo_version(),
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        "wall_time_s": time.perf_counter() - wall0,
        "interrupted": ended_by == "interrupted",
    }
    if hooks.info is not None and chain is not None:
        run_info["live"] = hooks.info(chain)
    metrics = compute_metrics(out, run_info)
    run_info["collisions"] = metrics["collisions"]
    write_json(metrics, out / "metrics.json")
    write_json(run_info, out / "run.json")
    return RunResult(out, run_info, metrics)


def step_loop(
    scn: Scenario,
    bridge: SumoBridge,
    chain: SingleCar | None,
    loop_m: float,
    failure_s: float | None = None,
    stop: threading.Event | None = None,
    chunk_rows: int | None = None,
    flush: Callable[[Recorder], None] | None = None,
) -> tuple[Recorder, str, list[dict]]:
    """The step loop; ``chain`` None lets SUMO drive the ego.

    Row ``k`` holds the state after ``k`` steps and the ego's command for the next step.
    With a ``failure_s``, the controller's sensor fails from then on and the session
    ends ``end_after_reaction_s`` after the driver's first brake press, but not before
    ``observe_s`` after the failure, and at the latest ``max_after_s`` after it.
    A set ``stop`` event ends the loop after the current step (``interrupted``). With
    ``chunk_rows``, every full chunk of the cars' rows is handed to ``flush`` (which
    writes it) and the recorder starts the next; the last, partial chunk is the caller's.
    """
    fc = scn.failure
    n_rows = scn.n_steps
    reaction_s = None
    end_s = math.inf
    if failure_s is not None:
        end_s = failure_s + fc.max_after_s
        n_rows = max(n_rows, round(end_s / scn.step_length_s) + 1)
    brake_on = scn.metrics.brake_threshold_frac
    n_veh = len(bridge.veh_ids)
    rec = Recorder(n_rows, n_veh, chunk_rows if flush is not None else None)
    ego = rec.ego
    lengths = bridge.lengths_m
    ego_idx = 0  # the placement lists the ego first
    contacts: list[dict] = []
    in_contact = False
    ended_by = "duration"
    for k in range(n_rows):
        if stop is not None and stop.is_set():
            ended_by = "interrupted"
            break
        if k - rec.start == rec.capacity:
            flush(rec)
            rec.next_chunk()
        i = k - rec.start
        t = bridge.time_s()
        rec.t_s[i] = t
        bridge.read(rec.dist_m[i], rec.x_m[i], rec.y_m[i], rec.speed_mps[i], rec.accel_mps2[i])
        ring = bridge.ring_position_m(rec.dist_m[i])
        rec.ring_m[i] = ring
        gap, j = leader_of(ring, lengths, loop_m, ego_idx)
        v_lead = float(rec.speed_mps[i, j])
        ego["t_s"][k] = t
        ego["gap_m"][k] = gap
        ego["leader_speed_mps"][k] = v_lead
        ego["speed_mps"][k] = rec.speed_mps[i, ego_idx]
        ego["accel_mps2"][k] = rec.accel_mps2[i, ego_idx]
        rec.rows = k + 1
        if gap <= 0.0 and not in_contact:
            contacts.append({"t_s": t, "leader": bridge.veh_ids[j], "gap_m": gap})
            if scn.collision_action == "stop":
                ended_by = "collision"
                break
        in_contact = gap <= 0.0
        if chain is not None:
            failed = failure_s is not None and t >= failure_s - 1e-9
            v = chain.step(t, gap, v_lead, failed)
            s = chain.s
            for name in CHAIN_COLUMNS:
                ego[name][k] = s[name]
            ego["applied_speed_mps"][k] = v
            if failed:
                ego["failure"][k] = 1.0
                if reaction_s is None and s["driver_brake"] > brake_on:
                    reaction_s = t
                    end_s = max(failure_s + fc.observe_s, t + fc.end_after_reaction_s)
                if t >= end_s - 1e-9:
                    ended_by = "takeover" if reaction_s is not None else "no_takeover"
                    break
            bridge.set_ego_speed(v)
        if k + 1 < n_rows:
            bridge.step()
    return rec, ended_by, contacts
