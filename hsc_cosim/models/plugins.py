"""A user's target-speed law (``controller.kind: plugin``): its protocol, how it is found
and how what it returns is checked.

A law is an object with ``target_speeds(readings) -> speeds``, called for every equipped
car of the session at once (NumPy arrays, one entry per car) once per SUMO step
(``controller.rate: step``) or every sub-step (``substep``, the built-in laws' rate). It
returns the cars' commanded speeds ``v_cmd``; the rest of the chain is unchanged: the
safety layer caps them, the pedal controller (paper eq. 3) and the pedals follow them.
``controller.target`` names the law: ``module:Class`` (instantiated with
``controller.params`` as keyword arguments; the current directory is on the import path,
as for ``python -m``) or the name of an entry point of the group
:data:`ENTRY_POINTS` (an installed package's laws). A law may keep what it needs per car in
``readings.memory`` (zeroed when a car is seated; ``readings.new`` marks those cars).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import inspect
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

ENTRY_POINTS = "hsc_cosim.controllers"
"""The entry-point group under which an installed package names its laws."""

MEMORY = 8
"""Numbers of memory a law keeps per car (``readings.memory``'s columns)."""


class PluginError(ValueError):
    """A law that cannot be found, built or used; the message is one line naming it."""


@dataclass(frozen=True)
class Readings:
    """What the equipped cars' sensors read at one call, one entry per car.

    ``car``: each car's slot (stable while it drives). ``gap_m``: the gap the sensor reads
    (1000 m once it has failed silently, as the paper's failure reads). ``speed_mps``,
    ``leader_speed_mps``; ``speed_limit_mps``: U where the car drives. ``memory``: the
    law's own numbers per car (rows of :data:`MEMORY`, written in place, kept).
    """

    t_s: float
    car: np.ndarray
    new: np.ndarray
    gap_m: np.ndarray
    speed_mps: np.ndarray
    leader_speed_mps: np.ndarray
    speed_limit_mps: np.ndarray
    memory: np.ndarray


@runtime_checkable
class TargetSpeedLaw(Protocol):
    """A target-speed law: the commanded speed of every car from its readings."""

    def target_speeds(self, readings: Readings) -> np.ndarray: ...


def _resolve(target: str, group: str = ENTRY_POINTS, key: str = "controller") -> object:
    """The class (or factory) ``target`` names: ``module:attr`` or an entry point of
    ``group``; ``key`` is the scenario section its messages name."""
    if ":" not in target:
        found = [ep for ep in metadata.entry_points(group=group) if ep.name == target]
        if not found:
            raise PluginError(
                f"{key}.target {target!r}: not module:Class, and no installed package "
                f"names a law {target!r} (entry points {group})"
            )
        target = found[0].value
    module, _, attr = target.partition(":")
    here = os.getcwd()
    if here not in sys.path:  # a user's module beside their scenario, as `python -m` finds it
        sys.path.insert(0, here)
    try:
        obj: object = importlib.import_module(module)
    except Exception as err:  # the user's module: any error there is theirs to see
        raise PluginError(
            f"{key}.target {target!r}: cannot import {module} ({type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''})"
        ) from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PluginError(f"{key}.target {target!r}: {module} has no {attr}")
        obj = getattr(obj, part)
    return obj


def load_law(
    target: str,
    params: Mapping[str, object],
    group: str = ENTRY_POINTS,
    key: str = "controller",
    method_name: str = "target_speeds",
) -> TargetSpeedLaw:
    """A new instance of the law ``target`` built with ``params``, its method checked
    (:class:`PluginError` naming it if not); ``group``, ``key`` and ``method_name`` as a
    haptic law (:mod:`hsc_cosim.models.haptic_laws`) gives them."""
    factory = _resolve(target, group, key)
    try:
        law = factory(**params) if callable(factory) else factory
    except Exception as err:
        raise PluginError(
            f"{key}.target {target!r}: {type(err).__name__} building it with "
            f"{key}.params {dict(params)}: {str(err).splitlines()[0] if str(err) else ''}"
        ) from None
    method = getattr(law, method_name, None)
    if not callable(method):
        raise PluginError(f"{key}.target {target!r}: has no method {method_name}(readings)")
    try:
        inspect.signature(method).bind(None)
    except TypeError:
        raise PluginError(
            f"{key}.target {target!r}: {method_name} must take one argument (the "
            f"readings), not {inspect.signature(method)}"
        ) from None
    except ValueError:  # a builtin without a signature: its call says
        pass
    return law


def identity(
    target: str, params: Mapping[str, object], group: str = ENTRY_POINTS, key: str = "controller"
) -> dict:
    """What ``run.json`` records of the law: its name, params, the distribution and
    version it comes from (None for a module that is not installed) and the SHA-256 of
    its module's source (a study refuses to resume with another)."""
    factory = _resolve(target, group, key)
    module = inspect.getmodule(factory)
    digest = version = distribution = None
    if module is not None:
        path = getattr(module, "__file__", None)
        if path is not None:  # the file as it is now (not as it was first imported)
            with contextlib.suppress(OSError):
                digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
        top = module.__name__.split(".")[0]
        names = metadata.packages_distributions().get(top) or []
        if names:
            distribution = names[0]
            version = metadata.version(distribution)
    return {
        "target": target,
        "params": dict(params),
        "module": getattr(module, "__name__", None),
        "distribution": distribution,
        "version": version,
        "source_sha256": digest,
    }


def checked_speeds(target: str, out: object, n: int) -> np.ndarray:
    """The law's answer for ``n`` cars as float speeds, or :class:`PluginError` saying
    what it returned: another shape, NaN, an infinite or a negative speed."""
    try:
        speeds = np.asarray(out, dtype=float)
    except (TypeError, ValueError):
        raise PluginError(
            f"controller.target {target!r}: target_speeds returned {type(out).__name__}, "
            "not an array of speeds"
        ) from None
    if speeds.shape != (n,):
        raise PluginError(
            f"controller.target {target!r}: target_speeds returned shape {speeds.shape} "
            f"for {n} cars, not ({n},)"
        )
    bad = ~np.isfinite(speeds) | (speeds < 0.0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise PluginError(
            f"controller.target {target!r}: target_speeds returned {float(speeds[i])} m/s for a "
            "car (speeds are finite and not negative)"
        )
    return speeds


def try_law(target: str, params: Mapping[str, object]) -> None:
    """Build the law and call it once on two cars' readings, before any session starts:
    :class:`PluginError` (one line) for what it cannot do."""
    law = load_law(target, params)
    n = 2
    readings = Readings(
        0.0,
        np.arange(n),
        np.ones(n, dtype=bool),
        np.array([10.0, 1000.0]),
        np.array([5.0, 5.0]),
        np.array([5.0, 5.0]),
        np.array([7.0, 7.0]),
        np.zeros((n, MEMORY)),
    )
    try:
        out = law.target_speeds(readings)
    except Exception as err:
        raise PluginError(
            f"controller.target {target!r}: target_speeds raised {type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''}"
        ) from None
    checked_speeds(target, out, n)


def check_scenario(scn) -> None:
    """A scenario's plugin laws (target speed, haptic) checked before any session runs
    (nothing for the built-in laws): :class:`PluginError`, one line, for a law that
    cannot be used."""
    from hsc_cosim.models.haptic_laws import check_haptic_law  # it builds on this module

    check_haptic_law(scn)
    c = scn.controller
    if c.kind != "plugin":
        return
    if scn.sensor.noisy:
        raise PluginError(
            "controller.kind plugin: its readings are the ideal sensor's; sensor.* noise "
            "applies to the built-in laws only"
        )
    try_law(c.target, c.params)
