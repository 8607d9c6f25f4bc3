"""The conditions a session runs in: who drives the ego, on which pedal, and what fails.

One registry, :data:`CONDITIONS`; every list of conditions elsewhere is read from it. The
paper's three (section III): ``manual`` (a participant on a passive pedal), ``haptic`` (a
participant on the haptic pedal of eq. 4-5, whose stiffness the FollowerStopper's targets
set) and ``automated`` (the automation works the pedals, the participant supervises and
takes over after the silent failure of section III-C); ``idm``: SUMO drives the ego, the
baseline. A new condition is one entry here (and the chain's handling of its flags).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal, get_args

ConditionName = Literal["idm", "manual", "haptic", "automated"]
"""The schema's ``condition``: the registry's names, in its order."""


@dataclass(frozen=True)
class Condition:
    """One condition.

    ``participant``: a (synthetic or live) participant sits in the ego. ``haptic``: the
    accelerator is the haptic pedal (eq. 4-5). ``controller``: the automation's
    controller runs (it drives, or sets the haptic pedal's stiffness). ``automated``: the
    automation works the pedals and the participant supervises. ``failure``: the silent
    failure of the gap sensor happens in it. ``paper``: one of the paper's three.
    ``colour`` names a colour of :data:`hsc_cosim.analysis.style.OKABE_ITO`;
    ``line_style`` is matplotlib's.
    """

    name: str
    colour: str
    line_style: str
    participant: bool = False
    haptic: bool = False
    controller: bool = False
    automated: bool = False
    failure: bool = False
    paper: bool = False


CONDITIONS = MappingProxyType(
    {
        c.name: c
        for c in (
            Condition("idm", "black", "-"),
            Condition("manual", "vermillion", ":", participant=True, paper=True),
            Condition(
                "haptic",
                "blue",
                "--",
                participant=True,
                haptic=True,
                controller=True,
                failure=True,
                paper=True,
            ),
            Condition(
                "automated",
                "green",
                "-",
                participant=True,
                controller=True,
                automated=True,
                failure=True,
                paper=True,
            ),
        )
    }
)
"""Every condition by name, in the order of :data:`ConditionName`."""

if tuple(CONDITIONS) != get_args(ConditionName):
    raise RuntimeError("the registry of conditions and ConditionName disagree")

PAPER_CONDITIONS: tuple[str, ...] = tuple(n for n, c in CONDITIONS.items() if c.paper)
"""The paper's conditions, in order: a study's default, the lab's protocol."""

FAILURE_CONDITIONS: tuple[str, ...] = tuple(n for n, c in CONDITIONS.items() if c.failure)
"""The conditions the silent failure happens in (the controller's sensor fails)."""


def ring_stream(name: str) -> int:
    """The condition's number in a ring session's random key (its place here)."""
    return list(CONDITIONS).index(name)


def car_stream(name: str) -> int:
    """The condition's number in an open road's per-car random key: the paper's
    conditions first, in order, then the others."""
    return [
        *PAPER_CONDITIONS,
        *(n for n in CONDITIONS if n not in PAPER_CONDITIONS),
    ].index(name)
