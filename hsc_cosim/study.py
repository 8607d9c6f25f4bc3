"""A study: every participant x condition session, in parallel worker processes.

libsumo allows one simulation per process, so sessions run in worker processes (a local
process pool, or the workers of a Dask distributed cluster), each session in its own run
directory ``DIR/runs/<participant>-<condition>/``. A session is complete when its
``run.json`` exists (it is deleted when a session starts and written last), so an
interrupted study never leaves a run that looks complete, and ``resume`` skips exactly the
complete ones. A session that fails, or whose worker dies, is recorded with its reason in
``DIR/sessions.csv`` and does not stop the others.
"""

from __future__ import annotations

import multiprocessing
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from hsc_cosim.config import Scenario

SESSION_COLUMNS = ("session", "participant", "condition", "status", "reason", "wall_time_s")
_SUMO_LOCK = threading.Lock()  # one libsumo simulation per process, even with worker threads


@dataclass(frozen=True)
class Session:
    """One participant in one condition (ring), or one penetration rate (highway)."""

    participant: int
    condition: str
    penetration: float | None = None

    @property
    def name(self) -> str:
        if self.penetration is not None:
            return f"p{self.penetration:g}-{self.condition}"
        return f"{self.participant:02d}-{self.condition}"


def sessions(participants: int, conditions: Iterable[str]) -> list[Session]:
    """Participants 1..N, each in every condition."""
    return [Session(k, c) for k in range(1, participants + 1) for c in conditions]


def run_dir(out: Path, s: Session) -> Path:
    return Path(out) / "runs" / s.name


def is_complete(path: Path) -> bool:
    """A run directory whose ``run.json`` and ``metrics.json`` exist."""
    return (path / "run.json").is_file() and (path / "metrics.json").is_file()


def _guarded(s: Session, work: Callable[[], object]) -> dict:
    """The session's row after ``work()`` (one libsumo at a time); never raises."""
    t0 = time.perf_counter()
    row = {"session": s.name, "participant": s.participant, "condition": s.condition}
    try:
        with _SUMO_LOCK:
            work()
        row |= {"status": "ok", "reason": ""}
    except Exception as err:  # a bad session is data, not the end of the study
        last = traceback.extract_tb(err.__traceback__)[-1]
        row |= {"status": "failed", "reason": f"{type(err).__name__}: {err} ({last.name})"}
    row["wall_time_s"] = time.perf_counter() - t0
    return row


def run_one(scenario: dict, s: Session, out: str) -> dict:
    """Run one session in this process; never raises (the reason goes into the row)."""
    from hsc_cosim.config import scenario_from_dict
    from hsc_cosim.runner import run_session

    def work() -> None:
        scn = scenario_from_dict({**scenario, "participant": s.participant})
        run_session(scn, s.condition, run_dir(Path(out), s))

    return _guarded(s, work)


def run_one_highway(scenario: dict, s: Session, out: str) -> dict:
    """Run one highway session at ``s.penetration`` and write its ``metrics.json``."""
    from analysis.highway_metrics import highway_metrics
    from hsc_cosim.config import HighwayScenario
    from hsc_cosim.highway import run_highway_session
    from hsc_cosim.trajectory import write_json

    def work() -> None:
        update = {"penetration": s.penetration, "condition": s.condition}
        scn = HighwayScenario.model_validate({**scenario, **update})
        run = run_dir(Path(out), s)
        (run / "metrics.json").unlink(missing_ok=True)
        run_highway_session(scn, run)
        write_json(highway_metrics(run), run / "metrics.json")

    return _guarded(s, work)


def _local(
    jobs: list[Session], scenario: dict, out: str, workers: int, job: Callable = run_one
) -> Iterator[dict]:
    """Rows as sessions finish, on a process pool that survives dying workers.

    At most ``workers`` sessions are in flight. When a worker dies the pool breaks and the
    sessions in flight fail with it; those are retried one at a time in a fresh pool, so
    only the session that kills its worker is recorded as failed.
    """
    ctx = multiprocessing.get_context("spawn")
    pending = list(jobs)
    suspects: list[Session] = []
    while pending or suspects:
        alone = not pending
        queue = [suspects.pop(0)] if alone else pending
        width = 1 if alone else workers
        with ProcessPoolExecutor(width, mp_context=ctx) as pool:
            futures: dict = {}
            broken = False
            while queue or futures:
                while queue and len(futures) < width and not broken:
                    s = queue.pop(0)
                    futures[pool.submit(job, scenario, s, out)] = s
                done, _ = wait(futures, return_when=FIRST_COMPLETED)
                for f in done:
                    s = futures.pop(f)
                    try:
                        yield f.result()
                    except BrokenProcessPool:
                        broken = True
                        if alone:
                            yield _failed(s, "the worker process died")
                        else:
                            suspects.append(s)
                if broken and not futures:
                    break
        if not alone:
            pending = queue


def _failed(s: Session, reason: str) -> dict:
    return {
        "session": s.name,
        "participant": s.participant,
        "condition": s.condition,
        "status": "failed",
        "reason": reason,
        "wall_time_s": float("nan"),
    }


def _dask(
    jobs: list[Session], scenario: dict, out: str, address: str, job: Callable = run_one
) -> Iterator[dict]:
    """Rows as sessions finish on the Dask cluster at ``address``."""
    from distributed import Client, as_completed

    with Client(address) as client:
        futures = {client.submit(job, scenario, s, out, pure=False): s for s in jobs}
        for f in as_completed(futures):
            try:
                yield f.result()
            except Exception as err:  # the worker was lost
                yield _failed(futures[f], f"{type(err).__name__}: {err}")


def run_study(
    scn: Scenario,
    out: Path,
    participants: int = 24,
    conditions: Iterable[str] = ("manual", "haptic", "automated"),
    workers: int = 2,
    resume: bool = False,
    scheduler: str | None = None,
    progress: Callable[[dict], None] | None = None,
    job: Callable[[dict, Session, str], dict] = run_one,
    todo: list[Session] | None = None,
) -> pd.DataFrame:
    """Run the study into ``out`` and write ``out/sessions.csv``; return that table.

    Parameters
    ----------
    scn : Scenario or HighwayScenario
        The scenario every session starts from (its ``participant`` is replaced).
    out : Path
        Study directory.
    participants, conditions
        Participants 1..N, each in every condition.
    workers : int
        Local worker processes (ignored with ``scheduler``).
    resume : bool
        Skip sessions whose run directory is complete.
    scheduler : str, optional
        Address of a Dask distributed scheduler to run the sessions on.
    progress : callable, optional
        Called with every finished row (for a progress bar).
    job : callable
        Runs one session in a worker, ``job(scenario_dict, session, out) -> row``; a
        module-level function (it is pickled). Default :func:`run_one`.
    todo : list of Session, optional
        The sessions, instead of participants x conditions (the highway study).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = scn.model_dump(mode="json")
    pending, rows = [], []
    for s in todo if todo is not None else sessions(participants, tuple(conditions)):
        if resume and is_complete(run_dir(out, s)):
            row = {"session": s.name, "participant": s.participant, "condition": s.condition}
            rows.append(row | {"status": "skipped", "reason": "complete", "wall_time_s": 0.0})
            if progress is not None:
                progress(rows[-1])
        else:
            pending.append(s)
    stream = (
        _dask(pending, scenario, str(out), scheduler, job)
        if scheduler
        else _local(pending, scenario, str(out), max(1, workers), job)
    )
    for row in stream:
        rows.append(row)
        if progress is not None:
            progress(row)
    table = pd.DataFrame(rows, columns=list(SESSION_COLUMNS))
    table = table.sort_values(["participant", "condition"], kind="stable").reset_index(drop=True)
    tmp = out / "sessions.csv.tmp"
    table.to_csv(tmp, index=False)
    tmp.replace(out / "sessions.csv")
    return table


def highway_sessions(penetrations: Iterable[float], conditions: Iterable[str]) -> list[Session]:
    """One session per penetration rate and condition (``participant`` numbers them)."""
    pens = tuple(penetrations)
    return [Session(i + 1, c, p) for i, p in enumerate(pens) for c in conditions]
