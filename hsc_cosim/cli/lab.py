"""The lab's commands: ``live`` and ``experiment`` (people on a pedal), ``view`` (the
driver's view), ``pedal-check`` (a pedal's calibration) and ``pedal-emulator``."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from pathlib import Path

from hsc_cosim.cli.common import (
    Command,
    fail,
    pedal_args,
    pedal_options,
    scenario_args,
    settings_of,
    view_args,
    view_options,
    writable_file,
)
from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
from hsc_cosim.storage.atomic import FORMATS
from hsc_cosim.storage.rundir import COMPLETE_ENDINGS


def add_commands(cmd: Command) -> None:
    """The parsers of the lab's commands."""
    lv = cmd("live", "drive a session with a live pedal, paced to wall-clock time")
    scenario_args(lv, live=True)
    lv.add_argument(
        "--condition", choices=PAPER_CONDITIONS, required=True, help="who drives the ego"
    )
    pedal_args(lv)
    view_args(lv)
    lv.add_argument("--participant", type=int, help="participant K (recorded)")
    lv.add_argument("--out", type=Path, help="run directory")
    lv.add_argument("--format", choices=FORMATS, default="parquet", help="table format")

    lv.set_defaults(handler=_live)
    ex = cmd(
        "experiment",
        "one participant through the paper's protocol: practice, three conditions, questionnaires",
    )
    scenario_args(ex, live=True)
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
    pedal_args(ex)
    view_args(ex)

    ex.set_defaults(handler=_experiment)
    _device_parsers(cmd)


def _device_parsers(cmd: Command) -> None:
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

    vw.set_defaults(handler=_view)
    pc = cmd("pedal-check", "show a pedal's live positions and write its calibration")
    pedal_args(pc, calibration=False)
    pc.add_argument(
        "--out",
        type=Path,
        default=Path("pedal-calibration.json"),
        help="calibration file for live and experiment --calibration",
    )
    pc.add_argument("--sample", type=float, default=0.5, help="averaging per reading [s]")

    pc.set_defaults(handler=_pedal_check)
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

    em.set_defaults(handler=_emulator)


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


def _live(args: argparse.Namespace) -> int:
    import logging

    from hsc_cosim import api
    from hsc_cosim.lab.setup import NoPedal

    logging.basicConfig(level=logging.INFO, format="hsc-cosim live: %(message)s")
    try:
        result = api.live(
            args.scenario,
            args.condition,
            args.out,
            settings_of(args),
            pedal=pedal_options(args),
            view=view_options(args),
            fmt=args.format,
            force=args.force,
        )
    except NoPedal as err:
        print(f"hsc-cosim: error: {err}", file=sys.stderr)
        return 1
    ended = _live_summary(result)
    return 130 if ended == "interrupted" else 0 if ended in COMPLETE_ENDINGS else 1


def _experiment(args: argparse.Namespace) -> int:
    import logging

    from hsc_cosim import api
    from hsc_cosim.lab.experiment import ProtocolInterrupted
    from hsc_cosim.lab.setup import NoPedal
    from hsc_cosim.studies.run import invocation

    logging.basicConfig(level=logging.INFO, format="hsc-cosim experiment: %(message)s")
    if args.force:
        return fail("--force: an experiment resumes what is done; use another --out to start over")
    try:
        done = api.experiment(
            args.scenario,
            args.out,
            args.participant,
            settings_of(args),
            order=args.order,
            practice_s=args.practice,
            pedal=pedal_options(args),
            view=view_options(args),
            on_drive=_live_summary,
            started=invocation(args.argv, args.scenario),
        )
    except NoPedal as err:
        print(f"hsc-cosim: error: {err}", file=sys.stderr)
        return 1
    except ProtocolInterrupted as err:
        print(
            f"hsc-cosim: interrupted at {err.where}; what was recorded is written; run the "
            "same command again to resume",
            file=sys.stderr,
        )
        return 130
    if done != "complete":
        return 130 if done == "interrupted" else 1
    print(
        f"participant {args.participant}: protocol complete; hsc-cosim analyze {args.out} "
        "builds the study's report"
    )
    return 0


def _view(args: argparse.Namespace) -> int:
    from hsc_cosim.lab.view import Camera, run_view
    from hsc_cosim.lab.wire import parse_address, resolve_address

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        w = h = 0
    if not (160 <= w <= 7680 and 120 <= h <= 4320):
        return fail(f"--size: WIDTHxHEIGHT within 160x120-7680x4320, not {args.size!r}")
    if not 1 <= args.fps <= 240 or (args.duration is not None and not 0 < args.duration <= 86400):
        return fail("--fps must lie in [1, 240] and --duration in (0, 86400]")
    if args.screenshot is not None:
        writable_file(args.screenshot, "--screenshot")
        if args.screenshot.suffix.lower() != ".png":
            return fail(f"--screenshot {args.screenshot}: a .png file")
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
        return fail(f"--listen {args.listen}: {err.strerror or err}")
    print(
        f"view: {stats['frames']} frames at {stats['fps']:.1f} fps, {stats['scenes']} scenes, "
        f"{stats['dropped']} datagrams dropped, {stats['behind']} frames behind, last scene "
        f"{stats['last_seq']}"
    )
    return 0


def _pedal_check(args: argparse.Namespace) -> int:
    from hsc_cosim.lab.pedal_calibration import PedalCalibration
    from hsc_cosim.lab.pedal_link import wait_for_pedal
    from hsc_cosim.lab.setup import open_link

    if not 0.05 <= args.sample <= 10:
        return fail("--sample: must lie in [0.05, 10] s")
    writable_file(args.out, "--out")
    link = open_link(pedal_options(args))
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
            return fail(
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
            return fail("--pause: START:LENGTH in seconds, START >= 0, LENGTH in (0, 86400)")
    if not (1 <= args.rate <= 10_000) or not (0 < args.duration <= 86_400) or args.every < 1:
        return fail("--rate must lie in [1, 10000] Hz, --duration in (0, 86400] s, --every >= 1")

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
