"""What every command shares: the parser's style, one-line errors, the scenario and its
overriding flags, the pedal and view options, and a session's progress bar."""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from hsc_cosim.scenario.kinds import AnyScenario
from hsc_cosim.scenario.load import Override, load_scenario, parse_set

if TYPE_CHECKING:
    from hsc_cosim.lab.setup import PedalOptions, ViewOptions

Command = Callable[[str, str], argparse.ArgumentParser]
"""Adds a command's parser: ``cmd(name, help_text)`` (each family's ``add_commands`` takes it)."""

EPILOG = (
    "Quick start: README.md; every command, option and scenario key: the documentation "
    "site (docs/, mkdocs serve)."
)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions kept as written; a default shown once, only when there is one (not for
    a flag, a required option or a value the scenario gives)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            default in (None, False, [], argparse.SUPPRESS)
            or action.required
            or "default" in text
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """A parser whose errors are one line, like every other bad input (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"hsc-cosim: error: {message} (see {self.prog} --help)\n")


class UsageError(ValueError):
    """A command-line value that cannot be used (exit 2, one line)."""


def fail(msg: str) -> int:
    print(f"hsc-cosim: error: {msg}", file=sys.stderr)
    return 2


def warn(msg: str) -> None:
    print(f"hsc-cosim: warning: {msg}", file=sys.stderr)


FLAG_KEYS = (
    ("seed", "seed"),
    ("duration", "duration_s"),
    ("participant", "participant"),
    ("population_seed", "population.seed"),
    ("penetration", "penetration"),
    ("keep", "output.keep"),
)


def flag_overrides(args: argparse.Namespace) -> tuple[Override, ...]:
    """The flags and ``--set`` values that replace scenario keys, flags first (an
    experiment's ``--participant`` names whose drives these are: every session sets it)."""
    flags = [
        (a, k) for a, k in FLAG_KEYS if not (a == "participant" and args.command == "experiment")
    ]
    ovs = [
        Override(key, getattr(args, attr), "--" + attr.replace("_", "-"))
        for attr, key in flags
        if getattr(args, attr, None) is not None
    ]
    return (*ovs, *(parse_set(text) for text in args.set))


def load(args: argparse.Namespace) -> tuple[AnyScenario, list[str]]:
    ovs = flag_overrides(args)
    return load_scenario(args.scenario, *ovs), [str(ov) for ov in ovs]


def scenario_args(p: argparse.ArgumentParser, live: bool = False) -> None:
    """The scenario and the flags that override its keys (validated like the file)."""
    p.add_argument(
        "scenario",
        type=Path,
        help="scenario YAML file (ring, or kind: highway)"
        if live
        else "scenario YAML file (ring, kind: highway or kind: sumocfg), or "
        "a SUMO configuration (.sumocfg: your own network, read as sumo -c reads "
        "it)",
    )
    p.add_argument(
        "--seed",
        type=int,
        help="traffic seed: SUMO's --seed and the cars' draws (the scenario's seed)",
    )
    p.add_argument("--duration", type=float, help="session length [s] (the scenario's)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set any scenario key, e.g. --set traffic.tau_s=1.2 --set "
        "failure.enabled=false (repeatable; recorded in run.json)",
    )
    p.add_argument("--force", action="store_true", help="replace an earlier run or study in --out")
    if not live:
        p.add_argument(
            "--population-seed",
            type=int,
            help="seed of the participant population (the scenario's population.seed)",
        )
        p.add_argument(
            "--keep",
            choices=("all", "metrics"),
            help="what each run keeps: all its files, or metrics: metrics.json, run.json "
            "and SUMO's log, no trajectories (the scenario's output.keep)",
        )


def pedal_args(p: argparse.ArgumentParser, calibration: bool = True) -> None:
    p.add_argument("--pedal", choices=("udp", "joystick"), default="udp", help="pedal input")
    p.add_argument("--listen", default="127.0.0.1:5005", help="HOST:PORT for pedal datagrams")
    p.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --listen")
    p.add_argument("--peer", help="accept datagrams only from HOST:PORT (default: the first)")
    p.add_argument("--timeout", type=float, default=0.2, help="pedal timeout [s]")
    p.add_argument("--wait", type=float, default=30.0, help="wait for the first datagram [s]")
    p.add_argument("--axes", default="0,1", help="joystick: accelerator,brake axis numbers")
    p.add_argument("--invert-axes", action="store_true", help="joystick: pressed is -1")
    if calibration:
        p.add_argument(
            "--calibration", type=Path, help="pedal calibration file (hsc-cosim pedal-check)"
        )


def view_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--view",
        choices=("none", "window", "sumo-gui"),
        default="none",
        help="window: the driver's view (hsc-cosim view); sumo-gui: sumo-gui following the ego",
    )
    p.add_argument("--gui", action="store_true", help="the same as --view sumo-gui")
    p.add_argument(
        "--scene",
        metavar="HOST:PORT|peer",
        help="send the scene stream there (peer: to the pedal's address)",
    )
    p.add_argument("--scene-hz", type=float, default=50.0, help="scene datagrams per second")


def print_warnings(metrics: dict) -> None:
    for text in metrics.get("warnings") or ():
        warn(text)


def writable_file(path: Path, flag: str) -> None:
    """A file that can be written at the end of a command: checked at its start."""
    import os

    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir() or not parent.is_dir() or not os.access(parent, os.W_OK):
        raise UsageError(f"{flag} {path}: not a file in a writable directory")


@contextlib.contextmanager
def progress_bar(duration_s: float, least_s: float = 600.0):
    """A progress bar of simulated time on stderr for a session of ``least_s`` or longer
    (a short one ends before a bar helps); yields the session's progress callback.

    While the bar is shown, what the session writes to the console (SUMO's warnings on
    stderr, also in ``sumo/sumo.log``) goes to a file read every 0.2 s and printed above
    the bar, never through it. A file, not a pipe: SUMO writes while it holds the
    interpreter, so a full pipe could never be drained.
    """
    if duration_s < least_s:
        yield None
        return
    import os
    import tempfile
    import threading

    from tqdm import tqdm

    sys.stderr.flush()
    console = os.fdopen(os.dup(2), "w", encoding="utf-8", errors="replace")
    log = tempfile.TemporaryFile()
    saved = os.dup(2)
    os.dup2(log.fileno(), 2)
    bar = tqdm(total=round(duration_s), unit="sim s", desc="session", file=console, leave=False)
    done = threading.Event()

    def relay() -> None:
        offset, rest = 0, b""
        while True:
            finished = done.wait(0.2)
            while chunk := os.pread(log.fileno(), 1 << 16, offset):
                offset += len(chunk)
                *lines, rest = (rest + chunk).split(b"\n")
                for line in lines:
                    tqdm.write(line.decode("utf-8", "replace").rstrip("\r"), file=console)
            if finished:
                if rest:
                    tqdm.write(rest.decode("utf-8", "replace"), file=console)
                return

    reader = threading.Thread(target=relay, name="console-relay", daemon=True)
    reader.start()

    def progress(t_s: float, end_s: float) -> None:
        bar.total = max(bar.total, round(end_s))
        bar.update(round(t_s) - bar.n)

    try:
        yield progress
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        done.set()
        # bounded: a Ctrl-C that lands while the bar holds tqdm's lock can leave the relay
        # waiting on it for ever (SUMO's warnings are in sumo/sumo.log as well)
        reader.join(timeout=2.0)
        bar.close()
        console.close()
        log.close()


def pedal_options(args: argparse.Namespace) -> PedalOptions:
    """The ``--pedal`` ... ``--calibration`` flags as the lab's options."""
    from hsc_cosim.lab.setup import PedalOptions

    return PedalOptions(
        pedal=args.pedal,
        listen=args.listen,
        allow_remote=args.allow_remote,
        peer=args.peer,
        timeout_s=args.timeout,
        wait_s=args.wait,
        axes=args.axes,
        invert_axes=args.invert_axes,
        calibration=getattr(args, "calibration", None),
    )


def view_options(args: argparse.Namespace) -> ViewOptions:
    """The ``--view``, ``--gui``, ``--scene`` and ``--scene-hz`` flags as the lab's options."""
    from hsc_cosim.lab.setup import ViewOptions

    return ViewOptions(
        view="sumo-gui" if args.gui else args.view, scene=args.scene, scene_hz=args.scene_hz
    )


ARGUMENT = re.compile(r"^([a-z][a-z_]*)(?=: )")


def as_flags(message: str) -> str:
    """An API message naming its argument (``traffic_seeds: ...``) as the command line
    names it (``--traffic-seeds: ...``)."""
    return ARGUMENT.sub(lambda m: "--" + m.group(1).replace("_", "-"), message, count=1)


def settings_of(args: argparse.Namespace) -> tuple[Override, ...]:
    """The flags and ``--set`` values as the API's settings (each names its flag)."""
    return flag_overrides(args)
