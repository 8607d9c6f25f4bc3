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
Through :mod:`hsc_cosim.api` a law may also be given as a class or an instance
(:func:`given`). A call that lasts longer than ``controller.timeout_s`` is stopped
(:class:`Deadline`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import inspect
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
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


_GIVEN: dict[str, object] = {}  # target -> the class or instance given through the API


@contextlib.contextmanager
def given(law: object) -> Iterator[str]:
    """Make a class or an instance usable as ``controller.target`` while the block runs;
    yields its target, ``module:QualifiedName`` of the class (a class is built with
    ``controller.params``, an instance is used as it is)."""
    cls = law if isinstance(law, type) else type(law)
    if not callable(getattr(cls, "target_speeds", None)):
        raise PluginError(f"law {cls.__qualname__}: has no method target_speeds(readings)")
    target = f"{cls.__module__}:{cls.__qualname__}"
    _GIVEN[target] = law
    try:
        yield target
    finally:
        _GIVEN.pop(target, None)


def importable(law: type) -> str:
    """The target of a class that spawned processes can import by its module path, or
    :class:`PluginError` (a class of ``__main__`` or of a function's body)."""
    target = f"{law.__module__}:{law.__qualname__}"
    if law.__module__ == "__main__" or "<locals>" in law.__qualname__:
        raise PluginError(
            f"law {target}: a study's workers import it by its module path; define it in "
            "a module of its own (not __main__, not inside a function)"
        )
    return target


class _Hung(BaseException):
    """Raised inside a law that has not answered in time (a ``BaseException``: a law's
    ``except Exception`` does not swallow it)."""


class Deadline:
    """Stops a law's call that lasts longer than ``timeout_s`` (a law that hangs).

    A watchdog thread sends the main thread ``SIGUSR2`` when a call (:meth:`call`) has
    run longer (and again after as long, until it returns); its handler raises inside
    the law, and the call then raises :class:`PluginError`. A call made from another
    thread (a threaded Dask worker) runs without a deadline.
    """

    _watchdog: threading.Thread | None = None
    _since = math.inf  # when the call under way began (monotonic), inf between calls
    _limit_s = math.inf
    _in_call = False

    def __init__(
        self,
        target: str,
        timeout_s: float,
        key: str = "controller",
        method: str = "target_speeds",
    ) -> None:
        self.target, self.timeout_s, self.key, self.method = target, timeout_s, key, method
        self.on = threading.current_thread() is threading.main_thread()
        if self.on:
            signal.signal(signal.SIGUSR2, self._expired)
            if Deadline._watchdog is None:
                main = threading.main_thread().ident
                Deadline._watchdog = threading.Thread(target=self._watch, args=(main,), daemon=True)
                Deadline._watchdog.start()

    @staticmethod
    def _watch(main: int) -> None:
        while True:
            time.sleep(0.05)
            now = time.monotonic()
            if now - Deadline._since > Deadline._limit_s:
                Deadline._since = now  # again after as long, if it is still running
                signal.pthread_kill(main, signal.SIGUSR2)

    @staticmethod
    def _expired(signum: int, frame: object) -> None:
        if Deadline._in_call:  # not a call that has just returned
            raise _Hung

    def call(self, method: Callable[[object], object], readings: object) -> object:
        """``method(readings)`` (the law's bound method) within the deadline."""
        if not self.on:
            return method(readings)
        Deadline._in_call, Deadline._limit_s = True, self.timeout_s
        Deadline._since = time.monotonic()
        try:
            return method(readings)
        except _Hung:
            raise PluginError(
                f"{self.key}.target {self.target!r}: {self.method} did not answer within "
                f"{self.timeout_s:g} s ({self.key}.timeout_s)"
            ) from None
        finally:
            Deadline._since, Deadline._in_call = math.inf, False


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
    """The class (or factory) ``target`` names: one given (:func:`given`), ``module:attr``
    or an entry point of ``group``; ``key`` is the scenario section its messages name."""
    if target in _GIVEN:
        return _GIVEN[target]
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
    """The law ``target`` names, built with ``params`` (a class or a factory) or as it is
    (an instance), its method checked (:class:`PluginError` naming it if not); ``group``,
    ``key`` and ``method_name`` as a haptic law (:mod:`hsc_cosim.models.haptic_laws`)
    gives them."""
    factory = _resolve(target, group, key)
    instance = not isinstance(factory, type) and hasattr(factory, method_name)
    if instance and params:
        raise PluginError(
            f"{key}.target {target!r}: an instance takes no {key}.params (given {dict(params)})"
        )
    try:
        law = factory if instance else factory(**params)  # a class, or a factory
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


@functools.cache
def _distribution(top: str) -> tuple[str | None, str | None]:
    """The installed distribution (and its version) that provides the top-level module
    ``top``, once a process (scanning every distribution takes most of a second)."""
    names = metadata.packages_distributions().get(top) or []
    return (names[0], metadata.version(names[0])) if names else (None, None)


def identity(
    target: str, params: Mapping[str, object], group: str = ENTRY_POINTS, key: str = "controller"
) -> dict:
    """What ``run.json`` records of the law: its name, params, the distribution and
    version it comes from (None for a module that is not installed) and the SHA-256 of
    its module's source (a study refuses to resume with another); ``given``: ``class``
    or ``instance`` for a law given through the API (an instance's state is not
    recorded), else None."""
    factory = _resolve(target, group, key)
    given_as = None
    if target in _GIVEN:
        given_as = "class" if isinstance(factory, type) else "instance"
    module = inspect.getmodule(factory)
    digest = version = distribution = None
    if module is not None:
        path = getattr(module, "__file__", None)
        if path is not None:  # the file as it is now (not as it was first imported)
            with contextlib.suppress(OSError):
                digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
        distribution, version = _distribution(module.__name__.split(".")[0])
    return {
        "target": target,
        "params": dict(params),
        "module": getattr(module, "__name__", None),
        "distribution": distribution,
        "version": version,
        "source_sha256": digest,
        "given": given_as,
    }


def checked_speeds(target: str, out: object, n: int) -> np.ndarray:
    """The law's answer for ``n`` cars as float speeds, or :class:`PluginError` saying
    what it returned: another shape, NaN, an infinite or a negative speed."""
    try:
        speeds = out if type(out) is np.ndarray and out.dtype == float else np.asarray(out, float)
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
    if n < 32:  # a few cars: Python's floats are quicker than NumPy's reductions
        ok = all(0.0 <= v < math.inf for v in speeds.tolist())
    else:
        ok = speeds.min() >= 0.0 and speeds.max() < math.inf  # NaN fails both
    if not ok:
        i = int(np.flatnonzero(~np.isfinite(speeds) | (speeds < 0.0))[0])
        raise PluginError(
            f"controller.target {target!r}: target_speeds returned {float(speeds[i])} m/s for a "
            "car (speeds are finite and not negative)"
        )
    return speeds


def try_law(target: str, params: Mapping[str, object], timeout_s: float = 10.0) -> None:
    """Build the law and call it once on two cars' readings, before any session starts:
    :class:`PluginError` (one line) for what it cannot do, a hang included. An instance
    given through the API (:func:`given`) is checked but not called: its state is the
    user's."""
    law = load_law(target, params)
    if law is _GIVEN.get(target):
        return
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
        out = Deadline(target, timeout_s).call(law.target_speeds, readings)
    except PluginError:
        raise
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
    try_law(c.target, c.params, c.timeout_s)
