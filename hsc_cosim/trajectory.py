"""Columnar recording in preallocated numpy arrays, and the run directory's files.

Files of a run directory (``FMT`` is ``parquet`` or ``csv``):

- ``trajectories.FMT``: one row per vehicle per step;
- ``ego.FMT``: one row per step with every ego signal;
- ``run.json``: what was run, with which software, and what happened (written last:
  a run directory without ``run.json`` is incomplete).

Every file is written to a temporary name and renamed into place.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

FORMATS = ("parquet", "csv")

EGO_COLUMNS: tuple[str, ...] = (
    "t_s",
    "gap_m",
    "sensed_gap_m",
    "leader_speed_mps",
    "speed_mps",
    "v_cmd_mps",
    "accelerator_target",
    "brake_target",
    "accelerator",
    "brake",
    "accelerator_force_n",
    "brake_pedal_force_n",
    "accelerator_stiffness_n_per_rad",
    "driver_brake",
    "drive_force_n",
    "brake_force_n",
    "accel_mps2",
    "applied_speed_mps",
    "failure",
)


def ring_gaps(
    ring_m: np.ndarray, lengths_m: np.ndarray, loop_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bumper-to-bumper gap to, and index of, each car's leader on a single-lane ring.

    The leader is the car whose front bumper is the nearest ahead; the gap is that
    distance minus the leader's length, so overlapping cars (a collision) give a gap
    of at most zero. ``ring_m`` has shape ``(..., n)``; both outputs have its shape.
    """
    ahead = (ring_m[..., None, :] - ring_m[..., :, None]) % loop_m
    n = ring_m.shape[-1]
    ahead[..., np.arange(n), np.arange(n)] = np.inf
    leader = ahead.argmin(axis=-1)
    dist = np.take_along_axis(ahead, leader[..., None], axis=-1)[..., 0]
    return dist - lengths_m[leader], leader


def leader_of(
    ring_m: np.ndarray, lengths_m: np.ndarray, loop_m: float, follower: int
) -> tuple[float, int]:
    """Gap to and index of one car's leader: :func:`ring_gaps` for a single follower."""
    ahead = (ring_m - ring_m[follower]) % loop_m
    ahead[follower] = np.inf
    j = int(ahead.argmin())
    return float(ahead[j] - lengths_m[j]), j


class Recorder:
    """Preallocated columns of the cars (``chunk_rows`` steps) and the ego (``n_rows``).

    The cars' columns hold one chunk: rows ``start .. rows - 1`` of the session. When a
    chunk is full the step loop hands it to :meth:`flush` and starts the next one, so
    memory stays flat however long the run (the ego's columns stay whole: one row per
    step). Without ``chunk_rows`` the whole session is one chunk.
    """

    def __init__(self, n_rows: int, n_veh: int, chunk_rows: int | None = None) -> None:
        cap = n_rows if not chunk_rows else min(chunk_rows, n_rows)
        shape = (cap, n_veh)
        self.capacity = cap
        self.t_s = np.full(cap, np.nan)
        self.dist_m = np.full(shape, np.nan)
        self.ring_m = np.full(shape, np.nan)
        self.x_m = np.full(shape, np.nan)
        self.y_m = np.full(shape, np.nan)
        self.speed_mps = np.full(shape, np.nan)
        self.accel_mps2 = np.full(shape, np.nan)
        self.ego = {c: np.full(n_rows, np.nan) for c in EGO_COLUMNS}
        self.ego["failure"][:] = 0.0
        self.rows = 0
        self.start = 0
        self.dist0_m: np.ndarray | None = None

    def trajectories(
        self, veh_ids: Sequence[str], ego_index: int, lengths_m: np.ndarray, loop_m: float
    ) -> pd.DataFrame:
        """Long table of the chunk's rows: one row per vehicle per step."""
        k = self.rows - self.start
        n = len(veh_ids)
        gap, leader = ring_gaps(self.ring_m[:k], lengths_m, loop_m)
        ids = np.asarray(veh_ids, dtype=object)
        dist = self.dist_m[:k]
        if self.dist0_m is None:
            self.dist0_m = dist[0].copy()
        return pd.DataFrame(
            {
                "t_s": np.repeat(self.t_s[:k], n),
                "veh_id": pd.Categorical(np.tile(ids, k), categories=list(veh_ids)),
                "is_ego": np.tile(np.arange(n) == ego_index, k),
                "s_m": (dist - self.dist0_m).ravel(),
                "ring_m": self.ring_m[:k].ravel(),
                "x_m": self.x_m[:k].ravel(),
                "y_m": self.y_m[:k].ravel(),
                "speed_mps": self.speed_mps[:k].ravel(),
                "accel_mps2": self.accel_mps2[:k].ravel(),
                "gap_m": gap.ravel(),
                "leader_id": pd.Categorical(ids[leader.ravel()], categories=list(veh_ids)),
            }
        )

    def next_chunk(self) -> None:
        """Start a new chunk after the current one was written."""
        self.start = self.rows

    def ego_table(self) -> pd.DataFrame:
        df = pd.DataFrame({c: v[: self.rows] for c, v in self.ego.items()})
        df["failure"] = df["failure"].astype(bool)
        return df


def write_table(df: pd.DataFrame, path_stem: Path, fmt: str) -> Path:
    """Write ``df`` as ``path_stem.fmt`` atomically (Parquet, or CSV)."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, not {fmt!r}")
    path = path_stem.with_suffix(f".{fmt}")
    tmp = path.with_name(f".{path.name}.tmp")
    if fmt == "parquet":
        df.to_parquet(tmp, index=False, engine="pyarrow", compression="zstd")
    else:
        df.to_csv(tmp, index=False, float_format="%.9g")
    os.replace(tmp, path)
    return path


class TableStream:
    """A table written chunk by chunk: Parquet row groups, or CSV appended.

    Written under a temporary name; :meth:`close` renames it into place, :meth:`abort`
    removes it. Every chunk must have the same columns and types.
    """

    def __init__(self, path_stem: Path, fmt: str) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, not {fmt!r}")
        self.path = path_stem.with_suffix(f".{fmt}")
        self.tmp = self.path.with_name(f".{self.path.name}.tmp")
        self.fmt = fmt
        self._writer = None
        self.chunks = 0

    def write(self, df: pd.DataFrame) -> None:
        if self.fmt == "parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            table = pa.Table.from_pandas(df, preserve_index=False)
            if self._writer is None:
                self._writer = pq.ParquetWriter(self.tmp, table.schema, compression="zstd")
            self._writer.write_table(table)
        else:
            df.to_csv(self.tmp, index=False, float_format="%.9g", mode="a" if self.chunks else "w",
                      header=not self.chunks)  # fmt: skip
        self.chunks += 1

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self.tmp.unlink(missing_ok=True)


def read_table(run_dir: Path, name: str) -> pd.DataFrame:
    """Read ``run_dir/name.parquet`` or ``run_dir/name.csv``, whichever exists."""
    for fmt in FORMATS:
        path = run_dir / f"{name}.{fmt}"
        if path.exists():
            if fmt == "parquet":
                return pd.read_parquet(path)
            return pd.read_csv(path, dtype={"veh_id": str, "leader_id": str})
    raise FileNotFoundError(f"{run_dir}: no {name}.parquet or {name}.csv")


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
    tmp = path.with_name(f".{path.name}.tmp")
    text = json.dumps(_finite(obj), indent=2, sort_keys=False, allow_nan=False)
    tmp.write_text(text + "\n", encoding="utf-8")
    os.replace(tmp, path)
