"""Command line: ``hsc-cosim run | study | analyze | live | pedal-emulator | net``.

Bad input (a wrong scenario key, value or file) ends with one line on stderr naming
the problem and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from analysis.summary import summary_table
from hsc_cosim.config import CONDITIONS, ScenarioError, load_scenario, scenario_kind
from hsc_cosim.trajectory import FORMATS


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hsc-cosim", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run one session and write its run directory")
    r.add_argument("scenario", type=Path)
    r.add_argument("--condition", choices=CONDITIONS)
    r.add_argument("--seed", type=int)
    r.add_argument("--duration", type=float, help="session length [s]")
    r.add_argument("--out", type=Path, help="run directory")
    r.add_argument("--format", choices=FORMATS, default="parquet")
    r.add_argument("--participant", type=int, help="participant K of the population (1-based)")
    r.add_argument("--population-seed", type=int, help="seed of the participant population")
    r.add_argument("--pedal-trace", type=Path, help="CSV t_s,accelerator,brake to replay")
    r.add_argument("--penetration", type=float, help="highway: share of equipped cars")

    st = sub.add_parser("study", help="every participant x condition, in parallel, then analyze")
    st.add_argument("scenario", type=Path)
    st.add_argument("--participants", type=int, default=24)
    st.add_argument("--conditions", default="manual,haptic,automated")
    st.add_argument("--seed", type=int)
    st.add_argument("--population-seed", type=int)
    st.add_argument("--duration", type=float, help="session length [s]")
    st.add_argument("--out", type=Path, default=Path("results") / "study")
    st.add_argument("--workers", type=int, default=2)
    st.add_argument("--resume", action="store_true", help="skip complete sessions")
    st.add_argument("--scheduler", help="address of a Dask distributed scheduler")
    st.add_argument("--penetrations", default="0,0.02,0.05,0.1",
                    help="highway scenarios: shares of equipped cars")  # fmt: skip

    an = sub.add_parser("analyze", help="rebuild metrics, statistics, figures and report")
    an.add_argument("study_dir", type=Path)

    lv = sub.add_parser("live", help="drive a session with a live pedal, paced to wall-clock")
    lv.add_argument("scenario", type=Path)
    lv.add_argument("--condition", choices=("manual", "haptic", "automated"), required=True)
    lv.add_argument("--pedal", choices=("udp", "joystick"), default="udp")
    lv.add_argument("--listen", default="127.0.0.1:5005", help="HOST:PORT for pedal datagrams")
    lv.add_argument("--allow-remote", action="store_true", help="allow a non-loopback --listen")
    lv.add_argument("--peer", help="accept datagrams only from HOST:PORT (default: the first)")
    lv.add_argument("--timeout", type=float, default=0.2, help="pedal timeout [s]")
    lv.add_argument("--wait", type=float, default=30.0, help="wait for the first datagram [s]")
    lv.add_argument("--axes", default="0,1", help="joystick: accelerator,brake axis numbers")
    lv.add_argument("--invert-axes", action="store_true", help="joystick: pressed is -1")
    lv.add_argument("--gui", action="store_true", help="show the ring in sumo-gui")
    lv.add_argument("--seed", type=int)
    lv.add_argument("--duration", type=float, help="session length [s]")
    lv.add_argument("--participant", type=int)
    lv.add_argument("--out", type=Path)
    lv.add_argument("--format", choices=FORMATS, default="parquet")

    em = sub.add_parser("pedal-emulator", help="play a pedal over the live protocol")
    em.add_argument("--target", default="127.0.0.1:5005", help="HOST:PORT of hsc-cosim live")
    em.add_argument("--profile", default="drive", help="drive | constant:A[,B] | trace:FILE")
    em.add_argument("--rate", type=float, default=100.0, help="datagrams per second")
    em.add_argument("--duration", type=float, default=60.0, help="[s]")
    em.add_argument("--pause", help="START:LENGTH [s] without datagrams")
    em.add_argument("--every", type=int, default=50, help="print every N-th command")

    n = sub.add_parser("net", help="build a SUMO network")
    nsub = n.add_subparsers(dest="kind", required=True)
    ring = nsub.add_parser("ring", help="circular road (netconvert)")
    ring.add_argument("--radius", type=float, default=42.0, help="[m]")
    ring.add_argument("--lanes", type=int, default=1)
    ring.add_argument("--speed-limit", type=float, default=7.0, help="[m/s]")
    ring.add_argument("--out", type=Path, default=Path("."))
    hw = nsub.add_parser("highway", help="straight multi-lane highway with an on-ramp")
    hw.add_argument("--length", type=float, default=5000.0, help="[m]")
    hw.add_argument("--lanes", type=int, default=3)
    hw.add_argument("--speed-limit", type=float, default=33.33, help="[m/s]")
    hw.add_argument("--ramp-at", type=float, default=2000.0, help="merge position [m]")
    hw.add_argument("--accel-lane", type=float, default=250.0, help="acceleration lane [m]")
    hw.add_argument("--out", type=Path, default=Path("."))
    osm = nsub.add_parser("osm", help="import a local OpenStreetMap file (offline)")
    osm.add_argument("osm_file", type=Path)
    osm.add_argument("--out", type=Path, default=Path("."))
    return p


def _fail(msg: str) -> int:
    print(f"hsc-cosim: error: {msg}", file=sys.stderr)
    return 2


def _net(args: argparse.Namespace) -> int:
    from sumo_net.highway import build_highway, build_osm
    from sumo_net.ring import build_ring

    try:
        if args.kind == "ring":
            if args.radius <= 0 or not 1 <= args.lanes <= 4:
                return _fail("--radius must be positive and --lanes 1-4")
            ring = build_ring(args.out, args.radius, args.lanes, args.speed_limit)
            print(f"{ring.net_file}: loop {ring.length_m:.2f} m, {ring.lanes} lane(s)")
        elif args.kind == "highway":
            hw = build_highway(args.out, args.length, args.lanes, args.speed_limit,
                               args.ramp_at, accel_lane_m=args.accel_lane)  # fmt: skip
            print(f"{hw.net_file}: {hw.length_m:.1f} m, {hw.lanes} lanes, on-ramp at "
                  f"{hw.ramp_at_m:g} m, routes {'>'.join(hw.main_route)}")  # fmt: skip
        else:
            net = build_osm(args.osm_file, args.out)
            print(f"{net.net_file}: {net.edges} edges, {net.length_m / 1000:.2f} km of road")
    except ValueError as err:
        return _fail(str(err))
    return 0


def _highway(args: argparse.Namespace) -> int:
    from analysis.highway_metrics import highway_metrics
    from hsc_cosim.config import load_highway_scenario
    from hsc_cosim.highway import run_highway_session

    if args.condition == "idm":
        return _fail("highway scenarios take --condition manual, haptic or automated")
    if args.penetration is not None and not 0 <= args.penetration <= 1:
        return _fail("--penetration must lie in [0, 1]")
    scn = load_highway_scenario(
        args.scenario, seed=args.seed, duration_s=args.duration, penetration=args.penetration,
        condition=args.condition,
    )  # fmt: skip
    out = args.out or Path("results") / f"{scn.name}-{scn.condition}-p{scn.penetration:g}"
    result = run_highway_session(scn, out)
    info = result.run_info
    print(f"wrote {result.out_dir}: {info['vehicles_inserted']} vehicles "
          f"({info['equipped_inserted']} equipped), {info['real_time_factor']:.1f} x real time, "
          f"teleports {info['teleports']}, collisions {len(info['sumo_collisions'])}")  # fmt: skip
    m = highway_metrics(result.out_dir)
    print("  ".join(f"{k} {v:.3g}" for k, v in m.items() if isinstance(v, float)))
    return 0


def _with_population_seed(scn, seed: int | None):
    if seed is None:
        return scn
    if seed < 0:
        raise ScenarioError("--population-seed must be at least 0")
    return scn.model_copy(update={"population": scn.population.model_copy(update={"seed": seed})})


def _study(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from analysis.report import analyze
    from hsc_cosim.study import run_one, run_study

    highway = scenario_kind(args.scenario) == "highway"
    conditions = tuple(c for c in args.conditions.split(",") if c)
    bad = [c for c in conditions if c not in CONDITIONS or c == "idm"]
    if bad or not conditions:
        return _fail(f"--conditions: unknown or not a study condition: {','.join(bad) or '-'}")
    if args.participants < 1 or args.workers < 1:
        return _fail("--participants and --workers must be at least 1")
    if highway:
        from analysis.highway_report import analyze_highway
        from hsc_cosim.config import load_highway_scenario
        from hsc_cosim.study import highway_sessions, run_one_highway

        try:
            pens = [float(x) for x in args.penetrations.split(",")]
        except ValueError:
            return _fail("--penetrations: a comma-separated list of numbers in [0, 1]")
        if not pens or not all(0 <= x <= 1 for x in pens):
            return _fail("--penetrations: a comma-separated list of numbers in [0, 1]")
        scn = load_highway_scenario(args.scenario, seed=args.seed, duration_s=args.duration)
        todo, job, analyzer = highway_sessions(pens, conditions), run_one_highway, analyze_highway
    else:
        scn = load_scenario(args.scenario, seed=args.seed, duration_s=args.duration)
        scn = _with_population_seed(scn, args.population_seed)
        todo, job, analyzer = None, run_one, analyze
    total = len(todo) if todo is not None else args.participants * len(conditions)
    counts = {"ok": 0, "failed": 0}
    with tqdm(total=total, unit="run", desc="study", file=sys.stderr) as bar:

        def progress(row: dict) -> None:
            counts[row["status"]] = counts.get(row["status"], 0) + 1
            bar.update(1)
            bar.set_postfix(done=counts["ok"] + counts.get("skipped", 0), failed=counts["failed"])

        try:
            table = run_study(scn, args.out, args.participants, conditions, args.workers,
                              args.resume, args.scheduler, progress, job, todo)  # fmt: skip
        except KeyboardInterrupt:
            bar.close()
            print(f"hsc-cosim: interrupted; {counts['ok']} sessions complete in {args.out}, "
                  "rerun with --resume to finish", file=sys.stderr)  # fmt: skip
            return 130
    report = analyzer(args.out)
    failed = table[table["status"] == "failed"]
    print(f"{len(table) - len(failed)}/{len(table)} sessions complete, {len(failed)} failed")
    print(f"report: {report}")
    return 0


def _live(args: argparse.Namespace) -> int:
    import logging
    import os
    import signal
    import threading

    from hsc_cosim.live import (
        JoystickInput,
        LivePedals,
        LiveSession,
        LiveSupervision,
        Pacer,
        UdpPedalLink,
        parse_address,
    )
    from hsc_cosim.runner import SessionHooks, run_session

    logging.basicConfig(level=logging.INFO, format="hsc-cosim live: %(message)s")
    scn = load_scenario(
        args.scenario, seed=args.seed, duration_s=args.duration, participant=args.participant
    )
    if args.gui and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        return _fail("--gui needs a display (DISPLAY is not set)")
    if args.timeout <= 0 or args.wait <= 0:
        return _fail("--timeout and --wait must be positive")
    try:
        if args.pedal == "udp":
            peer = parse_address(args.peer) if args.peer else None
            link = UdpPedalLink(parse_address(args.listen), args.allow_remote, peer)
        else:
            axes = [int(a) for a in args.axes.split(",")]
            if len(axes) != 2:
                raise ValueError("--axes needs two axis numbers")
            link = JoystickInput(axes[0], axes[1], args.invert_axes)
    except OSError as err:
        return _fail(f"--listen {args.listen}: {err.strerror or err}")
    except ValueError as err:
        return _fail(str(err))
    try:
        print(f"waiting for the pedal on {link.address[0]}:{link.address[1]} ...", flush=True)
        give_up = time.perf_counter() + args.wait
        while link.latest is None and time.perf_counter() < give_up:
            link.wait_until(min(time.perf_counter() + 0.05, give_up))
        if link.latest is None:
            print(f"hsc-cosim: error: no pedal datagram within {args.wait:g} s", file=sys.stderr)
            return 1
        pacer = Pacer()
        live = LivePedals(link, pacer, args.timeout)
        source = LiveSupervision(live) if args.condition == "automated" else live
        session = LiveSession(link, pacer)
        stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        hooks = SessionHooks(session.on_substep, stop, session.info, args.gui)
        print(f"driving {args.condition} for {scn.duration_s:g} s; Ctrl-C ends the session")
        result = run_session(scn, args.condition, args.out, args.format, source, hooks)
    finally:
        link.close()
    info = result.run_info["live"]
    pacing = info["pacing"]
    print(f"wrote {result.out_dir}" + (" (interrupted)" if result.run_info["interrupted"] else ""))
    print(
        f"latency p50 {1e3 * info['latency_p50_s']:.3f} ms, p99 {1e3 * info['latency_p99_s']:.3f}"
        f" ms; late sub-steps {pacing['late_substeps']}/{pacing['substeps']}; drift "
        f"{1e3 * pacing['drift_s_per_min']:.3f} ms/min; pedal timeouts "
        f"{info['pedal_timeouts']['count']}; dropped datagrams "
        f"{info['link']['malformed'] + info['link']['version'] + info['link']['foreign_peer']}"
    )
    return 0


def _emulator(args: argparse.Namespace) -> int:
    from hsc_cosim.live import parse_address
    from hsc_cosim.pedal_emulator import make_profile, run_emulator

    try:
        target = parse_address(args.target)
        profile = make_profile(args.profile)
        pause = None
        if args.pause:
            start, _, length = args.pause.partition(":")
            pause = (float(start), float(length))
    except ValueError as err:
        return _fail(str(err))
    if args.rate <= 0 or args.duration <= 0 or args.every < 1:
        return _fail("--rate, --duration and --every must be positive")

    def show(cmd: dict) -> None:
        if cmd.get("seq", 0) % args.every == 0:
            print(json.dumps(cmd), flush=True)

    print(f"sending {args.profile} to {target[0]}:{target[1]} at {args.rate:g} Hz", flush=True)
    try:
        stats = run_emulator(target, profile, args.rate, args.duration, pause, show)
    except KeyboardInterrupt:
        return 130
    print(f"sent {stats.sent} datagrams, received {stats.received} commands")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "live":
            return _live(args)
        if args.command == "pedal-emulator":
            return _emulator(args)
        if args.command == "study":
            return _study(args)
        if args.command == "analyze":
            from analysis.report import analyze

            if not (args.study_dir / "runs").is_dir():
                return _fail(f"{args.study_dir}: not a study directory (no runs/)")
            print(f"report: {analyze(args.study_dir, recompute=True)}")
            return 0
        if args.command == "net":
            return _net(args)
        if scenario_kind(args.scenario) == "highway":
            return _highway(args)
        scn = load_scenario(
            args.scenario, seed=args.seed, duration_s=args.duration, participant=args.participant
        )
        scn = _with_population_seed(scn, args.population_seed)
        from hsc_cosim.pedal_sources import TracePedals
        from hsc_cosim.runner import run_session

        condition = args.condition or scn.condition
        source = None
        if args.pedal_trace is not None:
            if condition == "idm":
                return _fail("--pedal-trace needs a co-simulated condition, not idm")
            try:
                source = TracePedals.from_csv(args.pedal_trace)
            except ValueError as err:
                return _fail(str(err))
        result = run_session(scn, condition, args.out, args.format, source)
    except ScenarioError as err:
        return _fail(str(err))
    except RuntimeError as err:  # SUMO or netconvert failed: not the user's input
        print(f"hsc-cosim: error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {result.out_dir}")
    print(summary_table([(f"{condition} seed {scn.seed}", result.metrics)]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
