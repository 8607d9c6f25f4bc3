"""Command line: hsc-cosim run | study | analyze | live | experiment | view | pedal-check |
pedal-emulator | replay | net.

Bad input (a wrong scenario key, value, file, flag or output directory) ends with one
line on stderr naming the problem and exit status 2, never a traceback. A session that
fails while running (SUMO or the chain) writes what it recorded, says where in one line
and exits with status 1; Ctrl-C exits with 130 after the same.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from hsc_cosim import __version__
from hsc_cosim.scenario.conditions import CONDITIONS, FAILURE_CONDITIONS, PAPER_CONDITIONS
from hsc_cosim.scenario.controllers import CONTROLLERS
from hsc_cosim.scenario.kinds import OPEN_ROADS
from hsc_cosim.scenario.load import Override, load_scenario, parse_set
from hsc_cosim.scenario.schema import (
    MAX_PARTICIPANTS,
    MAX_SEED,
    AnyScenario,
    ScenarioError,
)
from hsc_cosim.storage.atomic import FORMATS
from hsc_cosim.storage.rundir import COMPLETE_ENDINGS, RUN_TREE, clear, locked

EPILOG = (
    "Quick start: README.md; every command, option and scenario key: the documentation "
    "site (docs/, mkdocs serve)."
)
DEFAULT_PENETRATIONS = "0,0.01,0.02,0.05,0.1"


class _Help(argparse.RawDescriptionHelpFormatter):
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


class _Parser(argparse.ArgumentParser):
    """A parser whose errors are one line, like every other bad input (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"hsc-cosim: error: {message} (see {self.prog} --help)\n")


def _scenario_args(p: argparse.ArgumentParser, live: bool = False) -> None:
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


def _pedal_args(p: argparse.ArgumentParser, calibration: bool = True) -> None:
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


def _view_args(p: argparse.ArgumentParser) -> None:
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


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="hsc-cosim", description=__doc__.split("\n\n")[0], epilog=EPILOG, formatter_class=_Help
    )
    p.add_argument("--version", action="version", version=f"hsc-cosim {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def cmd(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text, formatter_class=_Help)

    r = cmd("run", "run one session and write its run directory")
    _scenario_args(r)
    r.add_argument(
        "--condition",
        choices=tuple(CONDITIONS),
        help="who drives the ego (the scenario's condition)",
    )
    r.add_argument("--out", type=Path, help="run directory (results/<name>-<condition>-...)")
    r.add_argument(
        "--format",
        choices=FORMATS,
        default="parquet",
        help="table format (the trajectories of every scenario)",
    )
    r.add_argument("--participant", type=int, help="participant K of the population, 1-based")
    r.add_argument(
        "--pedal-trace",
        type=Path,
        help="CSV with columns t_s,accelerator,brake (fractions 0-1) replacing "
        "the synthetic driver; with automated, the trace supervises",
    )
    r.add_argument("--penetration", type=float, help="highway: share of equipped cars, 0-1")

    st = cmd("study", "every participant x condition, in parallel, then analyze")
    _scenario_args(st)
    st.add_argument("--participants", type=int, default=24, help="participants 1..N")
    st.add_argument(
        "--population-seeds",
        metavar="A-B|A,B,...",
        help="one study per population seed into --out/pop<seed>/, then pooled "
        "(rates and means with 95 %% intervals beside the paper's)",
    )
    st.add_argument(
        "--conditions",
        default=",".join(PAPER_CONDITIONS),
        help="comma-separated conditions of every participant",
    )
    st.add_argument("--out", type=Path, default=Path("results") / "study", help="study directory")
    st.add_argument("--workers", type=int, default=2, help="local worker processes")
    st.add_argument(
        "--resume",
        action="store_true",
        help="continue the study in --out: skip its complete sessions",
    )
    st.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run the sessions on this Dask distributed scheduler",
    )
    st.add_argument(
        "--penetrations",
        help=f"highway scenarios: shares of equipped cars (default {DEFAULT_PENETRATIONS})",
    )
    st.add_argument(
        "--controllers",
        metavar="KIND,...",
        help="highway scenarios: one line of "
        "sessions per controller.kind (default: the scenario's)",
    )
    st.add_argument(
        "--traffic-seeds",
        metavar="A-B|A,B,...",
        help="highway scenarios: every "
        "session once per traffic seed (default: the scenario's seed)",
    )
    st.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a parameter grid: every session once per value of scenario key KEY "
        "(repeatable: the cross product); the values are columns of metrics.csv "
        "and parts of the session names",
    )
    st.add_argument(
        "--expect",
        action="append",
        default=[],
        metavar="GROUP:METRIC>=BOUND",
        help="what the study must show, e.g. automated:jam_dissipated>=0.95 (a "
        "condition or a highway share; the mean over its sessions; repeatable): "
        "exit status 1 if one fails",
    )
    st.add_argument(
        "--junit",
        type=Path,
        metavar="FILE",
        help="write the --expect results as JUnit XML (for CI systems)",
    )

    an = cmd("analyze", "rebuild metrics, statistics, figures and report of a study")
    an.add_argument("study_dir", type=Path, help="a study directory (with study.json)")
    an.add_argument(
        "--compare",
        type=Path,
        metavar="STUDY_DIR",
        help="ring studies: put another study's participants beside these (human beside synthetic)",
    )

    lv = cmd("live", "drive a session with a live pedal, paced to wall-clock time")
    _scenario_args(lv, live=True)
    lv.add_argument(
        "--condition", choices=PAPER_CONDITIONS, required=True, help="who drives the ego"
    )
    _pedal_args(lv)
    _view_args(lv)
    lv.add_argument("--participant", type=int, help="participant K (recorded)")
    lv.add_argument("--out", type=Path, help="run directory")
    lv.add_argument("--format", choices=FORMATS, default="parquet", help="table format")

    ex = cmd(
        "experiment",
        "one participant through the paper's protocol: practice, three conditions, questionnaires",
    )
    _scenario_args(ex, live=True)
    ex.add_argument("--participant", type=int, required=True, help="participant K, 1-based")
    ex.add_argument("--out", type=Path, required=True, help="study directory (human study)")
    ex.add_argument(
        "--order",
        default="latin",
        help="latin (balanced Latin square by participant), random, or M,H,A",
    )
    ex.add_argument(
        "--practice",
        type=float,
        default=120.0,
        help="manual practice drive [s] (recorded, never analysed)",
    )
    _pedal_args(ex)
    _view_args(ex)

    vw = cmd("view", "the driver's view: draw a live session's scene stream")
    vw.add_argument("--listen", default="127.0.0.1:5006", help="HOST:PORT of the scene stream")
    vw.add_argument("--fps", type=float, default=60.0, help="frames per second")
    vw.add_argument("--size", default="1280x720", help="WIDTHxHEIGHT [px]")
    vw.add_argument("--duration", type=float, help="close after this many seconds")
    vw.add_argument("--screenshot", type=Path, help="save the last frame as PNG")
    vw.add_argument(
        "--peer",
        metavar="HOST:PORT",
        help="draw only this sender's scenes "
        "(default: the first sender's; live --view window sets it)",
    )
    vw.add_argument(
        "--parent-pid",
        type=int,
        help="end when this process ends (live --view window sets it to its own)",
    )

    pc = cmd("pedal-check", "show a pedal's live positions and write its calibration")
    _pedal_args(pc, calibration=False)
    pc.add_argument(
        "--out",
        type=Path,
        default=Path("pedal-calibration.json"),
        help="calibration file for live and experiment --calibration",
    )
    pc.add_argument("--sample", type=float, default=0.5, help="averaging per reading [s]")

    em = cmd("pedal-emulator", "play a pedal over the live protocol")
    em.add_argument("--target", default="127.0.0.1:5005", help="HOST:PORT of hsc-cosim live")
    em.add_argument(
        "--profile",
        default="drive",
        help="drive | lab | constant:A[,B] | "
        "trace:FILE (lab: rests while the automation drives, brakes after the "
        "failure, else drives: every condition of an experiment)",
    )
    em.add_argument("--rate", type=float, default=100.0, help="datagrams per second")
    em.add_argument("--duration", type=float, default=60.0, help="[s]")
    em.add_argument("--pause", help="START:LENGTH [s] without datagrams")
    em.add_argument("--every", type=int, default=50, help="print every N-th command")
    em.add_argument(
        "--record-scene",
        type=Path,
        metavar="FILE",
        help="write every scene datagram received as a JSON line",
    )

    rp = cmd("replay", "play a recorded run back in SUMO (sumo-gui with --gui)")
    rp.add_argument(
        "run_dir", type=Path, help="a run directory (hsc-cosim run, or a study's runs/NAME)"
    )
    rp.add_argument("--gui", action="store_true", help="watch it in sumo-gui (needs a display)")
    rp.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="with --gui: times real time (a 480 s session takes 8 minutes at 1)",
    )
    rp.add_argument("--every", type=int, default=1, help="play every N-th recorded step")

    n = cmd("net", "build a SUMO network to open in sumo-gui or netedit")
    nsub = n.add_subparsers(dest="kind", required=True, metavar="KIND")
    ring = nsub.add_parser(
        "ring", help="circular road, as a ring session builds it", formatter_class=_Help
    )
    ring.add_argument("--radius", type=float, default=42.0, help="[m]")
    ring.add_argument("--lanes", type=int, default=1, help="1-4")
    ring.add_argument("--speed-limit", type=float, default=7.0, help="[m/s]")
    ring.add_argument("--out", type=Path, default=Path("."), help="directory")
    ring.add_argument("--force", action="store_true", help="replace an existing network file")
    hw = nsub.add_parser(
        "highway", help="straight multi-lane highway with an on-ramp", formatter_class=_Help
    )
    hw.add_argument("--length", type=float, default=5000.0, help="[m]")
    hw.add_argument("--lanes", type=int, default=3, help="1-6")
    hw.add_argument("--speed-limit", type=float, default=33.33, help="[m/s]")
    hw.add_argument("--ramp-at", type=float, default=2000.0, help="merge position [m]")
    hw.add_argument("--accel-lane", type=float, default=250.0, help="acceleration lane [m]")
    hw.add_argument("--out", type=Path, default=Path("."), help="directory")
    hw.add_argument("--force", action="store_true", help="replace an existing network file")
    osm = nsub.add_parser(
        "osm", help="import a local OpenStreetMap file (offline)", formatter_class=_Help
    )
    osm.add_argument("osm_file", type=Path, help=".osm or .osm.gz file")
    osm.add_argument("--out", type=Path, default=Path("."), help="directory")
    osm.add_argument(
        "--no-demand",
        action="store_true",
        help="the network only (no demand, configuration or scenario)",
    )
    osm.add_argument("--seed", type=int, default=1, help="randomTrips.py's seed")
    osm.add_argument(
        "--period", type=float, default=3.0, help="mean time between two departures [s]"
    )
    osm.add_argument("--end", type=float, default=1800.0, help="departures and session end [s]")
    osm.add_argument(
        "--fringe-factor",
        type=float,
        default=5.0,
        help="trips start and end on the fringe this many times as often",
    )
    osm.add_argument("--force", action="store_true", help="replace an existing network file")
    return p


class UsageError(ValueError):
    """A command-line value that cannot be used (exit 2, one line)."""


def _fail(msg: str) -> int:
    print(f"hsc-cosim: error: {msg}", file=sys.stderr)
    return 2


def _warn(msg: str) -> None:
    print(f"hsc-cosim: warning: {msg}", file=sys.stderr)


FLAG_KEYS = (
    ("seed", "seed"),
    ("duration", "duration_s"),
    ("participant", "participant"),
    ("population_seed", "population.seed"),
    ("penetration", "penetration"),
)


def _overrides(args: argparse.Namespace) -> tuple[Override, ...]:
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


def _load(args: argparse.Namespace) -> tuple[AnyScenario, list[str]]:
    ovs = _overrides(args)
    return load_scenario(args.scenario, *ovs), [str(ov) for ov in ovs]


NET_FLAGS = {
    "radius_m": "--radius",
    "lanes": "--lanes",
    "speed_limit_mps": "--speed-limit",
    "length_m": "--length",
    "ramp_at_m": "--ramp-at",
    "accel_lane_m": "--accel-lane",
}


def _net_config(model: type, **values: object) -> None:
    """Check ``net`` flags with the scenario's bounds (``NetworkConfig`` and the like)."""
    from pydantic import ValidationError

    try:
        model.model_validate(values, strict=True)
    except ValidationError as err:
        first = err.errors()[0]
        loc = str(first["loc"][0]) if first["loc"] else ""
        raise UsageError(f"{NET_FLAGS.get(loc, loc)}: {first['msg']}") from None


def _net(args: argparse.Namespace) -> int:
    from hsc_cosim.scenario.schema import HighwayNetConfig, NetworkConfig
    from hsc_cosim.sumo_net.highway import build_highway
    from hsc_cosim.sumo_net.osm import build_osm, write_demand, write_osm_scenario
    from hsc_cosim.sumo_net.ring import build_ring

    name = {"ring": "ring.net.xml", "highway": "highway.net.xml"}.get(args.kind)
    names = [name]
    if args.kind == "osm":
        stem = args.osm_file.name.split(".")[0]
        name = f"{stem}.net.xml"
        names = [name] + (
            []
            if args.no_demand
            else [f"{stem}{x}" for x in (".rou.xml", ".sumocfg", ".yaml", ".demand.json")]
        )
        _osm_demand_flags(args)
    for n in names:
        if (args.out / n).exists() and not args.force:
            return _fail(f"{args.out / n}: exists; use --force to replace it, or another --out")
    if args.kind == "ring":
        _net_config(
            NetworkConfig, radius_m=args.radius, lanes=args.lanes, speed_limit_mps=args.speed_limit
        )
        ring = build_ring(args.out, args.radius, args.lanes, args.speed_limit)
        print(f"{ring.net_file}: loop {ring.length_m:.2f} m, {ring.lanes} lane(s)")
    elif args.kind == "highway":
        _net_config(
            HighwayNetConfig,
            length_m=args.length,
            lanes=args.lanes,
            speed_limit_mps=args.speed_limit,
            ramp_at_m=args.ramp_at,
            accel_lane_m=args.accel_lane,
        )
        hw = build_highway(
            args.out,
            args.length,
            args.lanes,
            args.speed_limit,
            args.ramp_at,
            accel_lane_m=args.accel_lane,
        )
        print(
            f"{hw.net_file}: {hw.length_m:.1f} m, {hw.lanes} lanes, on-ramp at "
            f"{hw.ramp_at_m:g} m, routes {'>'.join(hw.main_route)}"
        )
    else:
        net = build_osm(args.osm_file, args.out)
        print(f"{net.net_file}: {net.edges} edges, {net.length_m / 1000:.2f} km of road")
        if not args.no_demand:
            routes = net.net_file.with_name(names[1])
            demand = write_demand(
                net.net_file, routes, args.seed, args.period, args.end, args.fringe_factor
            )
            cfg, scenario = write_osm_scenario(net, demand, args.end)
            print(f"{routes}: {demand.vehicles} vehicles (randomTrips.py, seed {args.seed})")
            print(f"{cfg}, {scenario}: hsc-cosim run {scenario} | hsc-cosim study {scenario}")
    return 0


def _osm_demand_flags(args: argparse.Namespace) -> None:
    """``net osm``'s demand flags: finite and in range (:class:`UsageError` if not)."""
    for flag, lo, hi in (
        ("period", 0.01, 3600.0),
        ("end", 1.0, 86_400.0),
        ("fringe_factor", 1.0, 1e6),
    ):
        value = getattr(args, flag)
        if not (math.isfinite(value) and lo <= value <= hi):
            raise UsageError(f"--{flag.replace('_', '-')}: must lie in {lo:g}-{hi:g}")
    if not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed: must lie in 0-{MAX_SEED}")


def _print_warnings(metrics: dict) -> None:
    for text in metrics.get("warnings") or ():
        _warn(text)


def _run(args: argparse.Namespace) -> int:
    from hsc_cosim.analysis.summary import summary_table

    scn, overrides = _load(args)
    if scn.kind in OPEN_ROADS:
        return _run_highway(args, scn, overrides)
    from hsc_cosim.models.pedal_sources import Supervised, TracePedals
    from hsc_cosim.session.naming import default_out_dir
    from hsc_cosim.session.ring import run_session

    condition = args.condition or scn.condition
    source = None
    if args.pedal_trace is not None:
        if condition == "idm":
            return _fail("--pedal-trace: needs a co-simulated condition, not idm")
        source = TracePedals.from_csv(args.pedal_trace)
        if source.end_s < scn.duration_s:
            lasts = f"the session lasts {scn.duration_s:g} s (--duration shortens it)"
            return _fail(f"--pedal-trace: {args.pedal_trace} ends at {source.end_s:g} s, {lasts}")
        if source.start_s > scn.step_length_s:
            return _fail(
                f"--pedal-trace: {args.pedal_trace} starts at {source.start_s:g} s, "
                f"after the session's first step ({scn.step_length_s:g} s)"
            )
        if source.ignored_columns:
            _warn(f"--pedal-trace: ignoring column(s) {', '.join(source.ignored_columns)}")
        if condition == "automated":
            source = Supervised(source)
            print(
                "automated with a pedal trace: the automation drives until the trace "
                "presses a pedal beyond 5 %, then the trace drives"
            )
    out = args.out or default_out_dir(scn, condition, args.pedal_trace, overrides)
    from hsc_cosim.session.engine import SessionHooks

    with _progress_bar(scn.duration_s) as progress:
        result = run_session(
            scn,
            condition,
            out,
            args.format,
            source,
            SessionHooks(progress=progress),
            force=args.force,
            overrides=overrides,
        )
    print(f"wrote {result.out_dir} ({result.run_info['ended_by']})")
    print(summary_table([(f"{condition} seed {scn.seed}", result.metrics)]))
    _print_warnings(result.metrics)
    return 0


def _run_highway(args: argparse.Namespace, scn: AnyScenario, overrides: list[str]) -> int:
    from hsc_cosim.session.open_road import run_highway_session

    if args.condition is not None:
        scn = load_scenario(
            args.scenario, *_overrides(args), Override("condition", args.condition, "--condition")
        )
    for flag in ("participant", "pedal_trace"):
        if getattr(args, flag) is not None:
            return _fail(f"--{flag.replace('_', '-')}: does not apply to a highway scenario")
    from hsc_cosim.session.naming import default_out_dir

    out = args.out or default_out_dir(scn, overrides=overrides)
    with _progress_bar(scn.duration_s) as progress:
        result = run_highway_session(
            scn, out, force=args.force, overrides=overrides, progress=progress, fmt=args.format
        )
    info, m = result.run_info, result.metrics
    print(
        f"wrote {result.out_dir}: {info['vehicles_inserted']} vehicles "
        f"({info['equipped_inserted']} equipped), {info['real_time_factor']:.1f} x real time, "
        f"teleports {info['teleports']}, collisions {len(info['sumo_collisions'])}"
    )
    print("  ".join(f"{k} {v:.3g}" for k, v in m.items() if isinstance(v, float)))
    _print_warnings(m)
    return 0


@contextlib.contextmanager
def _progress_bar(duration_s: float, least_s: float = 600.0):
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
        reader.join()
        bar.close()
        console.close()
        log.close()


def _conditions(text: str) -> tuple[str, ...]:
    conditions = tuple(c.strip() for c in text.split(",") if c.strip())
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad or not conditions or len(set(conditions)) < len(conditions):
        raise UsageError(
            f"--conditions: a comma-separated list of {', '.join(CONDITIONS)}"
            f" without repeats, not {text!r}"
        )
    return conditions


def _penetrations(text: str) -> list[float]:
    try:
        pens = [float(x) + 0.0 for x in text.split(",")]  # + 0.0: -0 is 0
    except ValueError:
        pens = []
    if not pens or not all(0 <= x <= 1 for x in pens) or len(set(pens)) < len(pens):
        raise UsageError("--penetrations: a comma-separated list of distinct numbers in [0, 1]")
    return pens


def _study(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hsc_cosim.studies.plan import complete_sessions, highway_sessions
    from hsc_cosim.studies.run import invocation, run_study

    conditions = _conditions(args.conditions)
    if not 1 <= args.participants <= MAX_PARTICIPANTS:
        return _fail(f"--participants: must lie in 1-{MAX_PARTICIPANTS}")
    if not 1 <= args.workers <= 256:
        return _fail("--workers: must lie in 1-256")
    if args.resume and args.force:
        return _fail("--resume and --force: choose one")
    if args.scheduler is not None and not args.scheduler.startswith("tcp://"):
        return _fail(
            f"--scheduler: {args.scheduler!r} is not tcp://HOST:PORT (tls:// needs "
            "certificates, which hsc-cosim does not configure)"
        )
    scn, overrides = _load(args)
    pops = _seeds(args.population_seeds) if args.population_seeds is not None else None
    if pops is not None and (
        scn.kind in OPEN_ROADS or args.population_seed is not None or args.scheduler
    ):
        return _fail("--population-seeds: ring scenarios, without --population-seed or --scheduler")
    todo = None
    if scn.kind in OPEN_ROADS:
        from hsc_cosim.analysis.highway_report import analyze_highway as analyzer

        rates = DEFAULT_PENETRATIONS if args.penetrations is None else args.penetrations
        todo = highway_sessions(
            _penetrations(rates),
            conditions,
            _controllers(args.controllers) if args.controllers is not None else None,
            (
                _seeds(args.traffic_seeds, "--traffic-seeds")
                if args.traffic_seeds is not None
                else None
            ),
        )
        if args.traffic_seeds is not None and args.seed is not None:
            return _fail("--seed and --traffic-seeds: choose one")
    else:
        from hsc_cosim.analysis.report import analyze as analyzer

        for flag in ("penetrations", "controllers", "traffic_seeds"):
            if getattr(args, flag) is not None:
                return _fail(f"--{flag.replace('_', '-')}: applies to highway scenarios only")
    grid = _grid(args, scn)
    if grid and pops is not None:
        return _fail("--grid: not with --population-seeds")
    expectations = _expectations(args, scn, conditions, todo, pops)
    from hsc_cosim.studies.run import plan_study

    planned, _ = plan_study(scn, args.participants, conditions, todo, overrides, grid)
    total = len(planned) * (len(pops) if pops else 1)  # checked before the directory is made
    counts = {"ok": 0, "failed": 0, "skipped": 0}
    bars: list = []  # made at the first finished session, after the directory was accepted

    def progress(row: dict) -> None:
        if not bars:  # no rate: resumed sessions come at once, and would make one up
            bars.append(
                tqdm(
                    total=total,
                    unit="run",
                    desc="study",
                    file=sys.stderr,
                    bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]",
                )
            )
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        bars[0].update(1)
        bars[0].set_postfix(done=counts["ok"] + counts["skipped"], failed=counts["failed"])

    if args.scheduler is not None:  # distributed's own tracebacks never flood the console
        import logging

        import distributed  # noqa: F401  (it configures its loggers on import)

        for name in ["tornado", *logging.root.manager.loggerDict]:
            if name.split(".")[0] in ("distributed", "tornado"):
                logging.getLogger(name).setLevel(logging.CRITICAL + 1)
    try:
        if pops is not None:
            return _validate(args, scn, pops, conditions, overrides, progress, bars)
        with locked(args.out, "study"):  # held from the sessions to the report
            run_study(
                scn,
                args.out,
                args.participants,
                conditions,
                args.workers,
                args.resume,
                args.scheduler,
                progress,
                None,
                todo,
                args.force,
                overrides,
                invocation(args.argv, args.scenario),
                grid,
            )
            for bar in bars:
                bar.close()
            report = analyzer(args.out)
    except KeyboardInterrupt:
        dirs = [args.out / f"pop{seed}" for seed in pops] if pops else [args.out]
        counts = [complete_sessions(d) for d in dirs if (d / "study.json").exists()]
        done, n = sum(c[0] for c in counts), sum(c[1] for c in counts)
        print(
            f"\nhsc-cosim: interrupted; {done} of {n} sessions complete in {args.out}; "
            "rerun with --resume to finish",
            file=sys.stderr,
        )
        return 130
    finally:
        for bar in bars:
            bar.close()
    done, total = complete_sessions(args.out)  # verified on disk, as the report counts them
    print(f"{done}/{total} sessions complete, {total - done} failed")
    print(f"report: {report}")
    code = _check_expectations(args, expectations)
    return _failed_sessions(args.out, total - done, total) or code


def _failed_sessions(out: Path, failed: int, total: int) -> int:
    """Exit status 1, said in one line, if sessions of a study failed; else 0."""
    if not failed:
        return 0
    print(
        f"hsc-cosim: error: {failed} of {total} sessions failed (each one's reason in "
        f"{out}/sessions.csv and the report); --resume runs them again",
        file=sys.stderr,
    )
    return 1


def _grid(args: argparse.Namespace, scn: AnyScenario) -> dict[str, list]:
    """``--grid KEY=V1,V2,...`` (repeatable) -> key -> values, each value checked on the
    scenario as ``--set`` would be (one line and exit 2 if not)."""
    from hsc_cosim.studies.plan import check_grid

    grid: dict[str, list] = {}
    for text in args.grid:
        key, _, raw = text.partition("=")
        key = key.strip()
        parts = [v.strip() for v in raw.split(",")]
        if not key or not raw.strip() or not all(parts):
            raise UsageError(f"--grid {text}: expected KEY=V1,V2,... with at least one value")
        if key in grid:
            raise UsageError(f"--grid {key}: given twice")
        grid[key] = [parse_set(f"{key}={v}").value for v in parts]
    varied = {"seed": "--traffic-seeds"} if args.traffic_seeds is not None else {}
    if args.controllers is not None:
        varied["controller.kind"] = "--controllers"
    check_grid(scn.model_dump(mode="json"), grid, varied)  # as the sessions will run them
    return grid


def _expectations(
    args: argparse.Namespace,
    scn: AnyScenario,
    conditions: tuple[str, ...],
    todo: list | None,
    pops: list[int] | None,
) -> list:
    """The study's ``--expect`` checked before anything runs (one line and exit 2 if not)."""
    from hsc_cosim.studies.expect import group_key, parse_expect

    if not args.expect:
        if args.junit is not None:
            raise UsageError("--junit: needs at least one --expect")
        return []
    if pops is not None:
        raise UsageError("--expect: not with --population-seeds (expect of one study)")
    if args.junit is not None:
        _junit_target(args)
    groups = {group_key(c): "condition" for c in conditions}
    if scn.kind in OPEN_ROADS:
        from hsc_cosim.analysis.highway_report import metric_keys

        groups |= {group_key(str(s.penetration)): "penetration" for s in todo or []}
        metrics = metric_keys(scn.kind)
    else:
        from hsc_cosim.metrics.ring import EXTRA_KEYS, METRIC_KEYS

        metrics = [*METRIC_KEYS, *EXTRA_KEYS]
    try:
        return [parse_expect(text, groups, metrics) for text in args.expect]
    except ValueError as err:
        raise UsageError(str(err)) from None


def _junit_target(args: argparse.Namespace) -> None:
    """``--junit PATH``, checked before anything runs: a new file in an existing, writable
    directory, or a JUnit report of an earlier ``hsc-cosim study`` (which it replaces);
    never a directory, a device or another non-regular file, an existing file of
    someone else's (the scenario, a configuration's input), nor a file inside the study
    directory. :class:`UsageError` naming the path if not."""
    import os
    import tempfile

    from hsc_cosim.studies.expect import is_junit_report

    path = args.junit
    where = f"--junit {path}"
    if path.is_symlink() and not path.exists():
        raise UsageError(f"{where}: a broken symbolic link")
    if path.exists():
        if not path.is_file():
            raise UsageError(f"{where}: exists and is not a regular file")
        if not is_junit_report(path):
            raise UsageError(
                f"{where}: exists and is not a JUnit report of hsc-cosim study "
                "(never overwritten); choose a new file"
            )
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"{where}: no directory {parent}")
    out = args.out.resolve()
    if out == parent.resolve() or out in parent.resolve().parents:
        raise UsageError(
            f"{where}: inside the study directory {args.out} (which holds the "
            "study's files only); choose a file elsewhere"
        )
    try:  # the report is written as a file beside it, then renamed: try exactly that
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise UsageError(f"{where}: cannot write in {parent} ({err.strerror or err})") from None


def _check_expectations(args: argparse.Namespace, expectations: list) -> int:
    """Print each expectation's result, write ``--junit``; 1 if one fails, else 0."""
    if not expectations:
        return 0
    from hsc_cosim.studies.expect import check, write_junit

    results = check(expectations, args.out / "metrics.csv")
    for r in results:
        print(f"expect {r.expectation.text}: {r.text}: {'ok' if r.held else 'FAILED'}")
    if args.junit is not None:
        write_junit(results, args.junit, f"hsc-cosim study {args.out}")
    return 0 if all(r.held for r in results) else 1


def _seeds(text: str, flag: str = "--population-seeds") -> list[int]:
    """``11-20`` or ``1,5,9`` -> distinct seeds (at most 1000)."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            a, b = int(lo), int(hi or lo)
            if not 0 <= a <= b <= MAX_SEED or len(seeds) + b - a >= 1000:
                raise ValueError(part)
            seeds += range(a, b + 1)
    except ValueError:
        seeds = []
    if not seeds or len(set(seeds)) < len(seeds):
        raise UsageError(
            f"{flag}: A-B or A,B,... of at most 1000 distinct seeds in 0-{MAX_SEED}, not {text!r}"
        )
    return seeds


def _controllers(text: str) -> list[str]:
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    if not kinds or len(set(kinds)) < len(kinds) or not set(kinds) <= set(CONTROLLERS):
        raise UsageError(
            f"--controllers: a comma-separated list of {', '.join(CONTROLLERS)}"
            f" without repeats, not {text!r}"
        )
    return kinds


def _validate(
    args: argparse.Namespace,
    scn: AnyScenario,
    seeds: list[int],
    conditions: tuple[str, ...],
    overrides: list[str],
    progress: Callable[[dict], None],
    bars: list,
) -> int:
    """``study --population-seeds``: a study per population, each analysed, then pooled."""
    from hsc_cosim.analysis.pooled import analyze_populations
    from hsc_cosim.analysis.report import analyze
    from hsc_cosim.studies.plan import complete_sessions
    from hsc_cosim.studies.run import invocation, run_populations

    with locked(args.out, "validation"):
        run_populations(
            scn,
            args.out,
            seeds,
            args.participants,
            conditions,
            args.workers,
            args.resume,
            args.force,
            overrides,
            progress,
            invocation(args.argv, args.scenario),
        )
        for bar in bars:
            bar.close()
        for seed in seeds:
            analyze(args.out / f"pop{seed}")
        report = analyze_populations(args.out, seeds)
    counts = [complete_sessions(args.out / f"pop{seed}") for seed in seeds]
    done, total = sum(c[0] for c in counts), sum(c[1] for c in counts)
    print(f"{done}/{total} sessions complete, {total - done} failed, {len(seeds)} populations")
    print(f"report: {report}")
    return _failed_sessions(args.out / "pop*", total - done, total)


def _analyze(args: argparse.Namespace) -> int:
    from hsc_cosim.studies.plan import read_populations

    seeds = read_populations(args.study_dir)
    if seeds is not None and args.compare is not None:
        return _fail("--compare: a single study, not a --population-seeds validation")
    if seeds is not None:
        from hsc_cosim.analysis.pooled import analyze_populations, remove_pooled
        from hsc_cosim.analysis.report import analyze

        with locked(args.study_dir, "validation"):
            remove_pooled(args.study_dir)  # a population that fails leaves no old pooling
            for seed in seeds:
                analyze(args.study_dir / f"pop{seed}", recompute=True)
            print(f"report: {analyze_populations(args.study_dir, seeds)}")
        return 0
    from hsc_cosim.api import analyze_study

    print(f"report: {analyze_study(args.study_dir, recompute=True, compare=args.compare)}")
    return 0


def _open_link(args: argparse.Namespace):
    """The pedal link of ``--pedal`` (UDP socket or joystick); UsageError if it cannot open."""
    from hsc_cosim.lab.live import JoystickInput, UdpPedalLink
    from hsc_cosim.lab.wire import parse_address

    if not (0 < args.timeout <= 10) or not (0 < args.wait <= 3600):
        raise UsageError("--timeout must lie in (0, 10] s and --wait in (0, 3600] s")
    if args.pedal == "udp":
        peer = parse_address(args.peer) if args.peer else None
        try:
            return UdpPedalLink(parse_address(args.listen), args.allow_remote, peer)
        except OSError as err:
            raise UsageError(f"--listen {args.listen}: {err.strerror or err}") from None
    axes = args.axes.split(",")
    if len(axes) != 2 or not all(a.strip().isdigit() for a in axes):
        raise UsageError("--axes: two axis numbers, e.g. 0,1")
    return JoystickInput(int(axes[0]), int(axes[1]), args.invert_axes)


class _NoPedal(Exception):
    """No pedal reading came before a drive (already said on stderr)."""


class _LiveSetup:
    """What ``live`` and ``experiment`` share: the link, the calibration, the view, the
    scene stream (one socket for every drive, so the view hears one sender)."""

    def __init__(self, args: argparse.Namespace) -> None:
        import os

        from hsc_cosim.lab.live import PedalCalibration, SceneStream
        from hsc_cosim.lab.wire import resolve_address

        self.view = "sumo-gui" if args.gui else args.view
        has_display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        if self.view != "none" and not has_display:
            raise UsageError(f"--view {self.view} needs a display (DISPLAY is not set)")
        if not 1 <= args.scene_hz <= 1000:
            raise UsageError("--scene-hz: must lie in [1, 1000]")
        self.calibration = None
        if args.calibration is not None:
            try:
                self.calibration = PedalCalibration.load(args.calibration)
            except ValueError as err:
                raise UsageError(f"--calibration: {err}") from None
        self.timeout_s, self.wait_s = args.timeout, args.wait
        to = None if args.scene in (None, "peer") else resolve_address(args.scene, "--scene")
        self.scene_to_peer = args.scene == "peer"
        self.link = _open_link(args)  # before the view: a refused link leaves no process behind
        self.scene = None
        if args.scene is not None or self.view == "window":
            self.scene = SceneStream(to, args.scene_hz)
        self.viewer = None
        if self.view == "window":
            import socket

            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind(("127.0.0.1", 0))
                port = probe.getsockname()[1]
            src = self.scene.address
            self.viewer = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "hsc_cosim.cli",
                    "view",
                    "--listen",
                    f"127.0.0.1:{port}",
                    "--peer",
                    f"{src[0]}:{src[1]}",
                    "--parent-pid",
                    str(os.getpid()),
                ]
            )
            self.scene.to = ("127.0.0.1", port)

    def wait_pedal(self) -> None:
        """A new drive's pedal: the link's counters from zero and the peer learnt again,
        then wait for a datagram (:class:`_NoPedal` if none comes within ``--wait``)."""
        from hsc_cosim.lab.live import wait_for_pedal

        self.link.reset()
        a = self.link.address
        print(f"waiting for the pedal on {a[0]}:{a[1]} ...", flush=True)
        if not wait_for_pedal(self.link, self.wait_s):
            print(f"hsc-cosim: error: no pedal datagram within {self.wait_s:g} s", file=sys.stderr)
            raise _NoPedal

    def drive(self, scn, condition: str, out: Path, what: str, **run_args):
        """One live session (``hsc_cosim.lab.live.drive_live``) with this set-up's pedal, view,
        scene stream and calibration, started once the pedal is there; Ctrl-C or SIGTERM
        ends it with everything written, as a pedal lost for too long does."""
        from hsc_cosim.lab.live import drive_live

        self.wait_pedal()
        if self.scene_to_peer:
            self.scene.to = self.link.peer
        print(f"driving {what} for {scn.duration_s:g} s; Ctrl-C ends the session", flush=True)
        with _stopping() as stop:
            return drive_live(
                scn,
                condition,
                out,
                self.link,
                self.timeout_s,
                gui=self.view == "sumo-gui",
                scene=self.scene,
                calibration=self.calibration,
                stop=stop,
                **run_args,
            )

    def close(self) -> None:
        self.link.close()
        if self.scene is not None:
            self.scene.close()
        if self.viewer is not None:  # the view says how many frames it drew, then ends
            self.viewer.terminate()
            try:
                self.viewer.wait(5.0)
            except subprocess.TimeoutExpired:
                self.viewer.kill()


@contextlib.contextmanager
def _stopping():
    """While a live session drives: Ctrl-C and SIGTERM end it after the current step
    (everything recorded is written), instead of interrupting the command."""
    import signal

    from hsc_cosim.session.engine import StopRequest

    stop = StopRequest()
    signals = (signal.SIGINT, signal.SIGTERM)
    before = {sig: signal.signal(sig, lambda *_: stop.request()) for sig in signals}
    try:
        yield stop
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def _live_summary(result) -> str:
    """Print how a live drive went; return how it ended (``run.json`` ``ended_by``)."""
    info = result.run_info["live"]
    pacing = info["pacing"]
    ended = result.run_info["ended_by"]
    print(f"wrote {result.out_dir}" + ("" if ended in COMPLETE_ENDINGS else f" ({ended})"))
    dropped = sum(
        v
        for k, v in info["link"].items()
        if k not in ("received", "accepted", "clipped", "commands_sent")
    )
    lost = info["pedal_timeouts"]
    print(
        f"latency p50 {1e3 * info['latency_p50_s']:.3f} ms, p99 {1e3 * info['latency_p99_s']:.3f}"
        f" ms; late sub-steps {pacing['late_substeps']}/{pacing['substeps']}; drift "
        f"{1e3 * pacing['drift_s_per_min']:.3f} ms/min; pedal timeouts {lost['count']} "
        f"({lost['lost_s']:.2f} s without the pedal); dropped datagrams {dropped}"
    )
    if ended == "pedal_lost":
        print(
            f"hsc-cosim: error: PEDAL LOST: no pedal for more than {lost['limit_s']:g} s in "
            f"all; {result.out_dir} is incomplete (never analysed)",
            file=sys.stderr,
        )
    return ended


def _failure_warning(scn, conditions: tuple[str, ...]) -> None:
    """Warn when drives that should meet the silent failure end before it."""
    failing = [c for c in conditions if c in FAILURE_CONDITIONS]
    if failing and scn.failure.enabled and not scn.failure_in(failing[0]):
        _warn(
            f"the drives last {scn.duration_s:g} s and the silent failure is at "
            f"{scn.failure.time_s:g} s: no {'/'.join(failing)} drive will meet it"
        )
    elif scn.failure.enabled is False and failing:
        _warn("failure.enabled is false: no drive meets the silent failure")


def _live(args: argparse.Namespace) -> int:
    import logging

    from hsc_cosim.models.chain import warm_up
    from hsc_cosim.session.naming import default_out_dir

    logging.basicConfig(level=logging.INFO, format="hsc-cosim live: %(message)s")
    scn, overrides = _load(args)
    if scn.kind != "ring":
        return _fail(f"{args.scenario}: live sessions run on the ring")
    out = args.out or default_out_dir(scn, f"live-{args.condition}", overrides=overrides)
    clear(out, RUN_TREE, args.force, "run", delete=False)  # before waiting for the pedal
    setup = _LiveSetup(args)
    _failure_warning(scn, (args.condition,))
    try:
        warm_up(scn)  # the chain's kernel is compiled before the clock starts
        try:
            result = setup.drive(
                scn,
                args.condition,
                out,
                args.condition,
                fmt=args.format,
                force=args.force,
                overrides=overrides,
            )
        except _NoPedal:
            return 1
    finally:
        setup.close()
    ended = _live_summary(result)
    return 130 if ended == "interrupted" else 0 if ended in COMPLETE_ENDINGS else 1


def _experiment(args: argparse.Namespace) -> int:
    import logging

    from hsc_cosim.lab import experiment as xp
    from hsc_cosim.models.chain import warm_up
    from hsc_cosim.scenario.load import validate_scenario
    from hsc_cosim.studies.plan import Session, session_scenario
    from hsc_cosim.studies.run import (
        add_participant,
        check_lab_directory,
        invocation,
        record_invocation,
    )

    logging.basicConfig(level=logging.INFO, format="hsc-cosim experiment: %(message)s")
    scn, overrides = _load(args)
    if scn.kind != "ring":
        return _fail(f"{args.scenario}: experiments run on the ring")
    if not 1 <= args.participant <= MAX_PARTICIPANTS:
        return _fail(f"--participant: must lie in 1-{MAX_PARTICIPANTS}")
    if not 1 <= args.practice <= 3600:
        return _fail("--practice: must lie in [1, 3600] s")
    if args.force:
        return _fail("--force: an experiment resumes what is done; use another --out to start over")
    try:
        order = xp.participant_order(args.participant, args.order, scn.population.seed)
        xp.read_protocol(args.out)
    except xp.ProtocolError as err:
        return _fail(str(err))
    check_lab_directory(args.out)  # nothing is written into a directory that is not ours
    setup = _LiveSetup(args)  # bad pedal or view options are refused before anything is written
    _failure_warning(scn, PAPER_CONDITIONS)
    step = ["the start"]
    try:
        with locked(args.out, "study"):
            plan = add_participant(args.out, scn, args.participant, PAPER_CONDITIONS, overrides)
            record_invocation(args.out, invocation(args.argv, args.scenario), resumed=True)
            try:
                order = xp.record_order(args.out, args.participant, order, args.order)
            except xp.ProtocolError as err:
                return _fail(str(err))
            print(f"participant {args.participant}: order {', '.join(order)}")
            warm_up(scn)

            def drive(what: str, out: Path, practice: bool) -> str:
                step[0] = f"the {what} drive"
                condition = "manual" if practice else what
                mine = session_scenario(plan["scenario"], Session(args.participant, condition))
                if practice:
                    mine["duration_s"] = args.practice
                result = setup.drive(
                    validate_scenario(mine), condition, out, what, overrides=overrides
                )
                ended = _live_summary(result)
                return (
                    "done"
                    if ended in COMPLETE_ENDINGS
                    else "void"
                    if ended == "pedal_lost"
                    else "interrupted"
                )

            def confirm(msg: str) -> None:
                step[0] = "a prompt"
                input(msg)

            try:
                done = xp.run_protocol(
                    args.out, plan, args.participant, order, drive, confirm, input
                )
            except _NoPedal:
                return 1
    except KeyboardInterrupt:
        print(
            f"hsc-cosim: interrupted at {step[0]}; what was recorded is written; run the "
            "same command again to resume",
            file=sys.stderr,
        )
        return 130
    finally:
        setup.close()
    if done != "complete":
        return 130 if done == "interrupted" else 1
    print(
        f"participant {args.participant}: protocol complete; hsc-cosim analyze {args.out} "
        "builds the study's report"
    )
    return 0


def _writable_file(path: Path, flag: str) -> None:
    """A file that can be written at the end of a command: checked at its start."""
    import os

    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir() or not parent.is_dir() or not os.access(parent, os.W_OK):
        raise UsageError(f"{flag} {path}: not a file in a writable directory")


def _view(args: argparse.Namespace) -> int:
    from hsc_cosim.lab.view import Camera, run_view
    from hsc_cosim.lab.wire import parse_address, resolve_address

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        w = h = 0
    if not (160 <= w <= 7680 and 120 <= h <= 4320):
        return _fail(f"--size: WIDTHxHEIGHT within 160x120-7680x4320, not {args.size!r}")
    if not 1 <= args.fps <= 240 or (args.duration is not None and not 0 < args.duration <= 86400):
        return _fail("--fps must lie in [1, 240] and --duration in (0, 86400]")
    if args.screenshot is not None:
        _writable_file(args.screenshot, "--screenshot")
        if args.screenshot.suffix.lower() != ".png":
            return _fail(f"--screenshot {args.screenshot}: a .png file")
    peer = resolve_address(args.peer, "--peer") if args.peer else None
    try:
        stats = run_view(
            parse_address(args.listen),
            Camera(w, h),
            args.fps,
            args.duration,
            args.screenshot,
            peer,
            args.parent_pid,
        )
    except OSError as err:
        return _fail(f"--listen {args.listen}: {err.strerror or err}")
    print(
        f"view: {stats['frames']} frames at {stats['fps']:.1f} fps, {stats['scenes']} scenes, "
        f"{stats['dropped']} datagrams dropped, {stats['behind']} frames behind, last scene "
        f"{stats['last_seq']}"
    )
    return 0


def _pedal_check(args: argparse.Namespace) -> int:
    from hsc_cosim.lab.live import PedalCalibration, wait_for_pedal

    if not 0.05 <= args.sample <= 10:
        return _fail("--sample: must lie in [0.05, 10] s")
    _writable_file(args.out, "--out")
    link = _open_link(args)
    try:
        a = link.address
        print(f"pedal on {a[0]}:{a[1]}" if args.pedal == "udp" else "joystick", flush=True)
        if not wait_for_pedal(link, args.wait):
            print(f"hsc-cosim: error: no pedal reading within {args.wait:g} s", file=sys.stderr)
            return 1

        def reading(prompt: str) -> tuple[float, float]:
            input(prompt)
            acc, brk = [], []
            end = time.perf_counter() + args.sample
            while time.perf_counter() < end:
                link.wait_until(min(time.perf_counter() + 0.01, end))
                acc.append(link.latest.accelerator)
                brk.append(link.latest.brake)
            m = (sum(acc) / len(acc), sum(brk) / len(brk))
            seen = f"accelerator {min(acc):.3f}-{max(acc):.3f}, brake {min(brk):.3f}-{max(brk):.3f}"
            print(f"  accelerator {m[0]:.3f}  brake {m[1]:.3f}  (range seen: {seen})")
            return m

        try:
            rest = reading("Release both pedals, then press Enter: ")
            acc_full = reading("Hold the accelerator fully down, then press Enter: ")[0]
            brk_full = reading("Release it, hold the brake fully down, then press Enter: ")[1]
        except EOFError:
            return _fail(
                "pedal-check: the input ended at a prompt (it needs a terminal); nothing written"
            )
        try:
            cal = PedalCalibration(rest[0], acc_full, rest[1], brk_full)
        except ValueError as err:
            print(
                f"hsc-cosim: error: {err}: the pedal did not move; nothing written", file=sys.stderr
            )
            return 1
        cal.save(args.out, args.pedal)
    finally:
        link.close()
    print(f"wrote {args.out}: use it with hsc-cosim live --calibration {args.out}")
    return 0


def _emulator(args: argparse.Namespace) -> int:

    from hsc_cosim.lab.pedal_emulator import make_profile, run_emulator
    from hsc_cosim.lab.wire import resolve_address

    target = resolve_address(args.target, "--target")
    profile = make_profile(args.profile)
    pause = None
    if args.pause:
        start, _, length = args.pause.partition(":")
        try:
            pause = (float(start), float(length))
        except ValueError:
            pause = (math.nan, math.nan)
        if not (math.isfinite(pause[0]) and pause[0] >= 0 and 0 < pause[1] < 86_400):
            return _fail("--pause: START:LENGTH in seconds, START >= 0, LENGTH in (0, 86400)")
    if not (1 <= args.rate <= 10_000) or not (0 < args.duration <= 86_400) or args.every < 1:
        return _fail("--rate must lie in [1, 10000] Hz, --duration in (0, 86400] s, --every >= 1")

    def show(cmd: dict) -> None:
        if cmd["seq"] % args.every == 0:
            print(json.dumps(cmd), flush=True)

    print(f"sending {args.profile} to {target[0]}:{target[1]} at {args.rate:g} Hz", flush=True)
    with contextlib.ExitStack() as stack:
        record = None
        if args.record_scene is not None:
            f = stack.enter_context(args.record_scene.open("w", encoding="utf-8"))

            def record(scene: dict) -> None:
                f.write(json.dumps(scene, separators=(",", ":")) + "\n")

        stats = run_emulator(
            target, profile, args.rate, args.duration, pause, show, on_scene=record
        )
    print(
        f"sent {stats.sent} datagrams, received {stats.received} commands, {stats.scenes} "
        f"scenes, dropped {stats.dropped} stray datagrams"
    )
    return 0


def _replay(args: argparse.Namespace) -> int:
    import os

    from hsc_cosim.sumo.replay import replay

    if args.gui and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return _fail("--gui needs a display (DISPLAY is not set)")
    if not (0 < args.speed <= 1000) or not 1 <= args.every <= 10_000:
        return _fail("--speed must lie in (0, 1000] and --every in [1, 10000]")
    done = replay(args.run_dir, args.gui, args.speed if args.gui else None, args.every)
    err = done["max_position_error_m"]
    print(
        f"replayed {done['steps']} steps of {args.run_dir}"
        + ("" if err is None else f"; every car within {err:.3g} m of its recorded position")
    )
    return 0


COMMANDS = {
    "run": _run,
    "study": _study,
    "analyze": _analyze,
    "live": _live,
    "experiment": _experiment,
    "view": _view,
    "pedal-check": _pedal_check,
    "pedal-emulator": _emulator,
    "replay": _replay,
    "net": _net,
}


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM as Ctrl-C: the session writes what it recorded and the command exits 130."""
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    """Run a command; bad input is one line on stderr and exit status 2."""
    import signal

    previous = None
    try:
        args = _parser().parse_args(argv)
        args.argv = list(sys.argv[1:] if argv is None else argv)
        if args.command != "view":  # the view ends on SIGTERM itself, with its count
            previous = signal.signal(signal.SIGTERM, _interrupt)
        from hsc_cosim.session.record import SessionError
        from hsc_cosim.studies.plan import StudyError

        try:
            return COMMANDS[args.command](args)
        except (ScenarioError, StudyError, UsageError) as err:
            return _fail(str(err))
        except SessionError as err:  # the session failed while running: not the input
            print(f"hsc-cosim: error: {err}", file=sys.stderr)
            return 1
    except ValueError as err:  # a file or value the command cannot use (one line)
        return _fail(str(err).splitlines()[0] if str(err) else type(err).__name__)
    except RuntimeError as err:  # SUMO or netconvert refused the network
        print(f"hsc-cosim: error: {err}", file=sys.stderr)
        return 1
    except OSError as err:  # an output directory or file that cannot be used
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        return _fail(f"{where}{err.strerror or err}")
    except KeyboardInterrupt:
        print("hsc-cosim: interrupted; what was recorded is written", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
