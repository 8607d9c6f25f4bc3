"""Where a study's sessions run: a local pool of worker processes that survives a dying
worker, or the workers of a Dask distributed cluster; one session per process at a
time (libsumo allows one simulation per process), its failure recorded, never raised.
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
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from hsc_cosim.scenario.kinds import KINDS
from hsc_cosim.scenario.load import validate_scenario
from hsc_cosim.storage.atomic import release_signals, shielded, signals_held
from hsc_cosim.studies.plan import Session, StudyError, run_dir, session_scenario

_SUMO_LOCK = threading.Lock()  # one libsumo simulation per process, even with worker threads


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
