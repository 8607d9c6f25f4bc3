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
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from hsc_cosim.scenario.conditions import PAPER_CONDITIONS
from hsc_cosim.scenario.kinds import KINDS
from hsc_cosim.scenario.load import validate_scenario
from hsc_cosim.scenario.schema import AnyScenario
from hsc_cosim.storage.atomic import (
    read_json,
    release_signals,
    shielded,
    signals_held,
    write_csv,
    write_json,
)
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
    differences,
    foreign,
    make_plan,
    plan_sessions,
    read_plan,
    refuse_human,
    remove_derived,
    run_dir,
    same_study,
    session_scenario,
    sessions,
    with_grid,
)

if TYPE_CHECKING:  # pandas is imported where a table is built
    import pandas as pd

_SUMO_LOCK = threading.Lock()  # one libsumo simulation per process, even with worker threads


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


@contextlib.contextmanager
def _quiet_console() -> Iterator[None]:
    """Send this process's console (fds 1 and 2) to /dev/null for a while.

    SUMO writes its warnings (collisions, emergency braking) to the console and to the
    session's ``sumo/sumo.log``; in a worker only the log should get them, so they never
    print through the study's progress bar.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


def _guarded(s: Session, work: Callable[[threading.Event], object]) -> dict:
    """The session's row after ``work(stop)`` (one libsumo at a time); never raises.

    ``stop`` is this process's stop request (:data:`_STOP`): a Dask study's Ctrl-C sets
    it (:func:`_dask_job`), and the session ends after its step with what it recorded.
    """
    t0 = time.perf_counter()
    row = {"session": s.name, "participant": s.participant, "condition": s.condition}
    try:
        with _SUMO_LOCK, _quiet_console():
            _IN_SESSION.set()
            try:
                if _STOP.is_set():
                    raise KeyboardInterrupt("the study was interrupted before it started")
                work(_STOP)
            finally:
                _IN_SESSION.clear()
        row |= {"status": "ok", "reason": ""}
    except Exception as err:  # a bad session is data, not the end of the study
        last = traceback.extract_tb(err.__traceback__)[-1]
        text = " ".join(str(err).split())  # one line (SUMO's messages span several)
        row |= {"status": "failed", "reason": f"{type(err).__name__}: {text} ({last.name})"}
    except KeyboardInterrupt as err:  # the study was interrupted: the run says how far
        row |= {"status": "interrupted", "reason": str(err) or "interrupted"}
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def run_one(scenario: dict, s: Session, out: str, overrides: Sequence[str] = ()) -> dict:
    """Run one session of any kind in this process (with its ``metrics.json``); never
    raises (the reason goes into the row)."""
    from hsc_cosim import session

    def work(stop: threading.Event) -> None:
        scn = validate_scenario(session_scenario(scenario, s))
        condition = None if KINDS[scn.kind].open_road else s.condition
        session.run(
            scn,
            run_dir(Path(out), s),
            condition=condition,
            force=True,
            overrides=overrides,
            stop=stop,
        )

    return _guarded(s, work)


_IN_SESSION = threading.Event()  # a worker is running a session (signals interrupt it)
_STOP = threading.Event()  # this worker's sessions end (a Dask study was interrupted)


def _worker_init(parent_pid: int, period_s: float = 0.2) -> None:
    """Worker initializer: signals, and end with the study's process.

    Ctrl-C (SIGINT) or SIGTERM interrupts the session a worker is running (it writes what
    it recorded and is incomplete); an idle worker starts no session after SIGINT (the
    study shuts the pool down; one that came while the worker started counts too) and
    exits on SIGTERM. A killed study (``kill -9``) cannot stop its workers: they
    notice the parent's death (``getppid`` changes), end the session they are running
    as Ctrl-C would (what it recorded is written, incomplete) and exit.
    """

    def on_signal(signum: int, frame: object) -> None:
        if _IN_SESSION.is_set():
            raise KeyboardInterrupt
        if signum == signal.SIGTERM:
            os._exit(128 + signum)
        _STOP.set()  # the study is being interrupted: this worker starts no session

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    release_signals()  # blocked while this process started (:func:`_local`): handled now

    def watch() -> None:
        import _thread

        while os.getppid() == parent_pid:
            time.sleep(period_s)
        if _IN_SESSION.is_set():  # the session writes what it recorded, then the worker ends
            _thread.interrupt_main(signal.SIGINT)
            give_up = time.monotonic() + 600.0
            while _IN_SESSION.is_set() and time.monotonic() < give_up:
                time.sleep(period_s)
        os._exit(1)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


def _local(
    jobs: list[Session],
    scenario: dict,
    out: str,
    workers: int,
    job: Callable,
    overrides: Sequence[str],
) -> Iterator[dict]:
    """Rows as sessions finish, on a process pool that survives dying workers.

    At most ``workers`` sessions are in flight. When a worker dies the pool breaks and the
    sessions in flight fail with it; those are retried one at a time in a fresh pool, so
    only the session that kills its worker is recorded as failed. Workers start while
    Ctrl-C and SIGTERM are held (:func:`~hsc_cosim.storage.atomic.signals_held`); an interrupt, or
    the consumer's end, interrupts the sessions in flight and waits for them.
    """
    ctx = multiprocessing.get_context("spawn")
    pending = list(jobs)
    suspects: list[Session] = []
    while pending or suspects:
        alone = not pending
        queue = [suspects.pop(0)] if alone else pending
        width = 1 if alone else workers
        with ProcessPoolExecutor(
            width, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
        ) as pool:
            futures: dict = {}
            broken = False
            try:
                while queue or futures:
                    with signals_held():  # a worker starts here: never interrupted half-way
                        while queue and len(futures) < width and not broken:
                            s = queue.pop(0)
                            futures[pool.submit(job, scenario, s, out, overrides)] = s
                    done, _ = wait(futures, return_when=FIRST_COMPLETED)
                    for f in done:
                        s = futures.pop(f)
                        try:
                            row = f.result()
                        except BrokenProcessPool:
                            broken = True
                            if not alone:
                                suspects.append(s)
                                continue
                            row = _failed(s, "the worker process died")
                        yield row
                    if broken and not futures:
                        break
            except (KeyboardInterrupt, GeneratorExit):  # Ctrl-C, SIGTERM: stop the sessions
                for pid in list(getattr(pool, "_processes", None) or {}):
                    with contextlib.suppress(OSError):
                        os.kill(pid, signal.SIGINT)
                with shielded("the interrupted sessions"):  # each writes what it recorded
                    wait(futures, timeout=600.0)
                raise
        if not alone:
            pending = queue


def _failed(s: Session, reason: str, status: str = "failed") -> dict:
    return {
        "session": s.name,
        "participant": s.participant,
        "condition": s.condition,
        "status": status,
        "reason": reason,
        "wall_time_s": float("nan"),
    }


SCHEDULER_TIMEOUT_S = 10.0


def _connect(address: str, timeout_s: float | None = None) -> object:
    """A client of the Dask scheduler at ``address``; :class:`StudyError` if unreachable."""
    from distributed import Client

    try:
        return Client(address, timeout=timeout_s or SCHEDULER_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as err:
        raise StudyError(f"--scheduler {address}: cannot reach the scheduler ({err})") from None


def _dask_job(
    job: Callable, stop_name: str, scenario: dict, s: Session, out: str, overrides: Sequence[str]
) -> dict:
    """``job`` on a Dask worker, ended (what it recorded written) once the study's
    distributed event ``stop_name`` is set: the study's Ctrl-C."""
    from distributed import Event

    stop = Event(stop_name)
    _STOP.clear()  # a stop of an earlier study on this worker is not this one's
    if stop.is_set():
        return _failed(s, "the study was interrupted before it started", "interrupted")
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            with contextlib.suppress(Exception):  # a lost scheduler: the session runs on
                if stop.wait(0.5):
                    _STOP.set()
                    return

    watcher = threading.Thread(target=watch, name="watch-study", daemon=True)
    watcher.start()
    try:
        return job(scenario, s, out, overrides)
    finally:
        done.set()


def _dask(
    jobs: list[Session],
    scenario: dict,
    out: str,
    client: object,
    job: Callable,
    overrides: Sequence[str],
) -> Iterator[dict]:
    """Rows as sessions finish on the Dask cluster of ``client``. Ctrl-C sets the study's
    stop event: running sessions end and write what they recorded, the others never
    start, and the study waits for them before it returns."""
    import uuid

    from distributed import Event, as_completed, wait

    name = f"hsc-cosim-stop-{uuid.uuid4().hex}"
    stop = Event(name, client=client)
    futures = {
        client.submit(_dask_job, job, name, scenario, s, out, overrides, pure=False): s
        for s in jobs
    }
    try:
        for f in as_completed(futures):
            try:
                yield f.result()
            except Exception as err:  # the worker or the scheduler was lost
                yield _failed(futures[f], f"{type(err).__name__}: {err}".splitlines()[0])
    except KeyboardInterrupt:
        with shielded("the interrupted sessions"):  # each writes what it recorded
            with contextlib.suppress(Exception):
                stop.set()
                wait(list(futures), timeout=600.0)
        raise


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
    todo = list(todo) if todo is not None else sessions(participants, tuple(conditions))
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

    Parameters
    ----------
    scn : Scenario or HighwayScenario
        The scenario every session starts from (its ``participant`` is replaced).
    out : Path
        Study directory: new (or empty), or, with ``resume``, a study of the same
        settings and build, or, with ``force``, any study (replaced).
    participants, conditions
        Participants 1..N, each in every condition.
    workers : int
        Local worker processes (ignored with ``scheduler``).
    resume : bool
        Skip the sessions that are complete (:func:`check_session`).
    scheduler : str, optional
        Address of a Dask distributed scheduler to run the sessions on.
    progress : callable, optional
        Called with every finished row (for a progress bar).
    job : callable, optional
        Runs one session in a worker, ``job(scenario_dict, session, out, overrides) ->
        row``; a module-level function (it is pickled). Default :func:`run_one`.
    todo : list of Session, optional
        The sessions, instead of participants x conditions (the highway study).
    force : bool
        Replace whatever study ``out`` holds.
    overrides : sequence of str
        The command line's ``KEY=VALUE`` settings (recorded).
    started : dict, optional
        How the study was started (:func:`invocation`), kept in ``provenance.json``.
    grid : dict, optional
        A parameter grid (dotted scenario key -> values): every session once per
        combination (:func:`hsc_cosim.studies.plan.with_grid`).

    Raises
    ------
    StudyError
        ``out`` holds another study (without ``force``), a different one (``resume``),
        or the scheduler cannot be reached. ``DirectoryError`` if another process is
        writing ``out``. ``KeyboardInterrupt`` after writing ``sessions.csv``.
    """
    from hsc_cosim.sumo.bridge import sumo_path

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


def check_lab_directory(out: Path) -> None:
    """Refuse (:class:`StudyError`, one line) an ``experiment --out`` that is not a human
    study or a new directory: a synthetic study, a run, a validation directory, or one
    holding anything a study does not (a user's notes). Nothing is written."""
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise StudyError(f"{out}: exists and is not a directory")
    entries = [p for p in out.iterdir() if p.name != ".lock"]
    if not entries:
        return
    if not (out / MANIFEST).exists():
        raise StudyError(
            f"{out}: holds {entries[0].name!r} and is not a study; a human study "
            "needs a new directory (choose another --out)"
        )
    plan = read_plan(out)
    if plan["drivers"] != "live":
        raise StudyError(
            f"{out}: a synthetic study (hsc-cosim study); people's drives go "
            "into a human study of their own (choose another --out)"
        )
    try:
        clear(out, STUDY_TREE, True, "study", delete=False)  # anything a study does not hold
    except OSError as err:
        raise StudyError(str(err)) from None


def add_participant(
    out: Path,
    scn: AnyScenario,
    participant: int,
    conditions: Sequence[str],
    overrides: Sequence[str] = (),
) -> dict:
    """The human study of ``out`` with ``participant``'s sessions in it (it grows one
    participant at a time): created if new, else checked to be a human study of the same
    scenario and build (:class:`StudyError` naming the first difference) and extended.
    The study's analysis is removed: it no longer covers every participant."""
    from hsc_cosim.sumo.bridge import sumo_path

    check_lab_directory(sumo_path(out))
    Path(out).mkdir(parents=True, exist_ok=True)
    mine = [Session(participant, c) for c in conditions]
    plan = make_plan(
        scn.model_copy(update={"participant": 1}),
        mine,  # each session sets its own
        overrides,
        drivers="live",
    )
    if (Path(out) / MANIFEST).exists():
        stored = read_plan(out)
        diff = [
            d
            for key in ("kind", "scenario", "versions")
            for d in differences(plan.get(key), stored.get(key), key)
        ]
        if diff:
            raise StudyError(
                f"{out}: another study ({diff[0].removeprefix('scenario.')}); use another --out"
            )
        known = {s.name for s in plan_sessions(stored)}
        stored["sessions"] += [asdict(s) for s in mine if s.name not in known]
        plan = stored
    write_json(plan, Path(out) / MANIFEST)
    remove_derived(out)
    return plan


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
