"""Run and study directories on disk: atomic files, locks, manifests, verification.

A run directory (``FMT`` is ``parquet`` or ``csv``):

- ``trajectories.FMT``: one row per vehicle per step;
- ``ego.FMT``: one row per step with every ego signal;
- ``metrics.json``: the paper's metrics;
- ``sumo/``: the network, routes and SUMO's log;
- ``run.json``: what was run, with which software, how it ended and the size and
  SHA-256 of every other file. It is written last, so a directory without it, with
  one that does not parse, or whose files do not match it, is not a complete run.

Every file is written under a temporary name unique to the writing process and renamed
into place. A directory is written by one process at a time: :func:`locked` holds an
advisory lock (``flock``) that ends with the process, however it ends.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import fnmatch
import hashlib
import json
import os
import shutil
import signal
import stat
import sys
import threading
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pandas is imported where a table is read (start-up stays short)
    import pandas as pd
    import pyarrow as pa

FORMATS = ("parquet", "csv")
Tree = dict  # name (or "*": any name) -> None for a file, a Tree for a folder, ... for a
# folder of anything (a SUMO configuration's inputs and outputs, staged by the run)
SUMO_TREE: Tree = {
    **dict.fromkeys(("ring.net.xml", "ring.rou.xml", "highway.net.xml", "highway.rou.xml",
                     "fcd.parquet", "emissions.add.xml", "edges.add.xml", "emissions.xml",
                     "edges.xml", "sumo.log", "scenario.sumocfg")),
    "inputs": ..., "outputs": ...,
}  # fmt: skip
RUN_TREE: Tree = {
    **dict.fromkeys(("trajectories.parquet", "trajectories.csv", "ego.parquet", "ego.csv",
                     "metrics.json", "run.json", "tripinfo.xml", "emissions.csv", "edges.csv",
                     "time_space.png", ".lock")),
    "sumo": SUMO_TREE,
}  # fmt: skip
"""Everything a run directory may hold (both formats): what ``--force`` may replace."""
COMPLETE_ENDINGS = ("duration", "takeover", "no_takeover", "collision", "trace_end",
                    "script_end")  # fmt: skip
"""``run.json`` ``ended_by`` values of a session that ran to its end."""
LOCK_NAME = ".lock"
_HELD: set[Path] = set()  # directories this process has locked


class DirectoryError(OSError):
    """A directory that cannot be used (busy, not empty, not ours); one line."""


def temporary(path: Path) -> Path:
    """A temporary name beside ``path``, unique to this process."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextlib.contextmanager
def shielded(what: str) -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM while ``what`` is written, so a second interrupt never
    loses it; one that came is raised (``KeyboardInterrupt``) once the body is done.
    Outside the main thread (where signals cannot be handled) the body just runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []

    def hold(signum: int, frame: object) -> None:
        if not held:
            print(f"hsc-cosim: writing {what}; the interrupt acts once it is written",
                  file=sys.stderr, flush=True)  # fmt: skip
        held.append(signum)

    before = {sig: signal.signal(sig, hold) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
    if held:
        raise KeyboardInterrupt


HELD_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})


@contextlib.contextmanager
def signals_held(tracker: bool = True) -> Iterator[None]:
    """Hold Ctrl-C and SIGTERM while worker processes start; one that came is raised
    (``KeyboardInterrupt``) once the body is done.

    This thread blocks them, so a process started meanwhile inherits them blocked and an
    interrupt never hits an interpreter that is still starting (Python's "Fatal Python
    error: init_import_site"); the worker unblocks them once its handlers are set
    (:func:`release_signals`). A signal that another thread takes (numpy's and
    Arrow's threads do not block it) is held by a handler, never raised in the middle
    of a start (a worker half made, a pool that never ends). ``tracker``:
    multiprocessing's resource tracker is started first, as spawned workers need it
    (starting it unblocks the signals). Outside the main thread the body just runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if tracker:
        from multiprocessing import resource_tracker

        resource_tracker.ensure_running()
    held: list[int] = []
    before = {sig: signal.signal(sig, lambda signum, frame: held.append(signum))
              for sig in HELD_SIGNALS}  # fmt: skip
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, HELD_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # one pending here is held too
        for sig, handler in before.items():
            signal.signal(sig, handler)
    if held:
        raise KeyboardInterrupt


def release_signals() -> None:
    """Unblock what :func:`signals_held` blocked (a worker, once its handlers are set)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, HELD_SIGNALS)


def write_text(text: str, path: Path) -> None:
    """Write ``text`` to ``path`` atomically."""
    tmp = temporary(path)
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_csv(df: pd.DataFrame, path: Path) -> None:
    """Write ``df`` as CSV atomically."""
    write_text(df.to_csv(index=False), path)


def write_table(df: pd.DataFrame | pa.Table, path_stem: Path, fmt: str) -> Path:
    """Write a table (pandas or Arrow) as ``path_stem.fmt`` atomically (Parquet, or CSV)."""
    stream = TableStream(path_stem, fmt)
    try:
        stream.write(df)
        return stream.close()
    finally:
        stream.abort()


class TableStream:
    """A table written chunk by chunk: Parquet row groups, or CSV appended.

    Written under a temporary name; :meth:`close` renames it into place, :meth:`abort`
    removes what was not closed. Every chunk must have the same columns and types.
    """

    def __init__(self, path_stem: Path, fmt: str) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, not {fmt!r}")
        self.path = path_stem.with_suffix(f".{fmt}")
        self.tmp = temporary(self.path)
        self.fmt = fmt
        self._writer = None
        self.chunks = 0

    def write(self, df: pd.DataFrame | pa.Table) -> None:
        if self.fmt == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = (
                df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
            )
            if self._writer is None:
                self._writer = pq.ParquetWriter(self.tmp, table.schema, compression="zstd")
            self._writer.write_table(table)
        else:
            if not hasattr(df, "to_csv"):  # an Arrow table
                df = df.to_pandas()
            df.to_csv(self.tmp, index=False, float_format="%.9g", mode="a" if self.chunks else "w",
                      header=not self.chunks)  # fmt: skip
        self.chunks += 1

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self._writer is not None:
            with contextlib.suppress(Exception):
                self._writer.close()
            self._writer = None
        self.tmp.unlink(missing_ok=True)


def listed(run_dir: str | os.PathLike, name: str, run_info: dict | None = None) -> Path:
    """The file of ``run_dir`` that its manifest lists for ``name`` (``name.parquet``,
    ``name.csv``, or ``name`` itself); ``FileNotFoundError`` if it lists none. Only what
    ``run.json`` lists (and hashes) is ever read: a stray or copied file never is.
    ``run_info`` is ``run.json``'s content (read from ``run_dir`` when None)."""
    run_dir = Path(run_dir)
    info = read_json(run_dir / "run.json") if run_info is None else run_info
    files = info.get("files") or {}
    for candidate in (*(f"{name}.{fmt}" for fmt in FORMATS), name):
        if candidate in files:
            return run_file(run_dir, candidate)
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
        raise ValueError(f"{run_dir}/run.json: lists {str(name)!r}, {why}; only regular files "
                         "inside the run directory are read")  # fmt: skip
    return path


def read_table(run_dir: str | os.PathLike, name: str, run_info: dict | None = None,
               ) -> pd.DataFrame:  # fmt: skip
    """Read the run's table ``name`` (``trajectories``, ``ego``): the file its ``run.json``
    lists (:func:`listed`), Parquet or CSV."""
    import pandas as pd

    path = listed(run_dir, name, run_info)
    if path.suffix == ".parquet":
        return pd.read_parquet(path)
    return pd.read_csv(path, dtype={"veh_id": str, "leader_id": str})


def read_columns(run_dir: str | os.PathLike, name: str, columns: Sequence[str],
                 run_info: dict | None = None) -> dict[str, np.ndarray]:  # fmt: skip
    """``columns`` of the run's table ``name`` as NumPy arrays (the file :func:`listed`),
    read by Arrow without a pandas frame (:func:`numpy_columns`): what the metrics need
    of a session."""
    path = listed(run_dir, name, run_info)
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        return numpy_columns(pq.ParquetFile(path).read(columns=list(columns)))
    import pyarrow.csv as pv

    table = pv.read_csv(path, convert_options=pv.ConvertOptions(
        include_columns=list(columns), column_types={"veh_id": "string", "leader_id": "string"}))
    return numpy_columns(table)  # fmt: skip


def table_batches(path: Path, columns: Sequence[str], batch_rows: int) -> Iterator[pa.RecordBatch]:
    """``columns`` of the table file ``path`` (Parquet or CSV) as Arrow record batches of
    about ``batch_rows`` rows (an open road's trajectories, read in bounded memory)."""
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        yield from pq.ParquetFile(path).iter_batches(columns=list(columns), batch_size=batch_rows)
        return
    import pyarrow as pa
    import pyarrow.csv as pv

    types = {"veh_id": pa.string(), "lane": pa.string(), "leader_id": pa.string(),
             "is_ego": pa.bool_()}  # fmt: skip
    reader = pv.open_csv(path, read_options=pv.ReadOptions(block_size=64 * batch_rows),
                         convert_options=pv.ConvertOptions(include_columns=list(columns),
                                                           column_types=types))  # fmt: skip
    yield from reader


# Arrow tables from and to NumPy through their buffers. pyarrow imports pandas (0.4-0.6 s
# of a fresh process, more than the ring's whole Python loop) as soon as it converts a
# NumPy array or a list (pa.array, pa.table, to_numpy: it probes for pandas objects);
# building arrays from their buffers never does, so a session imports no pandas.


def arrow_table(columns: dict[str, np.ndarray | tuple[np.ndarray, Sequence[str]]]) -> pa.Table:
    """An Arrow table of NumPy columns; a ``(indices, names)`` pair is a dictionary column
    (Parquet stores each name once: the car ids of a trajectory table)."""
    import pyarrow as pa

    def array(a: np.ndarray) -> pa.Array:
        a = np.ascontiguousarray(a)
        if a.dtype == bool:
            bits = np.packbits(a, bitorder="little")
            return pa.Array.from_buffers(pa.bool_(), a.size, [None, pa.py_buffer(bits)])
        return pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), a.size,
                                     [None, pa.py_buffer(a)])  # fmt: skip

    def strings(names: Sequence[str]) -> pa.Array:
        data = [n.encode() for n in names]
        offsets = np.concatenate([[0], np.cumsum([len(d) for d in data])]).astype(np.int32)
        buffers = [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))]
        return pa.Array.from_buffers(pa.string(), len(data), buffers)

    arrays = [pa.DictionaryArray.from_arrays(array(c[0]), strings(c[1]))
              if isinstance(c, tuple) else array(c) for c in columns.values()]  # fmt: skip
    return pa.Table.from_arrays(arrays, names=list(columns))


def numpy_columns(table: pa.Table) -> dict[str, np.ndarray]:
    """Every column of an Arrow table as a NumPy array: numbers (nulls as NaN), booleans,
    strings and dictionaries of strings (object arrays)."""
    import pyarrow as pa

    out = {}
    for name, col in zip(table.column_names, table.columns, strict=True):
        a = col.combine_chunks() if col.num_chunks != 1 else col.chunk(0)
        if pa.types.is_dictionary(a.type):
            names = np.array(a.dictionary.to_pylist(), dtype=object)
            out[name] = names[_numbers(a.indices)]
        elif pa.types.is_string(a.type) or pa.types.is_large_string(a.type):
            out[name] = np.array(a.to_pylist(), dtype=object)
        else:
            out[name] = _numbers(a)
    return out


def _numbers(a: pa.Array) -> np.ndarray:
    """A numeric or boolean Arrow array as NumPy, its nulls NaN (numbers only)."""
    import pyarrow as pa

    n, buffers = len(a), a.buffers()
    if pa.types.is_boolean(a.type):
        bits = np.unpackbits(np.frombuffer(buffers[1], np.uint8), bitorder="little")
        values = bits[a.offset : a.offset + n].astype(bool)
    else:
        kind = "f" if pa.types.is_floating(a.type) else "u" if pa.types.is_unsigned_integer(
            a.type) else "i"  # fmt: skip
        dtype = np.dtype(f"{kind}{a.type.bit_width // 8}")
        values = np.frombuffer(buffers[1], dtype, count=n, offset=a.offset * dtype.itemsize)
    if a.null_count:
        bits = np.unpackbits(np.frombuffer(buffers[0], np.uint8), bitorder="little")
        valid = bits[a.offset : a.offset + n].astype(bool)
        values = values.astype(float)
        values[~valid] = np.nan
    return values


def _finite(obj: object) -> object:
    """``obj`` with non-finite floats replaced by None (strict JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def write_json(obj: dict, path: Path) -> None:
    """Write ``obj`` as indented strict JSON (NaN as null) atomically."""
    text = json.dumps(_finite(obj), indent=2, sort_keys=False, allow_nan=False, default=str)
    write_text(text + "\n", path)


def read_json(path: Path) -> dict:
    """A JSON object from ``path``; ``ValueError`` naming the file if it is not one."""
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not readable JSON ({err})") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: not a JSON object")
    return obj


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
    trajectories, the metrics and (ring) the ego table, and every file it lists has the
    recorded size and SHA-256 (a truncated or rewritten file is caught).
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
    needed = ("trajectories", "metrics") + (() if open_road else ("ego",))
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
            raise DirectoryError(f"{directory}: this process is already writing this {what}; "
                                 "wait for it to end")  # fmt: skip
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
            sub = next((v for k, v in tree.items() if "*" in k and fnmatch.fnmatchcase(
                child.name, k)), _MISSING)  # fmt: skip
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
    directory: Path, tree: Tree, force: bool, what: str, hint: str = REPLACE_HINT,
    reentrant: bool = True,
) -> Iterator[None]:  # fmt: skip
    """Take ``directory`` for a new ``what``: refused, locked, then emptied (:func:`clear`).

    The refusal comes before anything is written (no lock file is left in a directory
    that is not ours); the emptying happens under the lock (:func:`locked`, ``reentrant``
    as there).
    """
    if not reentrant and Path(directory).resolve() in _HELD:  # before anything is cleared
        raise DirectoryError(f"{directory}: this process is already writing this {what}; "
                             "wait for it to end")  # fmt: skip
    clear(directory, tree, force, what, hint, delete=False)
    with locked(directory, what, reentrant):
        clear(directory, tree, force, what, hint)
        yield


def clear(
    directory: Path, tree: Tree, force: bool, what: str, hint: str = REPLACE_HINT,
    delete: bool = True,
) -> None:  # fmt: skip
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
