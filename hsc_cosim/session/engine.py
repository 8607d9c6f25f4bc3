"""The session engine: one step loop for every session.

:func:`step_loop` runs every session (the ring's ego, an open road's equipped cars, a
live pedal, a pedal trace): a road's sensor reads what the equipped cars' chains need
(:class:`hsc_cosim.session.ring_road.RingRoad`, :class:`hsc_cosim.session.open_road.OpenRoad`),
the chain (:mod:`hsc_cosim.models.chain`) advances them through the :class:`Fleet`, their
speeds are set, SUMO steps. How a session ends and what it writes:
:mod:`hsc_cosim.session.record`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hsc_cosim.models.chain import Chain, SingleCar
from hsc_cosim.sumo.bridge import SumoBridge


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
    attach: Callable[[object], None] | None = None
    """Called with the session's road once it is built (the scene stream reads it)."""
    progress: Callable[[float, float], None] | None = None
    """Called every :data:`PROGRESS_STEPS` steps with the simulated time and the end."""


PROGRESS_STEPS = 1000
"""Steps between two calls of a session's progress callback."""


class Fleet:
    """The equipped cars of a session: which SUMO car drives in which chain slot.

    The first ``len(ids)`` entries of ``gap_m``, ``leader_speed_mps``, ``limit_mps``
    and ``speed_mps`` are the sensor's readings of the cars in ``ids`` order; a
    road fills them each step (:meth:`RingRoad.sense`). ``car`` (the ring's ego) runs
    its one slot sub-step by sub-step with a pedal input and live callbacks.
    ``sync_speed``: the chain continues from SUMO's speed of each car (open roads,
    where SUMO may not realise a command: a lane end, yielding at a merge).
    ``track_limits``: a driver's desired speed follows the car's speed limit (a user's
    network, whose limits change along the way: the same share of the limit).
    """

    def __init__(
        self,
        chain: Chain,
        car: SingleCar | None = None,
        sync_speed: bool = False,
        track_limits: bool = False,
    ) -> None:
        n = chain.slots.shape[0]
        self.chain, self.car, self.sync_speed = chain, car, sync_speed
        self.track_limits = track_limits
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
        self._limit[slot] = np.nan  # a new car: no limit of its own yet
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
            self.speed_mps[0] = self.car.step(
                t_s, float(self.gap_m[0]), float(self.leader_speed_mps[0]), failed
            )
            return self.speed_mps[:1]
        slots = self._slots
        self._gap[slots], self._lead[slots] = self.gap_m[:k], self.leader_speed_mps[:k]
        if self.track_limits:
            self._follow_limits(slots, self.limit_mps[:k])
        self._limit[slots] = self.limit_mps[:k]
        self._failed[:] = failed
        if self.sync_speed:
            self.chain.speed_mps[slots] = self.speed_mps[:k]
        self.chain.step(t_s, self._gap, self._lead, self._failed, self._limit)
        return self.chain.speed_mps[slots]

    def _follow_limits(self, slots: np.ndarray, limit_mps: np.ndarray) -> None:
        """Scale each driver's desired speed (its floor and own value) by the change of its car's
        speed limit since the last step."""
        ratio = limit_mps / self._limit[slots]
        changed = np.isfinite(ratio) & (ratio != 1.0)
        if changed.any():
            moved, r = slots[changed], ratio[changed]
            for name in ("desired_speed_mps", "min_desired_speed_mps", "own_desired_speed_mps"):
                self.chain.slots[name][moved] *= r


class Road:
    """What a session's road does each step for the engine (:func:`step_loop`).

    A road reads its sensor (``sense(k, t_s, fleet)``: the watched cars and their gaps,
    the fleet's readings filled), may record the chain's row (``record``), seats and
    frees cars (``traffic``) and names a car's leader (``leader_id``). :meth:`step` and
    :meth:`command` are the engine's two calls; a road may do both in one (the ring's
    compiled step). ``sensed_k`` is the last row whose readings are in (a command that
    then fails still leaves that row recorded).
    """

    sensed_k = -1

    def step(
        self, k: int, t_s: float, fleet: Fleet | None, failed: bool
    ) -> tuple[Sequence[str], np.ndarray, np.ndarray | None]:
        """Sense row ``k``; unless a watched car is in contact (gap at most zero), also
        advance the fleet (:meth:`command`). Returns the watched cars, their gaps and the
        speeds to set (None: not commanded yet)."""
        watched, gaps = self.sense(k, t_s, fleet)
        if fleet is None or not fleet.ids or (gaps <= 0.0).any():
            return watched, gaps, None
        return watched, gaps, self.command(k, t_s, fleet, failed)

    def command(self, k: int, t_s: float, fleet: Fleet, failed: bool) -> np.ndarray:
        """Advance every equipped car one step, record row ``k``; return their speeds."""
        speeds = fleet.command(t_s, failed)
        record = getattr(self, "record", None)
        if record is not None:
            record(k, fleet, speeds, failed)
        return speeds

    def sense(self, k: int, t_s: float, fleet: Fleet | None) -> tuple[Sequence[str], np.ndarray]:
        raise NotImplementedError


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

    Per step, :meth:`Stepper.advance`: the road's sensor reads what the equipped cars'
    chains need and, unless a watched car is in contact, the chain advances every
    equipped car (``road.step``, one compiled call for the ring's synthetic ego);
    contacts (gap at most zero) are noted, the chain advances if it has not
    (``road.command``) and the speeds are set; then SUMO steps and the road seats cars
    that entered and frees those that left (``road.traffic``). Row ``k`` holds the
    state after ``k`` steps and the command for the next step. The session's ego is the
    fleet's first car: the failure (``failure``) acts on it. A set ``stop`` event ends
    the loop after the current step (``interrupted``); a pedal input that ends at
    ``input_end_s`` ends it there (``trace_end``); with ``stop_on_contact`` the first
    contact ends it (``collision``). A non-finite speed from the chain raises
    ``FloatingPointError``. ``progress(t_s, end_s)`` is called every
    :data:`PROGRESS_STEPS` steps.
    """
    stepper = Stepper(bridge, road, fleet, state, failure, stop_on_contact)
    for k in range(n_rows):
        if stop is not None and stop.is_set():
            state.ended_by = getattr(stop, "reason", "interrupted")
            return
        t = bridge.time_s()
        if input_end_s is not None and t > input_end_s + 1e-9:
            state.ended_by = "trace_end"
            return
        if progress is not None and k % PROGRESS_STEPS == 0:
            progress(t, t + (n_rows - k) * bridge.step_length_s)
        if not stepper.advance(k, t):
            return
        if k + 1 < n_rows:
            road.traffic(fleet, *bridge.step())


class Stepper:
    """One step of a session for the engine, whoever steps SUMO: :func:`step_loop`, or
    a researcher's own script through :class:`hsc_cosim.session.listener.EquippedCars`."""

    def __init__(
        self,
        bridge: SumoBridge,
        road,
        fleet: Fleet | None,
        state: LoopState,
        failure: FailurePlan | None = None,
        stop_on_contact: bool = False,
    ) -> None:
        self.bridge, self.road, self.fleet, self.state = bridge, road, fleet, state
        self.failure, self.stop_on_contact = failure, stop_on_contact
        self.reaction_s: float | None = None
        self.end_s = failure.time_s + failure.max_after_s if failure is not None else math.inf
        self.in_contact: set[str] = set()

    def advance(self, k: int, t: float) -> bool:
        """Sense row ``k`` at SUMO time ``t``, note contacts, command and set the equipped
        cars' speeds; False when the session ends here (``state.ended_by`` says why)."""
        road, fleet, state, failure = self.road, self.fleet, self.state, self.failure
        failed = failure is not None and t >= failure.time_s - 1e-9
        try:
            watched, gaps, speeds = road.step(k, t, fleet, failed)
        finally:
            if road.sensed_k == k:  # the readings are in, whatever the command did
                state.rows, state.end_time_s = k + 1, t
        in_contact = self.in_contact
        if in_contact or (speeds is None and (gaps <= 0.0).any()):  # commanded: no contact
            touching = {v for v, g in zip(watched, gaps, strict=True) if g <= 0.0}
            for vid in sorted(touching - in_contact):
                gap = float(gaps[list(watched).index(vid)])
                state.contacts.append(
                    {"t_s": t, "vehicle": vid, "leader": road.leader_id(vid), "gap_m": gap}
                )
            if touching - in_contact and self.stop_on_contact:
                state.ended_by = "collision"
                return False
            self.in_contact = touching
        if fleet is not None and fleet.ids:
            if speeds is None:
                speeds = road.command(k, t, fleet, failed)
            values = speeds.tolist()
            if not all(map(math.isfinite, values)):
                raise FloatingPointError(f"t = {t:.1f} s: the chain gave a non-finite speed")
            if failed:
                brake = float(fleet.chain.slots["driver_brake"][fleet.slot_of[fleet.ids[0]]])
                if self.reaction_s is None and brake > failure.brake_on:
                    self.reaction_s = t
                    self.end_s = max(
                        failure.time_s + failure.observe_s, t + failure.end_after_reaction_s
                    )
                if t >= self.end_s - 1e-9:
                    state.ended_by = "takeover" if self.reaction_s is not None else "no_takeover"
                    return False
            self.bridge.set_speeds(fleet.ids, values)
        return True
