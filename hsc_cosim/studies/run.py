"""A study: every participant x condition session, in parallel worker processes.

libsumo allows one simulation per process, so sessions run in worker processes (a local
process pool, or the workers of a Dask distributed cluster), each session in its own run
directory ``DIR/runs/<participant>-<condition>/``.

A study directory says what it is: ``study.json`` records the scenario, the command
line's overrides, the sessions and the build (version and source digest). A study is
resumed only with the same settings and build, and one process at a time writes a study
directory (a lock that ends with the process). A session is complete when its run
directory verifies (:func:`hsc_cosim.storage.rundir.verify_run`: ``run.json`` ran to its end and
every file matches its recorded SHA-256) and was made with the study's settings, so a
truncated, stale or foreign run is never counted. A session that fails, or whose worker
dies, is recorded with its reason in ``DIR/sessions.csv`` and does not stop the others;
workers end with the study's process.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
from hsc_cosim.scenario.kinds import AnyScenario
from hsc_cosim.storage.atomic import read_json, shielded, write_csv, write_json
from hsc_cosim.storage.rundir import claimed, clear, locked
from hsc_cosim.studies.plan import (
    DERIVED,
    MANIFEST,
    POPULATIONS,
    POPULATIONS_TREE,
    PROVENANCE,
    RESUME_HINT,
    SESSION_COLUMNS,
    STUDY_TREE,
    Session,
    StudyError,
    check_plan,
    check_session,
    foreign,
    make_plan,
    refuse_human,
    ring_sessions,
    run_dir,
    same_study,
    with_grid,
)

if TYPE_CHECKING:  # pandas is imported where a table is built
    import pandas as pd
from hsc_cosim.studies.workers import _connect, _dask, _failed, _local, run_one


def invocation(argv: Sequence[str], scenario_file: str | Path | None) -> dict:
    """How a study was started, for its report: the command, where, when, on what.

    ``command`` is the command line as typed (``hsc-cosim`` and ``argv``), with the
    scenario file's SHA-256, the commit of the source checkout (None outside a git
    checkout; ``dirty`` when it has uncommitted changes) and the machine.
    """
    import datetime
    import hashlib
    import platform
    import shlex
    import subprocess

    digest = None
    if scenario_file is not None and Path(scenario_file).is_file():
        digest = hashlib.sha256(Path(scenario_file).read_bytes()).hexdigest()
    root = Path(__file__).resolve().parents[2]  # the checkout, when it is one
    commit = None
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        git = ["git", "-C", str(root)]
        head = subprocess.run(
            [*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            [*git, "status", "--porcelain", "--", "."], capture_output=True, text=True, timeout=5
        ).stdout.strip()
        commit = head + (" (dirty)" if dirty else "")
    cpu = ""
    with contextlib.suppress(OSError), Path("/proc/cpuinfo").open() as f:
        cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), "")
    return {
        "command": shlex.join(["hsc-cosim", *argv]),
        "cwd": os.getcwd(),
        "started_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "scenario_file": str(scenario_file) if scenario_file is not None else None,
        "scenario_sha256": digest,
        "commit": commit,
        "machine": {
            "platform": platform.platform(),
            "cpu": cpu or platform.processor(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
    }


def record_invocation(out: Path, started: dict | None, resumed: bool) -> None:
    """Write ``provenance.json``: the study's invocations, the first one the study's own."""
    if started is None:
        return
    before: list = []
    if resumed:
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            before = list(read_json(Path(out) / PROVENANCE)["invocations"])
    write_json({"invocations": [*before, started]}, Path(out) / PROVENANCE)


class StudyFailed(RuntimeError):
    """Sessions of a study failed (each one's reason in ``sessions.csv``); the study and
    its report are written, and ``resume`` (``--resume``) runs them again."""

    def __init__(self, report: Path, done: int, total: int, where: Path) -> None:
        super().__init__(
            f"{where}: {total - done} of {total} sessions failed (each one's reason in "
            f"{where / 'sessions.csv'}; report {report}); resume=True runs them again"
        )
        self.report, self.done, self.total, self.where = report, done, total, where


def plan_study(
    scn: AnyScenario,
    *,
    participants: int = 24,
    conditions: Iterable[str] = PAPER_CONDITIONS,
    todo: list[Session] | None = None,
    overrides: Sequence[str] = (),
    grid: dict[str, list] | None = None,
) -> tuple[list[Session], dict]:
    """The sessions and the ``study.json`` of a study (:func:`run_study`'s arguments),
    checked as :func:`~hsc_cosim.studies.plan.read_plan` checks a manifest (:class:`StudyError`
    if not: no study directory is ever left that cannot be analysed or resumed).
    Nothing is written."""
    todo = list(todo) if todo is not None else ring_sessions(participants, tuple(conditions))
    todo = with_grid(todo, grid or {})
    plan = make_plan(scn, todo, overrides, grid=grid)
    try:
        check_plan(plan)
    except (ValueError, KeyError, TypeError) as err:
        raise StudyError(f"cannot make this study ({err})") from None
    return todo, plan


def run_study(
    scn: AnyScenario,
    out: Path,
    *,
    participants: int = 24,
    conditions: Iterable[str] = PAPER_CONDITIONS,
    workers: int = 2,
    resume: bool = False,
    scheduler: str | None = None,
    progress: Callable[[dict], None] | None = None,
    job: Callable | None = None,
    todo: list[Session] | None = None,
    force: bool = False,
    overrides: Sequence[str] = (),
    started: dict | None = None,
    grid: dict[str, list] | None = None,
) -> pd.DataFrame:
    """Run the study into ``out`` and write ``out/sessions.csv``; return that table.

    ``out``: a new (or empty) study directory; with ``resume`` a study of the same
    settings and build, whose complete sessions are skipped (:func:`check_session`); with
    ``force`` any study (replaced). The sessions: participants 1..N, each in every
    condition, or ``todo`` (an open road's), each once per combination of ``grid``
    (dotted scenario key -> values, :func:`hsc_cosim.studies.plan.with_grid`). They run
    on ``workers`` local processes or the Dask ``scheduler``, each as ``job(scenario_dict,
    session, out, overrides) -> row`` (a module-level function; default
    :func:`hsc_cosim.studies.workers.run_one`); ``progress`` sees every finished row.
    ``overrides`` (``KEY=VALUE``) are recorded in ``study.json``, ``started``
    (:func:`invocation`) in ``provenance.json``.

    Raises :class:`StudyError` if ``out`` holds another study (without ``force``), a
    different one (``resume``) or the scheduler cannot be reached; ``DirectoryError`` if
    another process writes ``out``; ``KeyboardInterrupt`` after writing ``sessions.csv``.
    """
    from hsc_cosim.sumo.launch import sumo_path

    refuse_unguarded_main("run_study")
    out = sumo_path(Path(out))
    todo, plan = plan_study(
        scn,
        participants=participants,
        conditions=conditions,
        todo=todo,
        overrides=overrides,
        grid=grid,
    )
    job = job or run_one
    refuse_human(out, "study")
    resuming = resume and (out / MANIFEST).exists()
    if not resuming:  # refused before the scheduler is reached or anything written
        clear(out, STUDY_TREE, force, "study", RESUME_HINT, delete=False)
    client = _connect(scheduler) if scheduler else None  # before the directory is touched
    taken = (
        locked(out, "study") if resuming else claimed(out, STUDY_TREE, force, "study", RESUME_HINT)
    )
    try:
        with taken:
            if resuming:
                same_study(plan, out)
            else:
                write_json(plan, out / MANIFEST)
            record_invocation(out, started, resuming)
            for name in DERIVED:
                (out / name).unlink(missing_ok=True)
            return _execute(out, plan, todo, job, workers, resume, client, progress)
    finally:
        if client is not None:
            client.close()


def refuse_unguarded_main(what: str) -> None:
    """:class:`StudyError` if a script calls ``what`` at its top level outside ``if
    __name__ == "__main__":``.

    The study's workers are spawned processes, which import the calling script again
    (Python's multiprocessing, "Safe importing of main module"): unguarded, every worker
    would start the study once more and die. A worker that gets here anyway (a script
    this check could not read) says so in one line and exits.
    """
    import ast

    main = sys.modules.get("__main__")
    if getattr(main, "__name__", "") == "__mp_main__":  # a worker importing the script
        print(
            f"hsc-cosim: error: a worker process imported {getattr(main, '__file__', '')} "
            f'and reached {what}: call it under if __name__ == "__main__":',
            file=sys.stderr,
            flush=True,
        )
        os._exit(2)
    file = getattr(main, "__file__", None)
    frame = sys._getframe(1)
    while frame is not None and not (
        frame.f_globals is vars(main) and frame.f_code.co_name == "<module>"
    ):
        frame = frame.f_back
    if frame is None or not file or not str(file).endswith(".py"):
        return  # not from a script's top level (a notebook, a function, the command line)
    try:
        tree = ast.parse(Path(file).read_text(encoding="utf-8"))
    except (OSError, SyntaxError, ValueError):
        return
    line = frame.f_lineno

    def main_guard(node: ast.AST) -> bool:
        t = node.test if isinstance(node, ast.If) else None
        if not (isinstance(t, ast.Compare) and len(t.ops) == 1 and isinstance(t.ops[0], ast.Eq)):
            return False
        sides = [t.left, *t.comparators]
        return {type(x) for x in sides} == {ast.Name, ast.Constant} and all(
            x.id == "__name__" if isinstance(x, ast.Name) else x.value == "__main__" for x in sides
        )

    if not any(
        main_guard(n) and n.body[0].lineno <= line <= (n.body[-1].end_lineno or line)
        for n in ast.walk(tree)
    ):
        raise StudyError(
            f"{file}, line {line}: {what} is called outside if __name__ == "
            '"__main__": (the study\'s worker processes import the script '
            "again and would run it once more); put the call under that "
            "guard"
        )


def _execute(
    out: Path,
    plan: dict,
    todo: list[Session],
    job: Callable,
    workers: int,
    resume: bool,
    client: object | None,
    progress: Callable[[dict], None] | None,
) -> pd.DataFrame:
    """Run the sessions that are not complete; write ``sessions.csv`` however it ends."""
    pending, rows = [], []
    for s in todo:
        if resume and check_session(out, plan, s)[1] is None:
            rows.append(_failed(s, "complete", "skipped") | {"wall_time_s": 0.0})
            if progress is not None:
                progress(rows[-1])
        else:
            pending.append(s)
    scenario, overrides = plan["scenario"], plan["overrides"]
    stream = (  # a worker elsewhere writes where this process means: an absolute path
        _dask(pending, scenario, str(Path(out).resolve()), client, job, overrides)
        if client is not None
        else _local(pending, scenario, str(out), max(1, workers), job, overrides)
    )
    try:
        for row in stream:
            rows.append(row)
            if progress is not None:
                progress(row)
    finally:
        with shielded("the interrupted sessions"):
            stream.close()  # an interrupt here: the sessions in flight end first
        with shielded(f"{out}/sessions.csv"):
            table = _session_table(out, plan, todo, rows)
    return table


def _session_table(out: Path, plan: dict, todo: list[Session], rows: list[dict]):
    """Write ``sessions.csv``: the rows reported, and for the sessions never reported (an
    interrupted study) what is on disk: complete, unfinished (it ran: the reason), or
    not started."""
    import pandas as pd

    by_name = {s.name: s for s in todo}
    for r in rows:  # a lost result (a lost scheduler) of a session that is complete on disk
        if r["status"] == "failed":
            if check_session(out, plan, by_name[r["session"]])[1] is None:
                r |= {"status": "ok", "reason": f"complete on disk ({r['reason'][:80]})"}
        elif r["status"] == "ok":  # ran to its end, but is it this study's? (as analyze asks)
            s = by_name[r["session"]]
            try:
                reason = foreign(run_dir(out, s), plan, s, read_json(run_dir(out, s) / "run.json"))
            except (OSError, ValueError) as err:
                reason = f"{run_dir(out, s)}/run.json: {err}"
            if reason is not None:
                r |= {"status": "failed", "reason": reason}
    seen = {r["session"] for r in rows}
    for s in todo:
        if s.name not in seen:
            info, reason = check_session(out, plan, s)
            if reason is None:
                rows.append(_failed(s, "", "ok"))
            else:
                ran = info is not None or run_dir(out, s).exists()
                rows.append(_failed(s, reason if ran else "not started", "interrupted"))
    table = pd.DataFrame(rows, columns=list(SESSION_COLUMNS))
    order = {s.name: i for i, s in enumerate(todo)}
    table = table.sort_values("session", key=lambda c: c.map(order)).reset_index(drop=True)
    write_csv(table, out / "sessions.csv")
    return table


def run_populations(
    scn: AnyScenario,
    out: Path,
    *,
    seeds: Sequence[int],
    participants: int,
    conditions: Iterable[str],
    workers: int = 2,
    resume: bool = False,
    force: bool = False,
    overrides: Sequence[str] = (),
    progress: Callable[[dict], None] | None = None,
    started: dict | None = None,
) -> list[pd.DataFrame]:
    """One study per population seed into ``out/pop<seed>/``; return their session tables.

    ``out/populations.json`` lists the seeds (``hsc-cosim analyze`` pools them). Each
    population's study is its own study directory (manifest, lock, resume) with the
    scenario's ``population.seed`` replaced.
    """
    out = Path(out)
    resuming = resume and (out / POPULATIONS).exists()
    tables = []
    taken = (
        locked(out, "validation")
        if resuming
        else claimed(out, POPULATIONS_TREE, force, "validation", RESUME_HINT)
    )
    with taken:
        if resuming:
            stored = read_json(out / POPULATIONS)
            if stored.get("seeds") != list(seeds):
                raise StudyError(f"--resume: {out} holds population seeds {stored.get('seeds')}")
        else:
            write_json({"seeds": list(seeds)}, out / POPULATIONS)
        for seed in seeds:
            pop = scn.model_copy(
                update={"population": scn.population.model_copy(update={"seed": seed})}
            )
            tables.append(
                run_study(
                    pop,
                    out / f"pop{seed}",
                    participants=participants,
                    conditions=conditions,
                    workers=workers,
                    resume=resume,
                    progress=progress,
                    overrides=[*overrides, f"population.seed={seed}"],
                    started=started,
                )
            )
    return tables
