"""The kinds of scenario (the YAML's ``kind``), one entry each: its schema and what sort
of road it is. Every choice that depends on the kind reads :data:`KINDS`; each floor
has one dispatch on it (:func:`hsc_cosim.session.run`, :func:`hsc_cosim.analysis.analyze`).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

from hsc_cosim.scenario.open_road import HighwayScenario, SumocfgScenario
from hsc_cosim.scenario.schema import RingScenario

AnyScenario = RingScenario | HighwayScenario | SumocfgScenario
"""A scenario of any kind."""


@dataclass(frozen=True)
class ScenarioKind:
    """One kind of scenario.

    ``model``: its schema. ``open_road``: a share of SUMO's cars is equipped
    (``penetration``), against the ring's one ego among SUMO's cars. ``own_network``: the
    network is the user's (its signals, junctions and lane limits are SUMO's to keep),
    against one this project builds.
    """

    name: str
    model: type[RingScenario] | type[HighwayScenario] | type[SumocfgScenario]
    open_road: bool
    own_network: bool


KINDS = MappingProxyType(
    {
        k.name: k
        for k in (
            ScenarioKind("ring", RingScenario, open_road=False, own_network=False),
            ScenarioKind("highway", HighwayScenario, open_road=True, own_network=False),
            ScenarioKind("sumocfg", SumocfgScenario, open_road=True, own_network=True),
        )
    }
)
"""Every kind of scenario by name."""

OPEN_ROADS: tuple[str, ...] = tuple(n for n, k in KINDS.items() if k.open_road)
"""The kinds of open roads (equipped shares of SUMO's traffic)."""
