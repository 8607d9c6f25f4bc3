"""``hsc-cosim run``, ``replay`` and ``net``: one session, a recorded one played back, a
network built."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from hsc_cosim.cli.common import (
    Command,
    HelpFormatter,
    UsageError,
    fail,
    load,
    print_warnings,
    progress_bar,
    scenario_args,
    settings_of,
)
from hsc_cosim.scenario.conditions import CONDITIONS
from hsc_cosim.scenario.schema import MAX_SEED
from hsc_cosim.storage.atomic import FORMATS


def add_commands(cmd: Command) -> None:
    """The parsers of ``run``, ``replay`` and ``net``."""
    r = cmd("run", "run one session and write its run directory")
    scenario_args(r)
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

    r.set_defaults(handler=_run)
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

    rp.set_defaults(handler=_replay)
    _net_parser(cmd)


def _net_parser(cmd: Command) -> None:
    n = cmd("net", "build a SUMO network to open in sumo-gui or netedit")
    n.set_defaults(handler=_net)
    nsub = n.add_subparsers(dest="kind", required=True, metavar="KIND")
    ring = nsub.add_parser(
        "ring", help="circular road, as a ring session builds it", formatter_class=HelpFormatter
    )
    ring.add_argument("--radius", type=float, default=42.0, help="[m]")
    ring.add_argument("--lanes", type=int, default=1, help="1-4")
    ring.add_argument("--speed-limit", type=float, default=7.0, help="[m/s]")
    ring.add_argument("--out", type=Path, default=Path("."), help="directory")
    ring.add_argument("--force", action="store_true", help="replace an existing network file")
    hw = nsub.add_parser(
        "highway", help="straight multi-lane highway with an on-ramp", formatter_class=HelpFormatter
    )
    hw.add_argument("--length", type=float, default=5000.0, help="[m]")
    hw.add_argument("--lanes", type=int, default=3, help="1-6")
    hw.add_argument("--speed-limit", type=float, default=33.33, help="[m/s]")
    hw.add_argument("--ramp-at", type=float, default=2000.0, help="merge position [m]")
    hw.add_argument("--accel-lane", type=float, default=250.0, help="acceleration lane [m]")
    hw.add_argument("--out", type=Path, default=Path("."), help="directory")
    hw.add_argument("--force", action="store_true", help="replace an existing network file")
    osm = nsub.add_parser(
        "osm", help="import a local OpenStreetMap file (offline)", formatter_class=HelpFormatter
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
    from hsc_cosim.scenario.open_road import HighwayNetConfig
    from hsc_cosim.scenario.schema import NetworkConfig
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
            return fail(f"{args.out / n}: exists; use --force to replace it, or another --out")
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


def _run(args: argparse.Namespace) -> int:
    from hsc_cosim import api
    from hsc_cosim.analysis.summary import summary_table

    scn = load(args)[0]
    if args.pedal_trace is not None and CONDITIONS[args.condition or scn.condition].automated:
        print(
            "automated with a pedal trace: the automation drives until the trace "
            "presses a pedal beyond 5 %, then the trace drives"
        )
    with progress_bar(scn.duration_s) as progress:
        result = api.run(
            args.scenario,
            args.condition,
            args.out,
            settings_of(args),
            args.force,
            pedal_trace=args.pedal_trace,
            fmt=args.format,
            progress=progress,
        )
    info, m = result.run_info, result.metrics
    if info.get("kind", "ring") == "ring":
        print(f"wrote {result.out_dir} ({info['ended_by']})")
        print(summary_table([(f"{info['condition']} seed {info['seed']}", m)]))
    else:
        print(
            f"wrote {result.out_dir}: {info['vehicles_inserted']} vehicles "
            f"({info['equipped_inserted']} equipped), {info['real_time_factor']:.1f} x real "
            f"time, teleports {info['teleports']}, collisions {len(info['sumo_collisions'])}"
        )
        print("  ".join(f"{k} {v:.3g}" for k, v in m.items() if isinstance(v, float)))
    print_warnings(m)
    return 0


def _replay(args: argparse.Namespace) -> int:
    import os

    from hsc_cosim.sumo.replay import replay

    if args.gui and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return fail("--gui needs a display (DISPLAY is not set)")
    if not (0 < args.speed <= 1000) or not 1 <= args.every <= 10_000:
        return fail("--speed must lie in (0, 1000] and --every in [1, 10000]")
    done = replay(args.run_dir, args.gui, args.speed if args.gui else None, args.every)
    err = done["max_position_error_m"]
    print(
        f"replayed {done['steps']} steps of {args.run_dir}"
        + ("" if err is None else f"; every car within {err:.3g} m of its recorded position")
    )
    return 0
