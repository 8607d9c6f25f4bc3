"""Metrics from a run's files (no SUMO): the ring's (the paper's section IV), an open road's
and a network's, the trajectory geometry they share, and their registry."""

from __future__ import annotations

from pathlib import Path


def run_metrics(run_dir: Path, info: dict) -> dict:
    """The metrics of a run from its files and its ``run.json`` content ``info``: the
    ring's or an open road's, by the run's kind (the metrics' one dispatch on
    :data:`hsc_cosim.scenario.kinds.KINDS`)."""
    from hsc_cosim.scenario.kinds import KINDS

    kind = KINDS.get(str(info.get("kind", "ring")))
    if kind is not None and kind.open_road:
        from hsc_cosim.metrics.open_road import open_road_metrics

        return open_road_metrics(run_dir, info)
    from hsc_cosim.metrics.ring import compute_metrics

    return compute_metrics(run_dir, info)
