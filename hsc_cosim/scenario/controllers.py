"""The target-speed laws an equipped car may run (``controller.kind``), one entry each.

An entry gives the law's number in the chain's compiled kernel, its colour in the
reports and what it does; the schema's ``controller.kind``, the kernel's codes, the
command line's ``--controllers`` and the highway report's colours are read from
:data:`CONTROLLERS`. A new built-in law is its compiled function in
:mod:`hsc_cosim.models.controllers` (or a module of its own), its branch in
:func:`hsc_cosim.models.automation.target_speed` and one entry here; its keys go in
:class:`hsc_cosim.scenario.schema.ControllerConfig`.

References
----------
R. E. Stern et al., "Dissipation of stop-and-go waves via control of autonomous
vehicles: Field experiments", Transportation Research Part C 89 (2018) 205-221,
section 4.2 (FollowerStopper) and 4.3 (PI with saturation).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal, get_args

ControllerKindName = Literal[
    "follower_stopper",
    "adaptive_follower_stopper",
    "headway_follower_stopper",
    "pi_saturation",
    "plugin",
]
"""The schema's ``controller.kind``: the registry's names, in its order."""

FOLLOWER_STOPPER_DX0_M: tuple[float, float, float] = (4.5, 5.25, 6.0)
"""The FollowerStopper's gap thresholds at zero speed difference (paper eq. 1, m)."""

FOLLOWER_STOPPER_D_MPS2: tuple[float, float, float] = (1.5, 1.0, 0.5)
"""The FollowerStopper's decelerations of its three thresholds (paper eq. 1, m/s²)."""


@dataclass(frozen=True)
class ControllerKind:
    """One target-speed law: ``code`` is its number in the chain's kernel
    (``Params.law``); ``colour`` names a colour of
    :data:`hsc_cosim.analysis.style.OKABE_ITO`."""

    name: str
    code: int
    colour: str
    summary: str


CONTROLLERS = MappingProxyType(
    {
        k.name: k
        for k in (
            ControllerKind(
                "follower_stopper",
                0,
                "orange",
                "the paper's (eq. 1-2), U the road's limit",
            ),
            ControllerKind(
                "adaptive_follower_stopper",
                1,
                "sky",
                "U the car's own mean speed plus a margin: the gap floats",
            ),
            ControllerKind(
                "headway_follower_stopper",
                2,
                "purple",
                "thresholds grow with headway_s * v",
            ),
            ControllerKind("pi_saturation", 3, "green", "Stern et al.'s PI with saturation"),
            ControllerKind(
                "plugin",
                4,
                "vermillion",
                "a user's law (controller.target), called with every equipped car at once",
            ),
        )
    }
)
"""Every target-speed law by ``controller.kind``, in the order of :data:`ControllerKindName`."""

if tuple(CONTROLLERS) != get_args(ControllerKindName):
    raise RuntimeError("the registry of controllers and ControllerKindName disagree")
if sorted(k.code for k in CONTROLLERS.values()) != list(range(len(CONTROLLERS))):
    raise RuntimeError("the controllers' codes are not 0, 1, ... once each")
