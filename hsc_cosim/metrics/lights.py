"""The traffic lights of an open-road run, as its red-light counts read them (no SUMO).

``signals.json`` holds each light's links and state changes and, since the session watches
them at every step (:class:`hsc_cosim.sumo.signals.SignalWatch`), every car's move off a
signalised link's lane; a run written before that takes the moves from its every-step
trajectories (:class:`Moves`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa

from hsc_cosim.models.traffic_rules import link_table
from hsc_cosim.storage.atomic import numbers, read_json
from hsc_cosim.storage.rundir import listed


class Moves:
    """Every car's moves from a normal lane to another lane (its first row there), from
    trajectory batches in time order; only moves from ``from_lanes`` are kept."""

    def __init__(self, from_lanes: set[str]) -> None:
        self.from_lanes = from_lanes
        self.last: dict[str, str] = {}  # each car's lane in its latest row
        self.moves: list[tuple[str, str, float, bool]] = []

    def add(self, batch: pa.RecordBatch) -> None:
        import pyarrow.compute as pc

        if not self.from_lanes:
            return
        batch = batch.filter(pc.is_valid(batch["lane"]))
        if not batch.num_rows:
            return
        cars, lanes = pc.dictionary_encode(batch["veh_id"]), pc.dictionary_encode(batch["lane"])
        car_of = numbers(cars.indices)
        order = np.argsort(car_of, kind="stable")  # each car's rows together, in time order
        car, lane = car_of[order], numbers(lanes.indices)[order]
        t = numbers(batch["t_s"])[order]
        ego = numbers(batch["is_ego"])[order]
        names, lane_names = cars.dictionary.to_pylist(), lanes.dictionary.to_pylist()
        watched = np.array([n in self.from_lanes for n in lane_names], dtype=bool)
        first = np.r_[True, car[1:] != car[:-1]]
        for i in np.flatnonzero(
            ~first & np.r_[False, lane[1:] != lane[:-1]] & np.r_[False, watched[lane[:-1]]]
        ):
            self.moves.append(
                (lane_names[lane[i - 1]], lane_names[lane[i]], float(t[i]), bool(ego[i]))
            )
        for i in np.flatnonzero(first):  # a car's first row here: from its last one before
            before = self.last.get(names[car[i]])
            if before in self.from_lanes and before != lane_names[lane[i]]:
                self.moves.append((before, lane_names[lane[i]], float(t[i]), bool(ego[i])))
        for i in np.flatnonzero(np.r_[car[1:] != car[:-1], True]):
            self.last[names[car[i]]] = lane_names[lane[i]]


def signals_of(run_dir: Path, info: dict) -> tuple[dict, dict, list | None] | None:
    """The run's traffic lights (``signals.json``): the link table
    (:func:`hsc_cosim.models.traffic_rules.link_table`), each light's state changes and the
    cars' moves seen at every step (None in a run that did not write them: its moves come
    from its every-step trajectories); None on a network without lights (no file)."""
    if "signals.json" not in info.get("files", {}):
        return None
    data = read_json(listed(run_dir, "signals.json", info))
    states = {k: [(float(t), str(s)) for t, s in v] for k, v in data["states"].items()}
    crossings = data.get("crossings")
    if crossings is not None:
        crossings = [(str(a), str(b), float(t), bool(e)) for a, b, t, e in crossings]
    table = link_table(
        {k: [[tuple(c) for c in link] for link in v] for k, v in data["links"].items()}
    )
    return table, states, crossings
