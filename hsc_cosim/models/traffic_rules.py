"""The rules at a junction as SUMO's drivers keep them, for the equipped cars' sensor and
for counting who broke them (pure functions, no SUMO).

An equipped car keeps the speed limits ahead (:func:`approach_speed_mps`: SUMO's drivers
slow down for a lower limit before they reach it, a junction's turning speed among them),
and its sensor sees the stop line of the link ahead as a standing obstacle when
SUMO's own driver would stop there (:func:`stop_line_ahead`): a red light; a yellow light
the car can still stop for (SUMO's ``canBrakeBeforeStopLine`` in
``MSVehicle::planMoveInternal``: its brake gap at the larger of its ``decel`` and the
``tls.yellow.min-decel`` option, capped by its ``emergencyDecel``); a link SUMO does not
open to it now (a stop sign not yet waited at, a foe with right of way, a red light); the
end of a lane that does not continue its route. The controller then slows down for it as
for a standing leader, instead of being clamped by SUMO's safe speed at the line.

:func:`signal_passes` finds, in the recorded trajectories, every crossing of a stop line
controlled by a traffic light and the light's state then (red: ``r`` or red-yellow ``u``,
which SUMO does not open).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

RED_STATES = frozenset("ru")
"""Traffic-light states SUMO never opens (red, red-yellow)."""
YELLOW_STATES = frozenset("yY")
TLS_YELLOW_MIN_DECEL_MPS2 = 3.0
"""SUMO's ``tls.yellow.min-decel`` default: a driver brakes at least this hard for yellow."""


def brake_gap_m(speed_mps: float, decel_mps2: float, step_s: float) -> float:
    """Distance to stand still from ``speed_mps`` braking at ``decel_mps2`` (SUMO's Euler
    update: the speed drops by ``decel step`` each step, ``MSCFModel::brakeGapEuler``)."""
    drop = decel_mps2 * step_s
    if drop <= 0.0:
        return math.inf
    n = int(speed_mps / drop)
    return step_s * (n * speed_mps - drop * n * (n + 1) / 2.0)


def stop_decel_mps2(
    decel_mps2: float,
    emergency_decel_mps2: float,
    yellow_min_decel_mps2: float = TLS_YELLOW_MIN_DECEL_MPS2,
) -> float:
    """How hard SUMO's driver would brake for a yellow or red light: its ``decel``, or
    ``tls.yellow.min-decel`` if larger but not beyond its ``emergencyDecel``."""
    return max(min(yellow_min_decel_mps2, emergency_decel_mps2), decel_mps2)


STOP_STATES = frozenset("sw")
"""Stop signs (``s``) and all-way stops (``w``): SUMO opens them after a halt."""
HALTING_SPEED_MPS = 0.1
"""SUMO's halting speed: slower, a car stands (``SUMO_const_haltingSpeed``)."""
STOP_SIGN_WAIT_S = 1.0
"""SUMO's ``jmStopSignWait`` default: how long a car halts at a stop sign."""
STOP_SIGN_REACH_M = 10.0
"""A halt this near a stop sign's line counts as the halt there (our laws stop a few
metres short of a line; SUMO's drivers at it)."""


def stop_line_ahead(
    state: str,
    opened: bool,
    blocked: bool,
    distance_m: float,
    speed_mps: float,
    decel_mps2: float,
    stop_decel_mps2: float,
    step_s: float,
) -> bool:
    """Whether the car must stop at the stop line ``distance_m`` ahead (its front to the
    line) of a link in SUMO's link ``state`` that SUMO would (``opened``) or would not
    open to it were it there now, and on which a foe with right of way would be in its
    way (``blocked``, :func:`foe_blocks`).

    Yellow: only if the car can still stop before the line at ``stop_decel_mps2``
    (SUMO's drivers drive on otherwise); red or red-yellow: always (SUMO's driver brakes,
    hard if it must); a stop sign: until SUMO opens it (after a halt); a foe in the way
    of a stop sign's or any other link's car: while the car can still stop in comfort
    (at ``decel_mps2``; nearer, it has gone and SUMO's right of way takes care of the
    rest).
    """
    if state in YELLOW_STATES:
        return distance_m >= brake_gap_m(speed_mps, stop_decel_mps2, step_s)
    if state in RED_STATES:
        return True
    if state in STOP_STATES and not opened:
        return True
    return blocked and distance_m >= brake_gap_m(speed_mps, decel_mps2, step_s)


FOE_TIME_GAP_S = 1.0
"""SUMO's ``jmTimegapMinor`` default: the time a car yielding keeps clear of a foe."""


def time_to_cover_s(
    distance_m: float, speed_mps: float, accel_mps2: float, limit_mps: float
) -> float:
    """When a car at ``speed_mps`` that speeds up at ``accel_mps2`` to ``limit_mps`` has
    driven ``distance_m`` (0 for a distance behind it)."""
    if distance_m <= 0.0:
        return 0.0
    v, a = speed_mps, accel_mps2
    if v >= limit_mps or a <= 0.0:
        return distance_m / v if v > 0.0 else math.inf
    to_limit = (limit_mps * limit_mps - v * v) / (2.0 * a)
    if distance_m <= to_limit:
        return (math.sqrt(v * v + 2.0 * a * distance_m) - v) / a
    return (limit_mps - v) / a + (distance_m - to_limit) / limit_mps


def foe_blocks(
    ego_s: tuple[float, float],
    foe_m: tuple[float, float],
    foe_speed_mps: float,
    gap_s: float = FOE_TIME_GAP_S,
) -> bool:
    """Whether a foe with right of way blocks the car's way through a junction: the time
    it occupies the conflict area (``foe_m``: its distances to entering and to leaving
    it, at its speed) overlaps the car's passage (``ego_s``: when it would enter and
    leave the junction) or begins less than ``gap_s`` after it, or it is in the area now
    (as SUMO's foe check, ``MSLink::blockedByFoe``, keeps a minor link's cars clear: a
    foe gone before the car arrives does not block it)."""
    enter_m, leave_m = foe_m
    if leave_m <= 0.0:  # it has left
        return False
    if enter_m <= 0.0:  # it is in the conflict area
        return True
    if foe_speed_mps <= 0.0:  # it waits short of it
        return False
    return enter_m / foe_speed_mps < ego_s[1] + gap_s and leave_m / foe_speed_mps > ego_s[0]


def approach_speed_mps(limit_mps: float, distance_m: float, decel_mps2: float) -> float:
    """The highest speed from which a car braking at ``decel_mps2`` is down to a lower
    ``limit_mps`` ``distance_m`` ahead: ``sqrt(v_limit^2 + 2 b d)`` (SUMO's drivers slow
    so for a lower limit ahead, a junction's turning speed among them)."""
    return math.sqrt(limit_mps * limit_mps + 2.0 * decel_mps2 * max(distance_m, 0.0))


def link_table(
    links: Mapping[str, Sequence[Sequence[tuple[str, str, str]]]],
) -> dict[tuple[str, str], tuple[str, int]]:
    """``(from lane, next lane) -> (traffic light, link index)`` of every signalised link.

    ``links`` is each light's controlled links as SUMO lists them
    (``trafficlight.getControlledLinks``: per link index, ``(from, to, via)`` lanes). A
    car that crosses the stop line is next seen on the link's internal lane (``via``),
    or on its outgoing lane when the network has no internal lanes or the car passed
    the internal lane within one step: both pairs are keys.
    """
    table: dict[tuple[str, str], tuple[str, int]] = {}
    for tls, per_index in links.items():
        for index, connections in enumerate(per_index):
            for from_lane, to_lane, via_lane in connections:
                table[(from_lane, to_lane)] = (tls, index)
                if via_lane:
                    table[(from_lane, via_lane)] = (tls, index)
    return table


def state_at(changes: Sequence[tuple[float, str]], t_s: float) -> str:
    """A light's state at ``t_s`` from its ``(time_s, state)`` changes in time order
    (the first is its state at the start); "" before it."""
    times = [t for t, _ in changes]
    i = int(np.searchsorted(times, t_s + 1e-9, side="right")) - 1
    return changes[i][1] if i >= 0 else ""


def signal_passes(
    crossings: Sequence[tuple[str, str, float, bool]],
    table: Mapping[tuple[str, str], tuple[str, int]],
    states: Mapping[str, Sequence[tuple[float, str]]],
    after_s: float = -math.inf,
) -> dict[str, int]:
    """Stop-line crossings of signalised links, and those on red, plain and equipped
    cars apart.

    ``crossings`` are a car's moves ``(from lane, next lane, t_s, equipped)``: the first
    row ``t_s`` at which a car is on ``next lane`` after ``from lane``; the light's state
    then is the one of the step that moved it there (``states``: each light's changes,
    timed as the rows). Only crossings at or after ``after_s`` count.
    """
    out = dict.fromkeys(
        (
            "signal_passes",
            "red_light_passes",
            "equipped_signal_passes",
            "equipped_red_light_passes",
        ),
        0,
    )
    for from_lane, next_lane, t_s, equipped in crossings:
        link = table.get((from_lane, next_lane))
        if link is None or t_s < after_s:
            continue
        tls, index = link
        state = state_at(states.get(tls, ()), t_s)
        prefix = "equipped_" if equipped else ""
        out[prefix + "signal_passes"] += 1
        if index < len(state) and state[index] in RED_STATES:
            out[prefix + "red_light_passes"] += 1
    return out
