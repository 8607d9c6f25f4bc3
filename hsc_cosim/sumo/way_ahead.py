"""What a car keeps ahead on its way, as SUMO's drivers do, from what SUMO reports of it.

:mod:`hsc_cosim.sumo.bridge` reads a car's links, lanes and junction foes from SUMO;
:class:`WayAhead` decides from them, without SUMO, where the car must stop and how fast it
may go (the rules themselves: :mod:`hsc_cosim.models.traffic_rules`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from hsc_cosim.models.traffic_rules import (
    HALTING_SPEED_MPS,
    RED_STATES,
    STOP_SIGN_REACH_M,
    STOP_SIGN_WAIT_S,
    STOP_STATES,
    YELLOW_STATES,
    approach_speed_mps,
    foe_blocks,
    stop_line_ahead,
    time_to_cover_s,
)

Lane = tuple[float, float, frozenset[str]]
"""A lane's length, speed limit and the lanes its links lead to."""

Car = tuple[float, float, float, float, float, float]
"""A car's decel, stop decel, top speed, speed factor, accel and length (its vType's)."""


class WayAhead:
    """The stop line and the speed limit ahead of each car (:meth:`stop_and_limit`).

    ``lane_of`` reads a lane (:data:`Lane`), ``foes_of(vid, within_m)`` SUMO's
    ``getJunctionFoes`` and ``speed_of`` a car's speed; ``halts`` remembers each car's halt
    at a stop sign (its lane and since when).
    """

    def __init__(
        self,
        step_length_s: float,
        lane_of: Callable[[str], Lane],
        foes_of: Callable[[str, float], Sequence[tuple]],
        speed_of: Callable[[str], float],
    ) -> None:
        self.step_length_s = step_length_s
        self.lane_of, self.foes_of, self.speed_of = lane_of, foes_of, speed_of
        self.halts: dict[str, tuple[str, float]] = {}  # lane of a stop sign, halted since

    def clear(
        self, lane: str, position_m: float, decel_mps2: float, gap_m: float, limit_mps: float
    ) -> bool:
        """Whether the end of ``lane`` lies beyond both ``gap_m`` and where a lower limit
        could matter (:meth:`stop_and_limit`'s horizon, ``limit^2 / decel``): then no stop
        line, lane end or limit ahead changes the car's gap or limit, whatever its links."""
        seen_m = self.lane_of(lane)[0] - position_m
        return seen_m > max(gap_m, limit_mps * limit_mps / decel_mps2)

    def stop_and_limit(
        self,
        vid: str,
        lane: str,
        position_m: float,
        links: Sequence[tuple],
        car: Car,
        speed_mps: float,
        gap_m: float,
        limit_mps: float,
        t_s: float,
    ) -> tuple[float, float]:
        """The distance to the first stop line nearer than ``gap_m`` where SUMO's driver
        would stop now (red and yellow lights, stop signs, foes with right of way in its
        way), or to the end of ``lane`` (``position_m`` on it) when it does not lead on along
        the route's ``links`` (SUMO's ``getNextLinks``), ``inf`` if none; and ``limit_mps``
        lowered for the limits ahead, the junctions' turning speeds among them, braking at
        half its ``decel`` (:func:`hsc_cosim.models.traffic_rules.approach_speed_mps`).
        """
        length, _, leads_to = self.lane_of(lane)
        seen = length - position_m
        decel, stop_decel, top_mps, factor, accel, length_m = car
        horizon = limit_mps * limit_mps / decel  # where a lower limit can matter (b/2)
        stop, step, foes = math.inf, self.step_length_s, None
        for k, (to_lane, prio, opened, _, via, state, _, link_m) in enumerate(links):
            if k == 0 and to_lane not in leads_to:  # the route goes on from another lane
                return min(seen, gap_m), limit_mps
            if k == 0 and state in STOP_STATES:
                opened = opened or self.halted(vid, lane, seen, speed_mps, t_s)
            if stop == math.inf and seen < gap_m:
                blocked = False
                if not prio and state not in RED_STATES and state not in YELLOW_STATES:
                    if foes is None:  # the junctions' foes within the look-ahead
                        foes = self.foes_of(vid, gap_m)
                    passage = (seen, seen + link_m + length_m)
                    blocked = self.blocked(via, passage, speed_mps, accel, limit_mps, foes)
                if stop_line_ahead(
                    state, opened, blocked, seen, speed_mps, decel, stop_decel, step
                ):
                    stop = seen
            for ahead_lane, at_m in ((via, seen), (to_lane, seen + link_m)):
                if ahead_lane:
                    v = min(top_mps, self.lane_of(ahead_lane)[1] * factor)
                    if v < limit_mps:
                        limit_mps = min(limit_mps, approach_speed_mps(v, at_m, 0.5 * decel))
            seen += link_m + self.lane_of(to_lane)[0]
            if seen > max(gap_m, horizon):
                break
        return stop, limit_mps

    def halted(self, vid: str, lane: str, seen_m: float, speed_mps: float, t_s: float) -> bool:
        """Whether ``vid`` has halted at the stop sign at the end of ``lane`` (at most
        :data:`~hsc_cosim.models.traffic_rules.STOP_SIGN_REACH_M` short of the line, for
        :data:`~hsc_cosim.models.traffic_rules.STOP_SIGN_WAIT_S`): then it need not halt there
        again, as SUMO remembers a halt (``myHaveStoppedFor``), however it creeps on."""
        lane_was, since = self.halts.get(vid, ("", math.inf))
        if lane_was != lane:
            since = math.inf
        if speed_mps < HALTING_SPEED_MPS and seen_m <= STOP_SIGN_REACH_M:
            since = min(since, t_s)
        self.halts[vid] = (lane, since)
        return t_s - since >= STOP_SIGN_WAIT_S - 1e-9

    def blocked(
        self,
        via: str,
        passage_m: tuple[float, float],
        speed_mps: float,
        accel_mps2: float,
        limit_mps: float,
        foes: Sequence[tuple],
    ) -> bool:
        """Whether a foe the car must yield to on the junction of ``via`` is in its way
        (:func:`hsc_cosim.models.traffic_rules.foe_blocks`): ``foes`` from ``getJunctionFoes``;
        the car, speeding up from ``speed_mps``, enters the junction and has left it
        after ``passage_m`` (SUMO's link times: a foe must keep clear of the whole
        passage)."""
        here = junction(via)
        mine = [f for f in foes if f[7] and junction(f[5]) == here]
        if not mine:
            return False
        accel = accel_mps2 if speed_mps < 1.0 else 0.0  # moving: it keeps its speed
        ego = tuple(time_to_cover_s(d, max(speed_mps, 1e-3), accel, limit_mps) for d in passage_m)
        return any(foe_blocks(ego, (f[2], f[4]), self.speed_of(f[0])) for f in mine)


def junction(internal_lane: str) -> str:
    """The junction of an internal lane (``:<junction>_<link>_<lane>``)."""
    return internal_lane.rsplit("_", 2)[0]
