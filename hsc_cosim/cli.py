"""Command line: ``hsc-cosim run | study | analyze | net``.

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

    an = sub.add_parser("analyze", help="rebuild metrics, statistics, figures and report")
    an.add_argument("study_dir", type=Path)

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


def _with_population_seed(scn, seed: int | None):
    if seed is None:
        return scn
    if seed < 0:
        raise ScenarioError("--population-seed must be at least 0")
    return scn.model_copy(update={"population": scn.population.model_copy(update={"seed": seed})})


def _study(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from analysis.report import analyze
    from hsc_cosim.study import run_study

    conditions = tuple(c for c in args.conditions.split(",") if c)
    bad = [c for c in conditions if c not in CONDITIONS or c == "idm"]
    if bad or not conditions:
        return _fail(f"--conditions: unknown or not a study condition: {','.join(bad) or '-'}")
    if args.participants < 1 or args.workers < 1:
        return _fail("--participants and --workers must be at least 1")
    scn = load_scenario(args.scenario, seed=args.seed, duration_s=args.duration)
    scn = _with_population_seed(scn, args.population_seed)
    total = args.participants * len(conditions)
    counts = {"ok": 0, "failed": 0}
    with tqdm(total=total, unit="run", desc="study", file=sys.stderr) as bar:

        def progress(row: dict) -> None:
            counts[row["status"]] = counts.get(row["status"], 0) + 1
            bar.update(1)
            bar.set_postfix(done=counts["ok"] + counts.get("skipped", 0), failed=counts["failed"])

        try:
            table = run_study(scn, args.out, args.participants, conditions, args.workers,
                              args.resume, args.scheduler, progress)  # fmt: skip
        except KeyboardInterrupt:
            bar.close()
            print(f"hsc-cosim: interrupted; {counts['ok']} sessions complete in {args.out}, "
                  "rerun with --resume to finish", file=sys.stderr)  # fmt: skip
            return 130
    report = analyze(args.out)
    failed = table[table["status"] == "failed"]
    print(f"{len(table) - len(failed)}/{len(table)} sessions complete, {len(failed)} failed")
    print(f"report: {report}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "study":
            return _study(args)
        if args.command == "analyze":
            from analysis.report import analyze

            if not (args.study_dir / "runs").is_dir():
                return _fail(f"{args.study_dir}: not a study directory (no runs/)")
            print(f"report: {analyze(args.study_dir, recompute=True)}")
            return 0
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
