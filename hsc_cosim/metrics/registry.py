"""Every metric a session's ``metrics.json`` holds: one entry each, read by every report.

An entry (:class:`Metric`) says what the metric is (key, label, unit, a one-line
definition and the source it follows), what it can take (``scale`` and ``bounds``: the
reports truncate intervals to them), on which scenario kinds it is measured, and where the
reports show it (``tables``, ``figure``, the paper's comparisons ``compared`` and counts
``paper_counts``). :mod:`hsc_cosim.analysis.report`, :mod:`~hsc_cosim.analysis.stats`,
:mod:`~hsc_cosim.analysis.pooled`, :mod:`~hsc_cosim.analysis.open_road_report`, the box
plots and the study's file list (:data:`hsc_cosim.studies.plan.FIGURES`) read it.
Definitions are format strings over the scenario's ``metrics`` settings (the ring's also
``observe_s``, the failure's, and ``cars``).

A new metric is two steps: compute it under its key in :mod:`hsc_cosim.metrics.ring`
(``compute_metrics`` and ``METRIC_KEYS``) or :mod:`~hsc_cosim.metrics.open_road`, then
add its :class:`Metric` to ``_RING_METRICS`` or ``_OPEN_ROAD_METRICS`` below. Its
``tables`` put it in the reports (``SUMMARY``: the ring's tables and definitions;
``POOLED``; ``TRAFFIC``, ``SAFETY``, ``CHANGE``: the open road's, each with a figure
``figures/<figure>.png``), ``compared`` in the paper's paired tests, and ``--expect`` may
name it. ``tests/test_metrics_registry.py`` checks that the registry and the computations
name the same keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

from hsc_cosim.metrics.stern import STERN_METRICS
from hsc_cosim.scenario.conditions import FAILURE_CONDITIONS, PAPER_CONDITIONS

Scale = Literal["continuous", "count", "flag"]
"""``continuous``: a quantity (t intervals; the paper's paired t-test); ``count``: events
in a session (on open roads an exact Poisson interval of the total); ``flag``: yes or no
per session (counted; McNemar's test)."""

RING, HIGHWAY, SUMOCFG = "ring", "highway", "sumocfg"
OPEN_ROAD = (HIGHWAY, SUMOCFG)

SUMMARY = "summary"
"""The ring report's tables per condition (and its comparison with another study, its grid
tables and its definitions)."""
POOLED = "pooled"
"""The pooled analysis of several populations (``pooled.csv``)."""
TRAFFIC, SAFETY, CHANGE = "traffic", "safety", "change"
"""The open-road report's tables: traffic, safety (counts per session) and the change
against 0 % paired by seed."""

NOT_NEGATIVE = (0.0, math.inf)
SHARE = (0.0, 1.0)
UNBOUNDED = (-math.inf, math.inf)


@dataclass(frozen=True)
class Metric:
    """One metric: what it is, what it can take and where the reports show it.

    ``key`` is its name in ``metrics.json`` (a ``negates`` event is derived from that flag
    by the analysis: ``jam_not_dissipated`` from ``jam_dissipated``). ``label`` and
    ``unit`` make its heading; ``definition`` is printed by the reports, ``source`` is
    where it comes from (the ring report's header cites the paper's section IV for all
    of its metrics). ``figure`` names the report figure that draws it (on open roads one
    per metric, ``figures/<key>.png``).
    """

    key: str
    label: str
    unit: str
    definition: str
    source: str
    kinds: tuple[str, ...]
    scale: Scale = "continuous"
    bounds: tuple[float, float] = NOT_NEGATIVE
    figure: str | None = None
    tables: tuple[str, ...] = ()
    compared: tuple[str, ...] = ()
    paper_counts: tuple[tuple[str, int], ...] = ()
    paper_ordered: bool = False
    negates: str | None = None

    @property
    def heading(self) -> str:
        """The label with its unit, as the tables and axes print it: ``speed std [m/s]``."""
        return f"{self.label} [{self.unit}]" if self.unit else self.label


def _count(key: str, label: str, definition: str, source: str, kinds: tuple[str, ...], **kw):
    """A count of events in a session (never below zero)."""
    return Metric(key, label, "per session", definition, source, kinds, "count", **kw)


def _after_failure(m: Metric) -> Metric:
    """``m`` counted from the silent failure on (with ``failure.enabled``)."""
    return replace(
        m,
        key=f"{m.key}_after_failure",
        label=f"{m.label} after the failure",
        definition=f"{m.definition.rstrip('.')}, from the silent failure on (with "
        "`failure.enabled`)",
        figure=f"{m.key}_after_failure" if m.figure else None,
    )


def _of_groups(m: Metric) -> tuple[Metric, Metric]:
    """``m`` of plain cars and of equipped cars apart (a configuration's network)."""
    return tuple(
        replace(
            m,
            key=f"{group}_{m.key}",
            label=f"{m.label} of {group} cars",
            definition=f"`{m.key}` of the {group} cars only",
            kinds=(SUMOCFG,),
            figure=None,
            tables=(),
        )
        for group in ("plain", "equipped")
    )


_RING_PAPER = dict(kinds=(RING,), compared=PAPER_CONDITIONS)
_BOX = dict(figure="boxplots", tables=(SUMMARY, POOLED))
_RING_METRICS = (
    Metric(
        "ego_speed_std_mps",
        "ego speed std",
        "m/s",
        "standard deviation of the ego's speed over the window",
        "paper IV",
        **_RING_PAPER,
        **_BOX,
        paper_ordered=True,
    ),
    Metric(
        "braking_instances",
        "braking instances",
        "-",
        "brake presses: rising edges of the brake pedal above "
        "{brake_threshold_frac:g} of its travel in the window",
        "paper IV (none for the idm ego, which has no pedals)",
        scale="count",
        **_RING_PAPER,
        **_BOX,
    ),
    Metric(
        "platoon_speed_std_mps",
        "platoon speed std",
        "m/s",
        "mean over the {cars} cars of each car's speed standard deviation in the window",
        "paper IV",
        **_RING_PAPER,
        **_BOX,
        paper_ordered=True,
    ),
    Metric(
        "jam_lifetime_s",
        "jam lifetime",
        "s",
        "from the transient to the last instant a car stands (slower than "
        "{standstill_speed_mps:g} m/s), or the window length if a car still stands in its last "
        "{sustained_window_s:g} s (the jam is then alive at the end: the lifetime is censored, "
        "only known to exceed the window); 0 if no car stands",
        "paper IV, its first instant without a standing car read as never again "
        "(docs/calibration.md)",
        **_RING_PAPER,
        **_BOX,
        paper_ordered=True,
    ),
    Metric(
        "jam_lifetime_first_free_s",
        "jam lifetime to the first free instant",
        "s",
        "from the transient to the first instant no car stands (in SUMO a living "
        "stop-and-go wave has such instants: nearly always 0)",
        "paper IV read literally, kept for comparison (docs/calibration.md)",
        (RING,),
    ),
    Metric(
        "jam_dissipated",
        "jam dissipated",
        "",
        "the jam lifetime is below the window length: no car stands in the window's last "
        "{sustained_window_s:g} s",
        "paper IV",
        (RING,),
        "flag",
        SHARE,
    ),
    Metric(
        "jam_not_dissipated",
        "jam not dissipated",
        "",
        "a car still stands in the window's last {sustained_window_s:g} s (the paper's count)",
        "paper IV",
        scale="flag",
        bounds=SHARE,
        tables=(SUMMARY, POOLED),
        paper_counts=(("manual", 9), ("haptic", 2), ("automated", 0)),
        negates="jam_dissipated",
        **_RING_PAPER,
    ),
    Metric(
        "throughput_veh_per_min",
        "throughput",
        "veh/min",
        "crossings of the ring origin by any car over the session, per minute",
        "paper IV",
        **_RING_PAPER,
        **_BOX,
    ),
    Metric(
        "mean_speed_mps",
        "mean speed",
        "m/s",
        "mean speed of all cars over the window",
        "this project (the efficiency beside the paper's throughput)",
        (RING,),
        tables=(SUMMARY, POOLED),
    ),
    Metric(
        "ego_mean_gap_m",
        "ego mean gap",
        "m",
        "mean of the ego's bumper-to-bumper gap over the window",
        "this project",
        (RING,),
        bounds=UNBOUNDED,  # a gap in contact is at most 0
        tables=(POOLED,),
    ),
    Metric(
        "ego_mean_speed_mps",
        "ego mean speed",
        "m/s",
        "mean of the ego's speed over the window",
        "this project",
        (RING,),
        tables=(POOLED,),
    ),
    Metric(
        "min_gap_after_failure_m",
        "min gap after failure",
        "m",
        "the ego's smallest bumper-to-bumper gap in the {observe_s:g} s after the silent failure",
        "paper IV (fig. 14)",
        (RING,),
        bounds=UNBOUNDED,  # a gap after a collision is below 0
        figure="min_gap_after_failure",
        tables=(SUMMARY, POOLED),
        compared=FAILURE_CONDITIONS,
    ),
    Metric(
        "reaction_time_s",
        "reaction time after failure",
        "s",
        "from the failure to the driver's first brake press",
        "paper IV",
        (RING,),
        tables=(SUMMARY,),
    ),
    Metric(
        "collision_after_failure",
        "collision after the failure",
        "",
        "the ego's gap reaches 0 after the failure",
        "paper IV",
        (RING,),
        "flag",
        SHARE,
        tables=(SUMMARY, POOLED),
        compared=FAILURE_CONDITIONS,
        paper_counts=(("haptic", 0), ("automated", 5)),
    ),
    Metric(
        "failure_time_s",
        "silent failure",
        "s",
        "the time of the silent failure (none without one)",
        "paper III",
        (RING,),
    ),
    _count(
        "collisions",
        "collisions",
        "a car's bumper-to-bumper gap reaches 0 (rising edges, every car, the whole session)",
        "this project",
        (RING,),
    ),
    *(Metric(*entry, "Stern et al. 2018", (RING,)) for entry in STERN_METRICS),
)

_SPEED_STD = Metric(
    "speed_std_mps",
    "speed std",
    "m/s",
    "standard deviation of every car's speed sample on the road after the warm-up "
    "({warmup_s:g} s; SUMO's FCD, `trajectories.parquet`; on a configuration's network also "
    "by edge in `per_edge`, internal junction lanes left out)",
    "SUMO's FCD",
    OPEN_ROAD,
    figure="speed_std_mps",
    tables=(TRAFFIC, CHANGE),
)
_STOP_AND_GO = Metric(
    "stop_and_go_share",
    "share of car-time in stop-and-go",
    "-",
    "share of the speed samples after the warm-up slower than {slow_mps:g} m/s "
    "(`metrics.slow_mps`)",
    "SUMO's FCD",
    OPEN_ROAD,
    bounds=SHARE,
    figure="stop_and_go_share",
    tables=(TRAFFIC, CHANGE),
)
_MEAN_SPEED = Metric(
    "mean_speed_mps",
    "mean speed",
    "m/s",
    "mean of every car's speed sample on the road after the warm-up",
    "SUMO's FCD",
    OPEN_ROAD,
    figure="mean_speed_mps",
    tables=(TRAFFIC,),
)
_TRAVEL_TIME = Metric(
    "travel_time_s",
    "travel time of completed trips",
    "s",
    "mean duration of the trips that departed after the warm-up and arrived before the "
    "session's end (none on the closed ring, where no trip ends)",
    "SUMO's tripinfo",
    OPEN_ROAD,
    figure="travel_time_s",
    tables=(TRAFFIC, CHANGE),
)
_TIME_LOSS = Metric(
    "time_loss_s",
    "time loss per completed trip",
    "s",
    "mean time lost by the same trips against driving at their desired speed",
    "SUMO's tripinfo timeLoss",
    (SUMOCFG,),
    figure="time_loss_s",
    tables=(TRAFFIC, CHANGE),
)
_COLLISIONS = _count(
    "collisions",
    "collisions",
    "contacts of equipped cars with their leaders (gap at most 0, our sensor), collisions "
    "SUMO saw of plain cars and of equipped cars with foes on a junction (one per pair of "
    "cars: SUMO reports a collision every step while the cars overlap), after the warm-up",
    "this project's sensor and SUMO's collisions",
    OPEN_ROAD,
    figure="collisions",
    tables=(SAFETY,),
)
_EMERGENCY = _count(
    "emergency_brakings",
    "emergency brakings of plain cars",
    "brakings of plain cars at their emergency deceleration after the warm-up (one per braking)",
    'SUMO\'s "performs emergency braking" warnings',
    OPEN_ROAD,
    figure="emergency_brakings",
    tables=(SAFETY,),
)
_EQUIPPED_EMERGENCY = replace(
    _EMERGENCY,
    key="equipped_emergency_brakings",
    label="emergency brakings of equipped cars",
    definition="brakings of equipped cars at their emergency deceleration after the warm-up "
    "(one per braking)",
    figure="equipped_emergency_brakings",
)
_JUNCTION = _count(
    "junction_collisions",
    "junction collisions of plain cars",
    "SUMO's collisions on junctions (`collision.check-junctions`) with a plain collider, "
    "after the warm-up",
    "SUMO's collisions",
    (SUMOCFG,),
)
_EQUIPPED_JUNCTION = replace(
    _JUNCTION,
    key="equipped_junction_collisions",
    label="junction collisions of equipped cars",
    definition="SUMO's collisions on junctions with an equipped collider, after the warm-up",
)
_OPEN_ROAD_METRICS = (
    _SPEED_STD,
    _STOP_AND_GO,
    Metric(
        "flow_veh_per_h",
        "flow",
        "veh/h",
        "cars passing the detector at 90 % of the main road, per hour after the warm-up (on "
        "the closed `ring` layout, where nobody enters or leaves: density times mean speed, "
        "q = N v / L over all lanes)",
        "this project",
        (HIGHWAY,),
        figure="flow_veh_per_h",
        tables=(TRAFFIC, CHANGE),
    ),
    Metric(
        "flow_veh_per_h",
        "flow",
        "veh/h",
        "the edges' flows (density times speed, also in `per_edge` with the density) weighted "
        "by their lengths: the distance driven over the edges' length and the time",
        "SUMO's edge-based traffic output (`edges.csv`); Edie 1963",
        (SUMOCFG,),
        figure="flow_veh_per_h",
        tables=(TRAFFIC, CHANGE),
    ),
    _MEAN_SPEED,
    Metric(
        "fuel_ml_per_km",
        "fuel",
        "ml/km",
        "fuel burnt on the road after the warm-up per kilometre driven then (every car's "
        "speed samples times the recording's period), taking 745 g of gasoline per litre",
        "SUMO's edge-based emissions (`emissions.csv`, HBEFA, mg)",
        OPEN_ROAD,
        figure="fuel_ml_per_km",
        tables=(TRAFFIC, CHANGE),
    ),
    _TRAVEL_TIME,
    _TIME_LOSS,
    Metric(
        "co2_g_per_km",
        "CO2",
        "g/km",
        "CO2 emitted on the road after the warm-up per kilometre driven then",
        "SUMO's edge-based emissions (`emissions.csv`, HBEFA, mg)",
        (SUMOCFG,),
        figure="co2_g_per_km",
        tables=(TRAFFIC,),
    ),
    _COLLISIONS,
    _EMERGENCY,
    _EQUIPPED_EMERGENCY,
    Metric(
        "safety_interventions",
        "safety-layer interventions",
        "steps per session",
        "steps in which the safety layer capped an equipped car's command (the whole "
        "session; a duration in steps, not independent events: a t interval)",
        "this project's safety layer",
        OPEN_ROAD,
        figure="safety_interventions",
        tables=(SAFETY,),
    ),
    _count(
        "teleports",
        "teleports",
        "SUMO's teleports in the whole session",
        "SUMO's teleports",
        (RING, SUMOCFG),
        figure="teleports",
        tables=(SAFETY,),
    ),
    *map(_after_failure, (_COLLISIONS, _EMERGENCY, _EQUIPPED_EMERGENCY)),
    _JUNCTION,
    _EQUIPPED_JUNCTION,
    *map(_after_failure, (_JUNCTION, _EQUIPPED_JUNCTION)),
    _count(
        "equipped_teleports",
        "teleports of equipped cars",
        "SUMO's teleports of equipped cars in the whole session",
        "SUMO's teleports",
        (SUMOCFG,),
    ),
    _count(
        "signal_passes",
        "signal passes of plain cars",
        "plain cars' crossings of a stop line a traffic light controls, after the warm-up",
        "SUMO's traffic lights (`signals.json`)",
        (SUMOCFG,),
    ),
    _count(
        "red_light_passes",
        "red-light passes of plain cars",
        "those crossings on red or red-yellow (the light's state in the step that moved "
        "the car onto the junction)",
        "SUMO's traffic lights (`signals.json`)",
        (SUMOCFG,),
    ),
    _count(
        "equipped_signal_passes",
        "signal passes of equipped cars",
        "equipped cars' crossings of a stop line a traffic light controls, after the warm-up",
        "SUMO's traffic lights (`signals.json`)",
        (SUMOCFG,),
    ),
    _count(
        "equipped_red_light_passes",
        "red-light passes of equipped cars",
        "those crossings on red or red-yellow",
        "SUMO's traffic lights (`signals.json`)",
        (SUMOCFG,),
    ),
    Metric(
        "plain_vehicle_h",
        "hours driven by plain cars",
        "h",
        "the hours plain cars drove after the warm-up (the exposure of the rules' rates)",
        "SUMO's FCD",
        (SUMOCFG,),
    ),
    Metric(
        "equipped_vehicle_h",
        "hours driven by equipped cars",
        "h",
        "the hours equipped cars drove after the warm-up",
        "SUMO's FCD",
        (SUMOCFG,),
    ),
    Metric(
        "equipped_share",
        "share of equipped cars",
        "-",
        "share of equipped cars among those seen in the session",
        "this project",
        OPEN_ROAD,
        bounds=SHARE,
    ),
    Metric(
        "vehicles",
        "cars seen",
        "cars",
        "the cars that were on the road at some step of the session",
        "SUMO's FCD",
        OPEN_ROAD,
        "count",
    ),
    *(
        g
        for m in (_SPEED_STD, _MEAN_SPEED, _STOP_AND_GO, _TRAVEL_TIME, _TIME_LOSS)
        for g in _of_groups(m)
    ),
)

METRICS: tuple[Metric, ...] = (*_RING_METRICS, *_OPEN_ROAD_METRICS)
"""Every metric, in the reports' order."""

OTHER_KEYS = {
    "warnings": "why a metric is undefined (the reports list them)",
    "penetration": "the session's share of equipped cars: a setting, a column of its own",
    "per_edge": "a configuration's metrics by edge: in the run's files, not in the tables",
    "braking_descents": "each car's descents of acceleration (the ring): Stern's braking "
    "events at the tau of the session's uncontrolled one (hsc_cosim.metrics.stern)",
}
"""Keys of ``metrics.json`` that are not metrics, and what they are."""


def of_kind(kind: str, table: str | None = None) -> tuple[Metric, ...]:
    """The metrics of scenario ``kind`` (``ring``, ``highway``, ``sumocfg``), in order; with
    ``table``, those the reports show in it."""
    return tuple(m for m in METRICS if kind in m.kinds and (table is None or table in m.tables))


def metric(key: str, kind: str) -> Metric:
    """The metric ``key`` of scenario ``kind`` (``KeyError`` if it has none)."""
    for m in METRICS:
        if m.key == key and kind in m.kinds:
            return m
    raise KeyError(f"{kind} has no metric {key!r}")


def metric_keys(kind: str) -> list[str]:
    """The keys of ``kind``'s ``metrics.json`` and ``metrics.csv`` columns (the derived
    events left out): what ``--expect`` may name."""
    return [m.key for m in of_kind(kind) if m.negates is None]


def bounds(key: str) -> tuple[float, float]:
    """The values metric ``key`` can take (every kind's agree); unbounded if unknown."""
    return next((m.bounds for m in METRICS if m.key == key), UNBOUNDED)


def scale(key: str) -> Scale:
    """The scale of metric ``key`` (every kind's agree); ``continuous`` if unknown."""
    return next((m.scale for m in METRICS if m.key == key), "continuous")


def figure_names() -> tuple[str, ...]:
    """The names of the reports' figures that draw metrics (without the extension)."""
    return tuple(dict.fromkeys(m.figure for m in METRICS if m.figure))
