"""A session's record: what was run, the files it wrote and how it ended.

Whatever ends a session (its duration, the driver's takeover, a collision, Ctrl-C, a lost
pedal, an error in SUMO or in our code), its :class:`RunRecord` writes what was recorded,
``metrics.json`` and ``run.json`` last (:func:`finish_run`), saying how it ended
(``ended_by``, and ``error``); the ring, the open road and a script's step listener keep
their runs through it.
"""

from __future__ import annotations

import contextlib
import os
import platform
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hsc_cosim import __version__, source_digest
from hsc_cosim.models.haptic_laws import haptic_identity
from hsc_cosim.models.plugins import identity
from hsc_cosim.storage.atomic import shielded, write_json
from hsc_cosim.storage.rundir import COMPLETE_ENDINGS, DirectoryError, discard, manifest
from hsc_cosim.sumo.bridge import SumoBridge
from hsc_cosim.sumo.launch import sumo_version


@dataclass(frozen=True)
class RunResult:
    """Where a session was written and its headline outcome."""

    out_dir: Path
    run_info: dict
    metrics: dict


class SessionError(RuntimeError):
    """A session that ended by an error; what was recorded is written (``out_dir``)."""

    def __init__(self, message: str, out_dir: Path) -> None:
        super().__init__(message)
        self.out_dir = out_dir

    def __reduce__(self) -> tuple[type, tuple[str, Path]]:
        """Pickle with both arguments: a worker process's error reaches its parent intact."""
        return (type(self), (str(self), self.out_dir))


def record_bridge(info: dict, bridge: SumoBridge, close: bool = True) -> None:
    """Close SUMO (its output files complete; not a script's simulation: ``close``
    False) and note its teleports and collisions."""
    if close:
        bridge.close()
    info |= {
        "teleports": bridge.teleports,
        "vehicles_inserted": bridge.inserted,
        "max_vehicles_in_network": bridge.max_running,
        "equipped_teleported": bridge.released,
        "sumo_collisions": [
            {"t_s": t, "collider": a, "victim": b, "lane": lane, "collider_equipped": eq}
            for t, a, b, lane, eq in bridge.sumo_collisions
        ],
    }


def write_signals(out: Path, bridge: SumoBridge, equipped: Collection[str]) -> list[str]:
    """``signals.json``: every traffic light's controlled links (per link index, its
    ``[from, to, via]`` lanes), its state changes (``[SUMO's time, state]``) and every
    car's move off a link's incoming lane (``[from, next, SUMO's time, equipped]``, at
    every step), which the red-light counts read; nothing (an empty list) on a network
    without lights."""
    watch = bridge.signals
    if watch is None:
        return []
    crossings = [[a, b, t, vid in equipped] for a, b, t, vid in watch.crossings]
    data = {"links": watch.links, "states": watch.states, "crossings": crossings}
    write_json(data, out / "signals.json")
    return ["signals.json"]


def network_entry(out: Path, net_file: Path) -> str:
    """``run.json`` ``network``: the network a session drives on, as a file of the run
    (its name, listed in the manifest) or, outside it (a configuration's own), by absolute
    path (its SHA-256 is in ``inputs``). A replay plays on it once it is verified."""
    net = Path(net_file).absolute()
    try:
        return net.relative_to(Path(out).absolute()).as_posix()
    except ValueError:
        return str(net)


def versions() -> dict[str, str]:
    """The software a run was made with (``run.json`` ``versions``)."""
    return {
        "hsc_cosim": __version__,
        "source_digest": source_digest(),
        "sumo": sumo_version(),
        "python": platform.python_version(),
        "numpy": np.__version__,
    }


def finish_run(
    out: Path,
    info: dict,
    files: list[str],
    ended_by: str,
    error: BaseException | None,
    metrics_of: Callable[[Path, dict], dict],
    keep: str = "all",
) -> dict:
    """Write ``metrics.json`` (if the tables were written) and ``run.json`` (last).

    ``run.json`` gets how the session ended (``error`` overrides ``ended_by``) and the
    size and SHA-256 of every file; then ``error`` is re-raised
    (:func:`raise_session_error`). Returns the metrics.

    ``keep`` ``metrics`` (``output.keep``): a session that ended complete with its
    metrics then removes every other file (:func:`hsc_cosim.storage.rundir.discard`;
    ``run.json`` ``kept`` and ``discarded`` say so); one that did not keeps them all.

    A session never ends complete without its metrics: one that ran to its end but
    recorded nothing, or whose metrics cannot be computed (no vehicle ever in the
    network, a bug), ends by ``error`` with the reason, what it recorded kept and listed.
    A partial run's metrics that cannot be computed are only a warning (it is
    incomplete anyway).
    """
    if error is not None:
        ended_by = "interrupted" if isinstance(error, KeyboardInterrupt) else "error"
        info["error"] = f"{type(error).__name__}: {error}"
    elif not files and ended_by in COMPLETE_ENDINGS:
        error = MetricsError("nothing was recorded: the session has no metrics")
    info |= {"ended_by": ended_by, "interrupted": ended_by == "interrupted"}
    metrics: dict = {}
    try:
        info["files"] = manifest(out, files)  # the metrics read only what is listed
    except OSError as err:
        raise_session_error(err, out, False)
    if files:  # the tables were written
        try:
            metrics = metrics_of(out, info)
        except Exception as err:  # a partial run's data may not support every metric
            reason = f"metrics not computed: {type(err).__name__}: {err}"
            metrics = {"warnings": [reason]}
            if error is None:  # the session ran to its end: without metrics it failed
                error = MetricsError(reason)
        if "collisions" in metrics:
            info["collisions"] = metrics["collisions"]
        complete = error is None and ended_by in COMPLETE_ENDINGS
        if keep == "metrics" and complete:  # computed from the files, then removed
            try:
                info["files"], info["discarded"] = discard(out, info["files"])
            except OSError as err:
                raise_session_error(err, out, False)
    info["kept"] = "metrics" if "discarded" in info else "all"
    if isinstance(error, MetricsError):
        info |= {
            "ended_by": "error",
            "interrupted": False,
            "error": str(error),
            "recording_ended_by": ended_by,
        }
    try:
        if files:
            write_json(metrics, out / "metrics.json")
            info["files"] |= manifest(out, ["metrics.json"])
        write_json(info, out / "run.json")
    except OSError as err:  # a full disk: say so, naming the run
        raise_session_error(err, out, False)
    raise_session_error(error, out, bool(files))
    return metrics


class MetricsError(RuntimeError):
    """A session that ran to its end without metrics (its ``run.json`` says why)."""


def raise_session_error(error: BaseException | None, out: Path, recorded: bool) -> None:
    """Re-raise what ended a session after its files were written.

    ``KeyboardInterrupt`` as it is; a failed write (a full disk) as ``OSError`` naming
    the run directory; anything else as :class:`SessionError`.
    """
    if error is None:
        return
    if isinstance(error, KeyboardInterrupt):
        raise error
    if isinstance(error, OSError) and not isinstance(error, DirectoryError) and error.errno:
        raise OSError(error.errno, os.strerror(error.errno), str(out)) from error
    where = f"; what was recorded is in {out}" if recorded else ""
    what = str(error) if isinstance(error, MetricsError) else f"{type(error).__name__}: {error}"
    raise SessionError(f"{what}{where}", out) from error


class RunRecord:
    """One session's ``run.json`` from its start to its end.

    ``info`` starts with the scenario (as validated), the settings given and the software
    (:func:`versions`); the session adds to it as it runs. :meth:`running` keeps what
    ends the session (re-raised by :meth:`finish` once everything is written);
    :meth:`write` lists the files written; :meth:`finish` writes ``metrics.json`` and
    ``run.json`` last.
    """

    def __init__(self, out: Path, scenario: object, overrides: Sequence[str], **info: object):
        self.out = out
        self.info: dict = {
            "scenario": scenario.model_dump(mode="json"),  # type: ignore[attr-defined]
            "overrides": list(overrides),
            **info,
            "versions": versions(),
        }
        c = getattr(scenario, "controller", None)
        if c is not None and c.kind == "plugin":  # whose law, which version, which source
            self.info["controller_plugin"] = identity(c.target, c.params)
        h = getattr(scenario, "haptic", None)
        if h is not None and h.kind == "plugin":
            self.info["haptic_plugin"] = haptic_identity(h.target, h.params)
        output = getattr(scenario, "output", None)  # a script's simulation keeps all
        self.keep: str = output.keep if output is not None else "all"
        self.files: list[str] = []
        self.error: BaseException | None = None
        self.wall0 = time.perf_counter()

    @contextlib.contextmanager
    def running(self, passing: tuple[type[BaseException], ...] = ()) -> Iterator[RunRecord]:
        """The session's run: whatever ends it (an error, Ctrl-C) is kept, and re-raised by
        :meth:`finish` after what was recorded is written; ``passing`` errors (raised
        before anything ran) go on at once."""
        try:
            yield self
        except passing:
            raise
        except BaseException as err:
            self.error = err

    def ending(self) -> contextlib.AbstractContextManager[None]:
        """Writing what was recorded: a second Ctrl-C never loses it."""
        return shielded(f"what was recorded in {self.out}")

    def closing(self, bridge: SumoBridge, close: bool = True) -> None:
        """SUMO closed (not a script's simulation: ``close`` False) and its counts noted
        (:func:`record_bridge`), whatever happens meanwhile."""
        with self.ending():
            record_bridge(self.info, bridge, close)

    def write(self, *writers: Callable[[], str | Iterable[str] | None]) -> bool:
        """Run ``writers`` (each returns the names of what it wrote, relative to the run);
        list what they wrote, all or none: a failure (an incomplete file after a crash, a
        full disk) is kept as the session's error unless one is already. True if all
        wrote."""
        names: list[str] = []
        try:
            for writer in writers:
                wrote = writer()
                names += [wrote] if isinstance(wrote, str) else list(wrote or ())
        except Exception as err:
            self.error = self.error or err
            return False
        self.files += names
        return True

    def finish(
        self, ended_by: str, metrics_of: Callable[[Path, dict], dict], **info: object
    ) -> RunResult:
        """Write ``metrics.json`` and ``run.json`` (:func:`finish_run`) with ``info`` and
        the wall time added; re-raise what ended the session, else return the result."""
        self.info |= {**info, "wall_time_s": time.perf_counter() - self.wall0}
        metrics = finish_run(
            self.out, self.info, self.files, ended_by, self.error, metrics_of, self.keep
        )
        return RunResult(self.out, self.info, metrics)
