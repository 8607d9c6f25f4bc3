"""Command line: ``hsc-cosim run | net``.

Bad input (a wrong scenario key, value or file) ends with one line on stderr naming
the problem and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from analysis.summary import summary_table
from hsc_cosim.config import CONDITIONS, ScenarioError, load_scenario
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

    n = sub.add_parser("net", help="build a SUMO network")
    nsub = n.add_subparsers(dest="kind", required=True)
    ring = nsub.add_parser("ring", help="circular road (netconvert)")
    ring.add_argument("--radius", type=float, default=42.0, help="[m]")
    ring.add_argument("--lanes", type=int, default=1)
    ring.add_argument("--speed-limit", type=float, default=7.0, help="[m/s]")
    ring.add_argument("--out", type=Path, default=Path("."))
    return p


def _fail(msg: str) -> int:
    print(f"hsc-cosim: error: {msg}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "net":
            from sumo_net.ring import build_ring

            if args.radius <= 0 or args.lanes < 1:
                return _fail("--radius must be positive and --lanes at least 1")
            ring = build_ring(args.out, args.radius, args.lanes, args.speed_limit)
            print(f"{ring.net_file}: loop {ring.length_m:.2f} m, {ring.lanes} lane(s)")
            return 0
        scn = load_scenario(
            args.scenario, seed=args.seed, duration_s=args.duration, participant=args.participant
        )
        if args.population_seed is not None:
            if args.population_seed < 0:
                return _fail("--population-seed must be at least 0")
            population = scn.population.model_copy(update={"seed": args.population_seed})
            scn = scn.model_copy(update={"population": population})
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
