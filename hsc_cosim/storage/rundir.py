"""Run and study directories on disk: atomic files, locks, manifests, verification.

A run directory (``FMT`` is ``parquet`` or ``csv``):

- ``trajectories.FMT``: one row per vehicle per step;
- ``ego.FMT``: one row per step with every ego signal;
- ``metrics.json``: the paper's metrics;
- ``sumo/``: the network, routes and SUMO's log;
- ``run.json``: what was run, with which software, how it ended and the size and
  SHA-256 of every other file. It is written last, so a directory without it, with
  one that does not parse, or whose files do not match it, is not a complete run.

A run of ``output.keep: metrics`` (``run.json`` ``kept``) keeps only ``metrics.json``,
``run.json`` and ``sumo/sumo.log`` (:func:`discard`): the others, once the metrics are
computed from them, are removed, and ``run.json`` ``discarded`` lists them.

Every file is written under a temporary name unique to the writing process and renamed
into place. A directory is written by one process at a time: :func:`locked` holds an
advisory lock (``flock``) that ends with the process, however it ends.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import fnmatch
import os
import shutil
import stat
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pandas is imported where a table is read (start-up stays short)
    import pandas as pd
from hsc_cosim.storage.atomic import FORMATS, numpy_columns, read_json, sha256

Tree = dict  # name (or "*": any name) -> None for a file, a Tree for a folder, ... for a


# folder of anything (a SUMO configuration's inputs and outputs, staged by the run)
SUMO_TREE: Tree = {
    **dict.fromkeys(
        (
            "ring.net.xml",
            "ring.rou.xml",
            "highway.net.xml",
            "highway.rou.xml",
            "fcd.parquet",
            "emissions.add.xml",
            "edges.add.xml",
            "emissions.xml",
            "edges.xml",
            "sumo.log",
            "scenario.sumocfg",
        )
    ),
    "inputs": ...,
    "outputs": ...,
}


RUN_TREE: Tree = {
    **dict.fromkeys(
        (
            "trajectories.parquet",
            "trajectories.csv",
            "ego.parquet",
            "ego.csv",
            "metrics.json",
            "run.json",
            "tripinfo.xml",
            "emissions.csv",
            "edges.csv",
            "signals.json",
            "time_space.png",
            ".lock",
        )
    ),
    "sumo": SUMO_TREE,
}
"""Everything a run directory may hold (both formats): what ``--force`` may replace."""


COMPLETE_ENDINGS = ("duration", "takeover", "no_takeover", "collision", "trace_end", "script_end")
"""``run.json`` ``ended_by`` values of a session that ran to its end."""
PEDAL_LOSS_LIMIT_S = 1.0
"""The most a live drive may spend without pedal datagrams, in all, from the last datagram
before each loss to the first after it; past it the drive ends as ``pedal_lost``, which is
not complete: at the ring's 7 m/s the car covers 7 m with the participant out of the loop,
so a longer loss no longer measures the participant."""


KEEP_MODES = ("all", "metrics")
"""``run.json`` ``kept``: every file of the run, or its metrics only (``output.keep``)."""
KEPT_WITH_METRICS = ("metrics.json", "sumo/sumo.log")
"""The files (beside ``run.json``) of a run that keeps its metrics only."""


LOCK_NAME = ".lock"


_HELD: set[Path] = set()  # directories this process has locked


class DirectoryError(OSError):
    """A directory that cannot be used (busy, not empty, not ours); one line."""


class NotKeptError(ValueError):
    """A file that a run did not keep (``output.keep: metrics``); one line."""


def discard(run_dir: Path, files: dict[str, dict]) -> tuple[dict[str, dict], dict[str, dict]]:
    """Remove the files of manifest ``files`` but :data:`KEPT_WITH_METRICS`, and the
    SUMO files the session wrote (routes, additional files); return the manifests of
    what is kept and of what was removed. A researcher's staged configuration
    (``sumo/inputs``, ``sumo/outputs``) is left as it is."""
    run_dir = Path(run_dir)
    kept = {n: rec for n, rec in files.items() if n in KEPT_WITH_METRICS}
    gone = {n: rec for n, rec in files.items() if n not in kept}
    generated = [f"sumo/{n}" for n, sub in SUMO_TREE.items() if sub is None]
    for name in [*gone, *generated]:
        if name not in KEPT_WITH_METRICS:
            run_file(run_dir, name).unlink(missing_ok=True)
    return kept, gone


def recording_period_s(info: dict) -> float:
    """The time between a car's trajectory rows (``run.json`` ``recording``, else a step)."""
    recording = info.get("recording") or {}
    return float(recording.get("period_s") or info["scenario"]["step_length_s"])


def listed(run_dir: str | os.PathLike, name: str, run_info: dict | None = None) -> Path:
    """The file of ``run_dir`` that its manifest lists for ``name`` (``name.parquet``,
    ``name.csv``, or ``name`` itself); ``FileNotFoundError`` if it lists none. Only what
    ``run.json`` lists (and hashes) is ever read: a stray or copied file never is.
    ``run_info`` is ``run.json``'s content (read from ``run_dir`` when None)."""
    run_dir = Path(run_dir)
    info = read_json(run_dir / "run.json") if run_info is None else run_info
    files = info.get("files") or {}
    candidates = (*(f"{name}.{fmt}" for fmt in FORMATS), name)
    for candidate in candidates:
        if candidate in files:
            return run_file(run_dir, candidate)
    if any(c in (info.get("discarded") or {}) for c in candidates):
        what = name if name == "trajectories" else f"{name} file"
        raise NotKeptError(
            f"{run_dir}: has no {what}: the run kept its metrics and run.json only "
            "(output.keep: metrics); run it again with --set output.keep=all"
        )
    raise FileNotFoundError(f"{run_dir}/run.json: lists no {name} file")


def run_file(run_dir: str | os.PathLike, name: str) -> Path:
    """The file ``name`` (a manifest's entry) of ``run_dir``: a regular file inside the
    directory, else ``ValueError`` (one line). An absolute name, ``..``, a symbolic link or
    anything but a regular file (a device such as ``/dev/zero``, a FIFO, a directory) is
    refused before it is opened: a tampered ``run.json`` is never followed out of its
    run, and hashing never waits on an endless file."""
    run_dir = Path(run_dir)
    rel = Path(str(name))
    path = run_dir / rel
    why = None
    if not rel.parts or rel.is_absolute() or ".." in rel.parts:
        why = "a name outside the run directory"
    else:
        try:
            mode = os.lstat(path).st_mode
        except OSError:
            mode = None  # missing: said by whoever reads it
        if mode is not None and not stat.S_ISREG(mode):
            why = "not a regular file"
        elif mode is not None and not path.resolve().is_relative_to(run_dir.resolve()):
            why = "a name outside the run directory"
    if why is not None:
        raise ValueError(
            f"{run_dir}/run.json: lists {str(name)!r}, {why}; only regular files "
            "inside the run directory are read"
        )
    return path


def read_table(
    run_dir: str | os.PathLike,
    name: str,
    run_info: dict | None = None,
) -> pd.DataFrame:
    """Read the run's table ``name`` (``trajectories``, ``ego``): the file its ``run.json``
    lists (:func:`listed`), Parquet or CSV."""
    import pandas as pd

    path = listed(run_dir, name, run_info)
    if path.suffix == ".parquet":
        return pd.read_parquet(path)
    return pd.read_csv(path, dtype={"veh_id": str, "leader_id": str})


def read_columns(
    run_dir: str | os.PathLike, name: str, columns: Sequence[str], run_info: dict | None = None
) -> dict[str, np.ndarray]:
    """``columns`` of the run's table ``name`` as NumPy arrays (the file :func:`listed`),
    read by Arrow without a pandas frame (:func:`numpy_columns`): what the metrics need
    of a session."""
    path = listed(run_dir, name, run_info)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return numpy_columns(pq.ParquetFile(path).read(columns=list(columns)))
    import pyarrow.csv as pv

    table = pv.read_csv(
        path,
        convert_options=pv.ConvertOptions(
            include_columns=list(columns), column_types={"veh_id": "string", "leader_id": "string"}
        ),
    )
    return numpy_columns(table)


def manifest(run_dir: Path, names: Iterable[str]) -> dict[str, dict]:
    """Size and SHA-256 of each named file of ``run_dir`` (recorded in ``run.json``)."""
    out = {}
    for name in names:
        path = run_dir / name
        out[name] = {"bytes": path.stat().st_size, "sha256": sha256(path)}
    return out


def verify_run(run_dir: Path) -> tuple[dict | None, str | None]:
    """``(run_info, None)`` for a complete run directory, else ``(run_info or None, reason)``.

    Complete: ``run.json`` parses, says the session ran to its end, lists the
    trajectories (unless it ``kept`` its metrics only), the metrics and (ring) the ego
    table, and every file it lists has the recorded size and SHA-256 (a truncated or
    rewritten file is caught).
    """
    run_dir = Path(run_dir)
    try:
        info = read_json(run_dir / "run.json")
    except ValueError as err:
        return None, str(err)
    ended = info.get("ended_by")
    if ended not in COMPLETE_ENDINGS:
        why = info.get("error") or ended
        return info, f"{run_dir}: the session did not finish ({why})"
    files = info.get("files")
    if not isinstance(files, dict):
        return info, f"{run_dir}/run.json: lists no files"
    stems = {name.split(".")[0] for name in files}
    open_road = info.get("kind") in ("highway", "sumocfg")
    kept = info.get("kept", "all")  # a run of an earlier version kept all
    if kept not in KEEP_MODES:
        return info, f"{run_dir}/run.json: kept {kept!r}, not one of {KEEP_MODES}"
    needed = ("trajectories", "metrics") + (() if open_road else ("ego",))
    if kept == "metrics":
        needed = ("metrics",)
    missing = [stem for stem in needed if stem not in stems]
    if missing:
        return info, f"{run_dir}/run.json: lists no {missing[0]} file"
    for name in files:  # every name first: nothing outside the run is opened
        try:
            run_file(run_dir, name)
        except ValueError as err:
            return info, str(err)
    for name, rec in files.items():
        path = run_dir / name
        try:
            if path.stat().st_size != rec["bytes"] or sha256(path) != rec["sha256"]:
                return info, f"{path}: does not match run.json (changed or truncated)"
        except (OSError, KeyError, TypeError):
            return info, f"{path}: missing or unreadable"
    return info, None


@contextlib.contextmanager
def locked(directory: Path, what: str = "directory", reentrant: bool = True) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``directory`` (created if needed).

    Raises :class:`DirectoryError` at once if another process holds it, or, unless
    ``reentrant`` (a study, then its analysis), if this process does (two writers of one
    run in one process: two step listeners). The lock is ``flock`` on
    ``directory/.lock`` (created empty, never written), so it ends with the process,
    however it ends.
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise DirectoryError(f"{directory}: exists and is not a directory")
    directory.mkdir(parents=True, exist_ok=True)
    key = directory.resolve()
    if key in _HELD:  # this process holds it already
        if not reentrant:
            raise DirectoryError(
                f"{directory}: this process is already writing this {what}; wait for it to end"
            )
        yield
        return
    fd = os.open(directory / LOCK_NAME, os.O_RDONLY | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise DirectoryError(
                f"{directory}: another process is writing this {what}; wait for it to end"
            ) from None
        _HELD.add(key)
        try:
            yield
        finally:
            _HELD.discard(key)
    finally:
        os.close(fd)


_MISSING = object()


def _foreign(path: Path, tree: Tree) -> Path | None:
    """The first entry below ``path`` that ``tree`` does not know (own temporary files aside)."""
    for child in sorted(path.iterdir()):
        sub = tree.get(child.name, _MISSING)
        if sub is _MISSING:  # a pattern: "*" (any name), "grid-*.png"
            sub = next(
                (v for k, v in tree.items() if "*" in k and fnmatch.fnmatchcase(child.name, k)),
                _MISSING,
            )
        if child.name.endswith(".tmp") and child.is_file() and not child.is_symlink():
            continue
        if sub is _MISSING:
            return child
        is_dir = child.is_dir() and not child.is_symlink()
        if sub is ... and is_dir:
            continue
        if isinstance(sub, dict):
            if not is_dir:
                return child
            found = _foreign(child, sub)
            if found is not None:
                return found
        elif is_dir:
            return child
    return None


REPLACE_HINT = "use --force to replace it, or another --out"


@contextlib.contextmanager
def claimed(
    directory: Path,
    tree: Tree,
    force: bool,
    what: str,
    hint: str = REPLACE_HINT,
    reentrant: bool = True,
) -> Iterator[None]:
    """Take ``directory`` for a new ``what``: refused, locked, then emptied (:func:`clear`).

    The refusal comes before anything is written (no lock file is left in a directory
    that is not ours); the emptying happens under the lock (:func:`locked`, ``reentrant``
    as there).
    """
    if not reentrant and Path(directory).resolve() in _HELD:  # before anything is cleared
        raise DirectoryError(
            f"{directory}: this process is already writing this {what}; wait for it to end"
        )
    clear(directory, tree, force, what, hint, delete=False)
    with locked(directory, what, reentrant):
        clear(directory, tree, force, what, hint)
        yield


def clear(
    directory: Path,
    tree: Tree,
    force: bool,
    what: str,
    hint: str = REPLACE_HINT,
    delete: bool = True,
) -> None:
    """Make ``directory`` empty of a ``what`` (entries known to ``tree``), losing nothing else.

    A directory holding anything ``tree`` does not know, at any depth, is refused (one
    line naming it), with or without ``force``; one holding a ``what`` is refused
    without ``force``; with ``force`` its entries are removed (the lock file stays). With
    ``delete`` False the directory is only checked (before it is locked).
    """
    directory = Path(directory)
    if not directory.exists():
        return
    if not directory.is_dir():
        raise DirectoryError(f"{directory}: exists and is not a directory")
    entries = [p for p in directory.iterdir() if p.name != LOCK_NAME]
    if not entries:
        return
    foreign = _foreign(directory, tree)
    if foreign is not None:
        raise DirectoryError(
            f"{directory}: holds {str(foreign.relative_to(directory))!r}, which is not part of "
            f"a {what}; nothing there is touched (choose another --out)"
        )
    if not force:
        raise DirectoryError(f"{directory}: already holds a {what}; {hint}")
    if not delete:
        return
    for path in entries:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
