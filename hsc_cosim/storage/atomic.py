"""Atomic files: every file is written under a temporary name unique to the writing
process and renamed into place; tables (Parquet, CSV) in chunks; JSON without NaN;
signals held while a file is written."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pandas is imported where a table is read (start-up stays short)
    import pandas as pd
    import pyarrow as pa


FORMATS = ("parquet", "csv")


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
            print(
                f"hsc-cosim: writing {what}; the interrupt acts once it is written",
                file=sys.stderr,
                flush=True,
            )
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
    before = {
        sig: signal.signal(sig, lambda signum, frame: held.append(signum)) for sig in HELD_SIGNALS
    }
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
    removes what was not closed. Every chunk must have the same columns and types. With
    ``strings_only``, Parquet dictionary-encodes only the string columns (a long float
    column's dictionary is tried and dropped: half the time to write an open road's FCD,
    and a smaller file).
    """

    def __init__(self, path_stem: Path, fmt: str, strings_only: bool = False) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, not {fmt!r}")
        self.path = path_stem.with_suffix(f".{fmt}")
        self.tmp = temporary(self.path)
        self.fmt = fmt
        self._writer = None
        self.chunks = 0
        self.strings_only = strings_only

    def write(self, df: pd.DataFrame | pa.Table) -> None:
        if self.fmt == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = (
                df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
            )
            if self._writer is None:
                fields = table.schema
                words = [f.name for f in fields if pa.types.is_string(f.type)]
                kinds = {"use_dictionary": words} if self.strings_only else {}
                self._writer = pq.ParquetWriter(self.tmp, fields, compression="zstd", **kinds)
            self._writer.write_table(table)
        else:
            if not hasattr(df, "to_csv"):  # an Arrow table
                df = df.to_pandas()
            df.to_csv(
                self.tmp,
                index=False,
                float_format="%.9g",
                mode="a" if self.chunks else "w",
                header=not self.chunks,
            )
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


def table_batches(path: Path, columns: Sequence[str], batch_rows: int) -> Iterator[pa.RecordBatch]:
    """``columns`` of the table file ``path`` (Parquet or CSV) as Arrow record batches of
    about ``batch_rows`` rows (an open road's trajectories, read in bounded memory)."""
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        yield from pq.ParquetFile(path).iter_batches(columns=list(columns), batch_size=batch_rows)
        return
    import pyarrow as pa
    import pyarrow.csv as pv

    types = {
        "veh_id": pa.string(),
        "lane": pa.string(),
        "leader_id": pa.string(),
        "is_ego": pa.bool_(),
    }
    reader = pv.open_csv(
        path,
        read_options=pv.ReadOptions(block_size=64 * batch_rows),
        convert_options=pv.ConvertOptions(include_columns=list(columns), column_types=types),
    )
    yield from reader


def arrow_array(a: np.ndarray) -> pa.Array:
    """A NumPy array of numbers or booleans as an Arrow array, from its buffer (no
    conversion through pandas, which ``pa.array`` imports: 0.7 s of a fresh process)."""
    import pyarrow as pa

    a = np.ascontiguousarray(a)
    if a.dtype == bool:
        bits = np.packbits(a, bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), a.size, [None, pa.py_buffer(bits)])
    return pa.Array.from_buffers(pa.from_numpy_dtype(a.dtype), a.size, [None, pa.py_buffer(a)])


def string_array(names: Sequence[str]) -> pa.Array:
    """Strings as an Arrow string array, from its buffers (as :func:`arrow_array`)."""
    import pyarrow as pa

    data = [n.encode() for n in names]
    offsets = np.concatenate([[0], np.cumsum([len(d) for d in data])]).astype(np.int32)
    buffers = [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))]
    return pa.Array.from_buffers(pa.string(), len(data), buffers)


def arrow_table(columns: dict[str, np.ndarray | tuple[np.ndarray, Sequence[str]]]) -> pa.Table:
    """An Arrow table of NumPy columns; a ``(indices, names)`` pair is a dictionary column
    (Parquet stores each name once: the car ids of a trajectory table)."""
    import pyarrow as pa

    arrays = [
        pa.DictionaryArray.from_arrays(arrow_array(c[0]), string_array(c[1]))
        if isinstance(c, tuple)
        else arrow_array(c)
        for c in columns.values()
    ]
    return pa.Table.from_arrays(arrays, names=list(columns))


def numbers(column: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """A numeric or boolean Arrow column as NumPy, its nulls NaN (numbers only), read from
    its buffers (``to_numpy`` imports pandas)."""
    if hasattr(column, "num_chunks"):
        column = column.combine_chunks() if column.num_chunks != 1 else column.chunk(0)
    return _numbers(column)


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
        if n == 0:
            return np.zeros(0, dtype=bool)
        bits = np.unpackbits(np.frombuffer(buffers[1], np.uint8), bitorder="little")
        values = bits[a.offset : a.offset + n].astype(bool)
    else:
        kind = (
            "f"
            if pa.types.is_floating(a.type)
            else "u"
            if pa.types.is_unsigned_integer(a.type)
            else "i"
        )
        dtype = np.dtype(f"{kind}{a.type.bit_width // 8}")
        if n == 0:  # an empty array may have no data buffer
            return np.zeros(0, dtype=dtype)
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
