"""Starting SUMO, the parts that need no SUMO: the command line of a session and of a
replay, the paths SUMO can be given, its version, what it prints and the error its
refusals raise. :mod:`hsc_cosim.sumo.bridge` starts SUMO with these (SUMO's options:
https://sumo.dlr.de/docs/sumo.html)."""

from __future__ import annotations

import contextlib
import importlib.metadata
import os
import sys
import tempfile
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path


class SumoError(RuntimeError):
    """SUMO refused to start or lost a vehicle."""


def sumo_path(path: Path) -> Path:
    """``path`` if SUMO can be given files inside it; ``ValueError`` (one line) if not:
    SUMO reads a comma in a file option as a separator of several files."""
    if "," in str(Path(path).absolute()):
        raise ValueError(
            f"{path}: SUMO cannot use a directory whose path has a comma (it "
            "separates file lists); choose another --out"
        )
    return Path(path)


@contextlib.contextmanager
def sumo_messages() -> Iterator[list[str]]:
    """What SUMO prints to standard error during the block (libsumo writes to this
    process's file descriptor 2: its reasons for refusing to load, its warnings), as the
    one string of the yielded list after the block; the caller decides what to show."""
    sys.stderr.flush()
    saved = os.dup(2)
    text: list[str] = []
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield text
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text.append(tmp.read().decode("utf-8", "replace"))


def sumo_version() -> str:
    """Version of the SUMO wheels in use."""
    return importlib.metadata.version("eclipse-sumo")


def session_args(
    net_file: Path | None,
    route_file: Path | None,
    step_length_s: float,
    seed: int,
    log_file: Path,
    *,
    fcd_file: Path | None,
    fcd_attributes: Sequence[str],
    fcd_period_s: float | None = None,
    tripinfo_file: Path | None,
    gui: bool,
    additional_files: Sequence[Path],
    config_file: Path | None,
    keep: Collection[str],
    begin_s: float | None,
    end_s: float | None,
) -> list[str]:
    """SUMO's command line for a session (:class:`hsc_cosim.sumo.bridge.SumoBridge`): the
    binary's name, a configuration's ``-c``, then the session's options.

    Parameters
    ----------
    net_file, route_file : Path
        The network and the demand.
    step_length_s : float
        SUMO's step.
    seed : int
        SUMO's ``--seed``.
    log_file : Path
        SUMO's messages (warnings, collisions).
    fcd_file : Path, optional
        SUMO's FCD of every car (Parquet), every step or ``fcd_period_s``; ``fcd_attributes``.
    tripinfo_file : Path, optional
        Trip information (each finished trip's duration). No emission device: SUMO's
        edge-based emission output (``additional_files``) is the same without it, and the
        device would compute every car's emissions a second time (a fifth of SUMO's step
        with 10,000 cars).
    gui : bool
        Run sumo-gui (the caller checks that a display exists).
    additional_files : sequence of Path
        SUMO additional files (detectors, edge-based emission output).
    config_file : Path, optional
        A SUMO configuration (``-c``) with the network, demand and options; the options
        above are given on the command line after it (SUMO lets them win), except those
        named in ``keep`` (the configuration's own).
    begin_s, end_s : float, optional
        SUMO's ``--begin`` and ``--end`` (default: SUMO's, or the configuration's).
    """
    options = {
        "net-file": net_file,
        "route-files": route_file,
        "step-length": repr(step_length_s),
        "seed": seed,
        "time-to-teleport": -1,
        "collision.action": "warn",
        "collision.mingap-factor": 0,
        "no-step-log": "true",
        "log": log_file,
        "duration-log.disable": "true",
        # a configuration's junctions: collisions there are counted too
        "collision.check-junctions": "true" if config_file is not None else None,
        "begin": None if begin_s is None else repr(begin_s),
        "end": None if end_s is None else repr(end_s),
    }
    if fcd_file is not None:
        options |= {"fcd-output": fcd_file, "fcd-output.attributes": ",".join(fcd_attributes)}
        options["device.fcd.period"] = None if fcd_period_s is None else repr(fcd_period_s)
    if tripinfo_file is not None:  # no emission device: the edges' output has them
        options["tripinfo-output"] = tripinfo_file
    if additional_files:
        options["additional-files"] = ",".join(str(f) for f in additional_files)
    args = ["sumo-gui" if gui else "sumo"]
    if config_file is not None:
        args += ["-c", str(config_file)]
    for name, value in options.items():
        if value is not None and name not in keep:
            args += [f"--{name}", str(value)]
    return args


def replay_args(net_file: Path, step_length_s: float, log_file: Path, gui: bool) -> list[str]:
    """SUMO's command line for playing a run back (:class:`hsc_cosim.sumo.bridge.ReplayBridge`):
    the network alone, no collisions, no teleports, no warnings."""
    return [
        "sumo-gui" if gui else "sumo",
        "--net-file",
        str(net_file),
        "--step-length",
        repr(step_length_s),
        "--no-step-log",
        "true",
        "--log",
        str(log_file),
        "--collision.action",
        "none",
        "--time-to-teleport",
        "-1",
        "--duration-log.disable",
        "true",
        "--no-warnings",
        "true",
    ]
