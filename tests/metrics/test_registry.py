"""The metrics registry: one entry per metric, and the reports, the statistics and the
study's file list all read it."""

from __future__ import annotations

import pytest

from hsc_cosim.metrics import registry
from hsc_cosim.metrics.registry import METRICS, RING, SUMMARY, metric_keys, of_kind
from hsc_cosim.metrics.ring import EXTRA_KEYS, METRIC_KEYS
from hsc_cosim.scenario.schema import RingScenario


def test_the_ring_registry_lists_what_the_ring_metrics_compute():
    assert sorted(metric_keys(RING)) == sorted({*METRIC_KEYS, *EXTRA_KEYS})


def test_every_kind_agrees_on_a_shared_keys_bounds_and_scale():
    for m in METRICS:
        assert registry.bounds(m.key) == m.bounds, m.key
        assert registry.scale(m.key) == m.scale, m.key


def test_a_metric_is_registered_once_per_kind():
    pairs = [(m.key, k) for m in METRICS for k in m.kinds]
    assert len(pairs) == len(set(pairs))


def test_every_ring_definition_formats_with_the_scenarios_settings():
    scn = RingScenario().model_dump()
    settings = scn["metrics"] | {
        "observe_s": scn["failure"]["observe_s"],
        "cars": scn["traffic"]["n_vehicles"] + 1,
    }
    for m in of_kind(RING, SUMMARY):
        assert "{" not in m.definition.format(**settings), m.key


def test_the_studys_figure_list_has_every_metric_figure():
    from hsc_cosim.studies.plan import FIGURES

    for name in registry.figure_names():
        assert {f"{name}.png", f"{name}.pdf"} <= set(FIGURES)


def test_the_reports_tables_come_from_the_registry():
    from hsc_cosim.analysis import figures, pooled, report, stats

    assert [m.key for m in report.SUMMARY_METRICS] == [m.key for m in of_kind(RING, SUMMARY)]
    assert {k for k, _ in figures.BOXES} == {m.key for m in of_kind(RING) if m.figure == "boxplots"}
    assert set(pooled.MEANS) | set(pooled.PAPER_EVENTS) == {
        m.key for m in of_kind(RING, registry.POOLED)
    }
    tested = {m.key for _, ms in stats.compared() for m in ms}
    assert tested == {m.key for m in of_kind(RING) if m.compared}


@pytest.mark.parametrize(
    ("kind", "absent", "present"),
    [
        ("highway", {"time_loss_s", "co2_g_per_km", "teleports"}, {"flow_veh_per_h"}),
        ("sumocfg", set(), {"time_loss_s", "junction_collisions", "plain_vehicle_h"}),
    ],
)
def test_an_open_roads_keys_are_those_its_metrics_compute(kind, absent, present):
    keys = set(metric_keys(kind))
    assert not keys & absent and present <= keys
