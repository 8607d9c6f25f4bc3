"""``hsc-cosim study`` and ``analyze``: many sessions in parallel, their report, and
the study's expectations checked (``--expect``, ``--junit``) for CI."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from hsc_cosim.cli.common import Command, UsageError, scenario_args, settings_of
from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
from hsc_cosim.scenario.load import parse_set
from hsc_cosim.scenario.open_road import OPEN_ROAD_RATES
from hsc_cosim.scenario.schema import MAX_SEED

DEFAULT_PENETRATIONS = ",".join(f"{p:g}" for p in OPEN_ROAD_RATES)


def add_commands(cmd: Command) -> None:
    """The parsers of ``study`` and ``analyze``."""
    _study_parser(cmd)
    an = cmd("analyze", "rebuild metrics, statistics, figures and report of a study")
    an.add_argument("study_dir", type=Path, help="a study directory (with study.json)")
    an.add_argument(
        "--compare",
        type=Path,
        metavar="STUDY_DIR",
        help="ring studies: put another study's participants beside these (human beside synthetic)",
    )
    an.add_argument("--pdf", action="store_true", help="every figure also as a vector PDF")
    an.add_argument(
        "--force", action="store_true", help="analyse again even if nothing changed since"
    )
    an.set_defaults(handler=_analyze)


def _study_parser(cmd: Command) -> None:
    st = cmd("study", "every participant x condition, in parallel, then analyze")
    scenario_args(st)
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
        "condition, a highway share or controller=KIND; the mean over its sessions) or "
        "against a baseline of the study, 0.05:stop_and_go_share<=0:-10%% (the paired "
        "change's 95 %% interval; repeatable): exit status 1 if one fails",
    )
    st.add_argument(
        "--junit",
        type=Path,
        metavar="FILE",
        help="write the --expect results as JUnit XML (for CI systems)",
    )

    st.set_defaults(handler=_study)


def _names(text: str) -> list[str]:
    """``a,b,c`` -> its names (the study checks them: which, and without repeats)."""
    return [c.strip() for c in text.split(",") if c.strip()] or [text]


def _penetrations(text: str) -> list[float]:
    """``0,0.05`` -> the shares (the study checks them: in [0, 1], distinct)."""
    try:
        return [float(x) + 0.0 for x in text.split(",")]  # + 0.0: -0 is 0
    except ValueError:
        raise UsageError(
            "--penetrations: a comma-separated list of distinct numbers in [0, 1]"
        ) from None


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


def _grid(args: argparse.Namespace) -> dict[str, list]:
    """``--grid KEY=V1,V2,...`` (repeatable) -> key -> values (the study checks each
    value on the scenario as ``--set`` would)."""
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
    return grid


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
    from hsc_cosim.analysis.paired import check_study
    from hsc_cosim.studies.expect import write_junit

    results = check_study(expectations, args.out)
    for r in results:
        print(f"expect {r.name}: {r.text}: {'ok' if r.held else 'FAILED'}")
    if args.junit is not None:
        write_junit(results, args.junit, f"hsc-cosim study {args.out}")
    return 0 if all(r.held for r in results) else 1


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


def _expectations(args: argparse.Namespace, req) -> list:
    """The study's ``--expect`` checked before anything runs (one line and exit 2 if not)."""
    from hsc_cosim.metrics.registry import metric_keys
    from hsc_cosim.studies.expect import group_key, parse_expect

    if not args.expect:
        if args.junit is not None:
            raise UsageError("--junit: needs at least one --expect")
        return []
    if req.population_seeds is not None:
        raise UsageError("--expect: not with --population-seeds (expect of one study)")
    if args.junit is not None:
        _junit_target(args)
    todo = req.todo or []
    kinds = [s.controller for s in todo if s.controller] + req.grid.get("controller.kind", [])
    groups = {group_key(c): "condition" for c in req.conditions}
    groups |= {group_key(str(s.penetration)): "penetration" for s in todo}
    groups |= {group_key(f"controller={k}"): "controller" for k in kinds if todo}
    try:
        return [parse_expect(text, groups, metric_keys(req.scn.kind)) for text in args.expect]
    except ValueError as err:
        raise UsageError(str(err)) from None


def _request(args: argparse.Namespace):
    """The study the flags ask for, checked (:func:`hsc_cosim.api.prepare_study`)."""
    from hsc_cosim import api

    def parsed(flag: str, parse: Callable):
        text = getattr(args, flag)
        return None if text is None else parse(text)

    return api.prepare_study(
        args.scenario,
        args.out,
        settings_of(args),
        participants=args.participants,
        conditions=_names(args.conditions),
        workers=args.workers,
        resume=args.resume,
        force=args.force,
        penetrations=parsed("penetrations", _penetrations),
        controllers=parsed("controllers", _names),
        traffic_seeds=parsed("traffic_seeds", lambda t: _seeds(t, "--traffic-seeds")),
        grid=_grid(args),
        population_seeds=parsed("population_seeds", _seeds),
        scheduler=args.scheduler,
    )


def _progress(total: int) -> tuple[Callable[[dict], None], list]:
    """A study's progress callback and its bar (made at the first finished session,
    after the directory was accepted; no rate: resumed sessions come at once)."""
    from tqdm import tqdm

    counts = {"ok": 0, "failed": 0, "skipped": 0}
    bars: list = []

    def progress(row: dict) -> None:
        if not bars:
            bar_format = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]"
            bars.append(
                tqdm(total=total, unit="run", desc="study", file=sys.stderr, bar_format=bar_format)
            )
        counts[row["status"]] = counts.get(row["status"], 0) + 1
        bars[0].update(1)
        bars[0].set_postfix(done=counts["ok"] + counts["skipped"], failed=counts["failed"])

    return progress, bars


def _quiet_distributed() -> None:
    """Dask distributed's own tracebacks never flood the console."""
    import logging

    import distributed  # noqa: F401  (it configures its loggers on import)

    for name in ["tornado", *logging.root.manager.loggerDict]:
        if name.split(".")[0] in ("distributed", "tornado"):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def _complete(req) -> tuple[int, int]:
    """Sessions complete on disk, and in all, of the study (of each population's)."""
    from hsc_cosim.studies.plan import complete_sessions

    pops = req.population_seeds
    dirs = [req.out / f"pop{seed}" for seed in pops] if pops else [req.out]
    counts = [complete_sessions(d) for d in dirs if (d / "study.json").exists()]
    return sum(c[0] for c in counts), sum(c[1] for c in counts)


def _study(args: argparse.Namespace) -> int:
    from hsc_cosim import api
    from hsc_cosim.studies.run import StudyFailed, invocation

    req = _request(args)
    expectations = _expectations(args, req)
    pops = req.population_seeds
    progress, bars = _progress(req.n_sessions * (len(pops) if pops else 1))
    if req.scheduler is not None:
        _quiet_distributed()
    failed = None
    try:
        report = api.execute_study(req, progress, invocation(args.argv, args.scenario))
    except StudyFailed as err:
        report, failed = err.report, err
    except KeyboardInterrupt:
        done, n = _complete(req)
        print(
            f"\nhsc-cosim: interrupted; {done} of {n} sessions complete in {args.out}; "
            "rerun with --resume to finish",
            file=sys.stderr,
        )
        return 130
    finally:
        for bar in bars:
            bar.close()
    done, total = (failed.done, failed.total) if failed else _complete(req)
    tail = f", {len(pops)} populations" if pops else ""
    print(f"{done}/{total} sessions complete, {total - done} failed{tail}")
    print(f"report: {report}")
    code = 0 if pops else _check_expectations(args, expectations)
    where = args.out / "pop*" if pops else args.out
    return _failed_sessions(where, total - done, total) or code


def _analyze(args: argparse.Namespace) -> int:
    from hsc_cosim import api

    options = {"recompute": True, "compare": args.compare, "pdf": args.pdf}
    report = None if args.force else api.current_analysis(args.study_dir, **options)
    if report is not None:
        print(
            f"hsc-cosim: {args.study_dir}: unchanged since its analysis (its files, the code "
            "and the options): nothing to do (--force analyses it again)"
        )
    print(f"report: {report or api.analyze_study(args.study_dir, **options)}")
    return 0
