"""A user's haptic feedback law (``haptic.kind: plugin``): its protocol and how what it
returns is checked.

A law is an object with ``feedback(readings) -> Feedback``, called for every haptic car
of the session at once (NumPy arrays, one entry per car) once per SUMO step
(``haptic.rate: step``, held through the step's sub-steps) or every sub-step
(``substep``, the built-in law's rate), after the automation has set its command and
before the pedal moves. It returns what the accelerator pedal does:

- ``target_rad``: the position the pedal is told (recorded as ``accelerator_target``,
  sent to a live pedal as ``accelerator_target``, both as fractions of the travel);
- ``stiffness_n_per_rad``: the pedal's stiffness ``K_hc`` (eq. 5's spring, N/rad);
- ``force_n`` (optional): a force feedback law's added force at the foot plate in N,
  positive pushing the foot back (as the spring does), taken by the pedal's dynamics
  (:func:`hsc_cosim.models.haptic_pedal.pedal_step`) and sent to a live pedal.

The built-in law is the paper's stiffness feedback (eq. 4,
:func:`hsc_cosim.models.haptic_pedal.haptic_stiffness`), compiled: the target is the
pedal controller's, no force is added. ``haptic.target`` names a law as
``controller.target`` names a target-speed law (:mod:`hsc_cosim.models.plugins`), with
the entry-point group :data:`ENTRY_POINTS`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from hsc_cosim.models.plugins import MEMORY, Deadline, PluginError, identity, load_law

ENTRY_POINTS = "hsc_cosim.haptic_laws"
"""The entry-point group under which an installed package names its haptic laws."""


@dataclass(frozen=True)
class PedalReadings:
    """What a haptic law reads at one call, one entry per haptic car.

    ``car``: each car's slot; ``new``: seated since the last call. ``v_cmd_mps``: the
    automation's commanded speed; ``target_rad``: the pedal controller's accelerator
    target (eq. 3) as an angle; ``angle_rad``: the accelerator's angle now (the foot's
    or a live pedal's); ``speed_mps``; ``gap_m``: what the automation's sensor reads
    (1000 m once it has failed silently). ``memory``: the law's own numbers per car
    (rows of :data:`~hsc_cosim.models.plugins.MEMORY`, zeroed when a car is seated,
    written in place, kept). ``stiffness_n_per_rad``: the passive stiffness ``K``
    (``pedals.accelerator_stiffness_n_per_rad``); ``travel_rad``: the full travel.
    """

    t_s: float
    car: np.ndarray
    new: np.ndarray
    v_cmd_mps: np.ndarray
    target_rad: np.ndarray
    angle_rad: np.ndarray
    speed_mps: np.ndarray
    gap_m: np.ndarray
    memory: np.ndarray
    stiffness_n_per_rad: float
    travel_rad: float


class Feedback(NamedTuple):
    """A haptic law's answer, one entry per car (a plain tuple of two or three arrays
    does as well): the target angle, the stiffness and, optionally, an added force."""

    target_rad: np.ndarray
    stiffness_n_per_rad: np.ndarray
    force_n: np.ndarray | None = None


@runtime_checkable
class HapticLaw(Protocol):
    """A haptic feedback law: the pedal's target, stiffness and added force."""

    def feedback(self, readings: PedalReadings) -> Feedback: ...


def load_haptic_law(target: str, params: Mapping[str, object]) -> HapticLaw:
    """A new instance of the haptic law ``target`` built with ``params``, its method
    checked (:class:`~hsc_cosim.models.plugins.PluginError` naming it if not)."""
    return load_law(target, params, ENTRY_POINTS, "haptic", "feedback")  # type: ignore[return-value]


def haptic_identity(target: str, params: Mapping[str, object]) -> dict:
    """``run.json``'s ``haptic_plugin``: as :func:`hsc_cosim.models.plugins.identity`."""
    return identity(target, params, ENTRY_POINTS, "haptic")


def _values(target: str, what: str, x: object, n: int) -> np.ndarray:
    """One answer's array of ``n`` finite floats, or the line saying what it was."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise PluginError(
            f"haptic.target {target!r}: feedback returned {type(x).__name__} as {what}, "
            "not an array of numbers"
        ) from None
    if a.shape != (n,):
        raise PluginError(
            f"haptic.target {target!r}: feedback returned {what} of shape {a.shape} for {n} "
            f"cars, not ({n},)"
        )
    if not np.isfinite(a).all():
        i = int(np.flatnonzero(~np.isfinite(a))[0])
        raise PluginError(
            f"haptic.target {target!r}: feedback returned {what} {float(a[i])} for a car "
            "(finite numbers only)"
        )
    return a


def checked_feedback(
    target: str, out: object, n: int, travel_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The law's answer for ``n`` cars as ``(target_rad, stiffness, force)`` float
    arrays, or :class:`PluginError` saying what it returned: not two or three arrays,
    another shape, a non-finite number, a negative stiffness or a target outside
    ``[0, travel_rad]``."""
    if not isinstance(out, tuple) or len(out) not in (2, 3):
        raise PluginError(
            f"haptic.target {target!r}: feedback returned {type(out).__name__}, not a "
            "Feedback (target_rad, stiffness_n_per_rad[, force_n])"
        )
    angle = _values(target, "target_rad", out[0], n)
    k = _values(target, "stiffness_n_per_rad", out[1], n)
    force = (
        np.zeros(n) if len(out) == 2 or out[2] is None else _values(target, "force_n", out[2], n)
    )
    if (k < 0.0).any():
        bad = float(k[k < 0.0][0])
        raise PluginError(
            f"haptic.target {target!r}: feedback returned a stiffness of {bad} N/rad for a car "
            "(stiffness is not negative)"
        )
    outside = (angle < 0.0) | (angle > travel_rad)
    if outside.any():
        raise PluginError(
            f"haptic.target {target!r}: feedback returned a target of {float(angle[outside][0])} "
            f"rad for a car (targets lie in [0, pedals.travel_rad = {travel_rad:g}])"
        )
    return angle, k, force


def ask(
    law: HapticLaw, target: str, r: PedalReadings, deadline: Deadline | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The law's checked answer to ``r`` (:func:`checked_feedback`), within ``deadline``
    (:class:`hsc_cosim.models.plugins.Deadline`) if given; what it raises is one
    :class:`PluginError` line naming it and the time."""
    try:
        out = law.feedback(r) if deadline is None else deadline.call(law.feedback, r)
    except PluginError as err:
        raise PluginError(f"{err} (t = {r.t_s:g} s)") from None
    except Exception as err:
        said = str(err).splitlines()[0] if str(err) else ""
        raise PluginError(
            f"haptic.target {target!r}: feedback raised {type(err).__name__} at "
            f"t = {r.t_s:g} s: {said}"
        ) from None
    try:
        return checked_feedback(target, out, r.car.size, r.travel_rad)
    except PluginError as err:
        raise PluginError(f"{err} (t = {r.t_s:g} s)") from None


def try_haptic_law(
    target: str,
    params: Mapping[str, object],
    stiffness_n_per_rad: float,
    travel_rad: float,
    timeout_s: float = 10.0,
) -> None:
    """Build the law and ask it once for two cars (one pressing beyond its target, one
    short of it), before any session starts: :class:`PluginError` (one line) for what
    it cannot do, a hang included."""
    law = load_haptic_law(target, params)
    n = 2
    r = PedalReadings(
        0.0,
        np.arange(n),
        np.ones(n, dtype=bool),
        np.array([5.0, 7.0]),
        np.array([0.3, 0.6]) * travel_rad,
        np.array([0.5, 0.4]) * travel_rad,
        np.array([5.0, 5.0]),
        np.array([10.0, 1000.0]),
        np.zeros((n, MEMORY)),
        stiffness_n_per_rad,
        travel_rad,
    )
    ask(law, target, r, Deadline(target, timeout_s, "haptic", "feedback"))


def check_haptic_law(scn) -> None:
    """A scenario's plugin haptic law checked before any session runs (nothing for the
    built-in law)."""
    h = scn.haptic
    if h.kind == "plugin":
        p = scn.pedals
        try_haptic_law(
            h.target, h.params, p.accelerator_stiffness_n_per_rad, p.travel_rad, h.timeout_s
        )
