"""The traffic lights of a run and the cars' moves over their stop lines, step by step.

:mod:`hsc_cosim.sumo.bridge` reads the lights' states and the lanes' cars from SUMO after
each step; :class:`SignalWatch` keeps what the red-light counts need
(:func:`hsc_cosim.models.traffic_rules.signal_passes`), at every step whatever the run
records of its trajectories.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence


class SignalWatch:
    """Each light's state changes and every car's move off a signalised link's lane.

    ``links`` are each light's controlled links (per link index, ``[from, to, via]``
    lanes, as ``trafficlight.getControlledLinks``), watched from ``t_s`` on. SUMO is read
    through ``state_of(tls)``, ``cars_on(lane)`` (the cars on a lane) and
    ``lane_of(vid)`` ("" off the road; ``gone`` raised once the car left the simulation).
    """

    def __init__(
        self,
        links: dict[str, list[list[list[str]]]],
        t_s: float,
        state_of: Callable[[str], str],
        cars_on: Callable[[str], Sequence[str]],
        lane_of: Callable[[str], str],
        gone: type[Exception],
    ) -> None:
        self.links = links
        self.states = {tls: [(t_s, state_of(tls))] for tls in links}
        """Each light's ``(SUMO's time, state)`` at each change, timed as the rows of a
        step: the state the step's moves saw."""
        self.crossings: list[tuple[str, str, float, str]] = []
        """Every move ``(from lane, next lane, SUMO's time, car)`` off a link's incoming
        lane, timed as :attr:`states`: what an every-step FCD shows of it."""
        self.from_lanes = tuple(sorted({c[0] for per in links.values() for k in per for c in k}))
        self._sumo = state_of, cars_on, lane_of, gone
        self._on = [cars_on(lane) for lane in self.from_lanes]  # who is on each of them
        self._off_road: dict[str, str] = {}  # cars that left one while off the road

    def read(self, t_s: float) -> None:
        """After the step that ends at ``t_s``: the lights that changed and the cars that
        left an incoming lane. A car off the road (a teleport) is placed where it comes
        back; one that left the simulation made no move."""
        state_of, cars_on, lane_of, gone = self._sumo
        for tls, changes in self.states.items():
            state = state_of(tls)
            if state != changes[-1][1]:
                changes.append((t_s, state))
        left = list(self._off_road.items())
        self._off_road = {}
        before, self._on = self._on, [cars_on(lane) for lane in self.from_lanes]
        for lane, was, ids in zip(self.from_lanes, before, self._on, strict=True):
            if was and was != ids:  # a queue that did not change: nobody left it
                left += [(vid, lane) for vid in was if vid not in ids]
        for vid, lane in left:
            try:
                where = lane_of(vid)
            except gone:
                continue
            if not where:
                self._off_road[vid] = lane
            elif where != lane:
                self.crossings.append((lane, where, t_s, vid))
