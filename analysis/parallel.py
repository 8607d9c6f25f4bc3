"""The analysis's work on forked processes: the figures, and the sessions' metrics.

Each job is independent; the results come back in the jobs' order. Ctrl-C acts in the
analysis once the pool is whole (the workers ignore it; the pool is ended, the jobs not
started dropped), and a worker dies quietly by SIGTERM.
"""

from __future__ import annotations

import signal
from collections.abc import Callable, Sequence
from typing import TypeVar

from hsc_cosim.storage.atomic import release_signals, signals_held

T = TypeVar("T")


def _worker() -> None:
    """A worker leaves Ctrl-C to the analysis (which ends the pool) and dies quietly by
    SIGTERM (not the command's handler, inherited by the fork), then takes the signals
    :func:`~hsc_cosim.storage.atomic.signals_held` held while it was forked."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    release_signals()


def forked_map(fn: Callable[..., T], jobs: Sequence[tuple], workers: int = 2) -> list[T]:
    """``[fn(*job) for job in jobs]`` on ``workers`` forked processes (in this process
    with one worker, one job, or where the platform cannot fork)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if workers < 2 or len(jobs) < 2 or "fork" not in multiprocessing.get_all_start_methods():
        return [fn(*job) for job in jobs]
    pool = ProcessPoolExecutor(
        min(workers, len(jobs)), mp_context=multiprocessing.get_context("fork"), initializer=_worker
    )
    try:
        with signals_held(tracker=False):  # Ctrl-C acts here, once the pool is whole
            futures = [pool.submit(fn, *job) for job in jobs]  # forks every worker
        return [f.result() for f in futures]
    finally:  # an interrupt: the jobs not started are dropped, the others end
        pool.shutdown(wait=True, cancel_futures=True)
