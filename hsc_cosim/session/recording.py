"""Recording an open road: SUMO's FCD output turned into the run's trajectory table.

The ring records every car from its own sensor (:meth:`hsc_cosim.session.ring.RingRoad.
write_trajectories`); an open road, where cars enter and leave and change lanes, takes
SUMO's FCD output (Parquet) and converts it after the session, batch by batch.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from hsc_cosim.storage.atomic import TableStream

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa


def convert_fcd(
    fcd_file: Path,
    stem: Path,
    fmt: str,
    table: Callable[[pa.Table], pd.DataFrame | pa.Table | None],
    chunk_rows: int,
) -> Path:
    """SUMO's FCD Parquet -> ``stem.fmt``, ``chunk_rows`` FCD rows at a time.

    ``table`` turns a chunk of SUMO's FCD (columns named as SUMO names them,
    ``timestep_time, vehicle_id, vehicle_x`` ...) into trajectory rows (None: none); each chunk is
    one Parquet row group (or CSV append), so memory stays flat however long the run.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    stream = TableStream(stem, fmt)
    try:
        buf: list[pa.RecordBatch] = []
        held = 0
        batches = pq.ParquetFile(fcd_file).iter_batches(batch_size=chunk_rows)
        for batch in itertools.chain(batches, [None]):  # None: the end, flush the rest
            if batch is not None:
                buf.append(batch)
                held += batch.num_rows
            while held >= chunk_rows or (batch is None and held):
                whole = pa.Table.from_batches(buf)
                n = min(chunk_rows, held)
                part = whole.slice(0, n)
                buf, held = whole.slice(n).to_batches(), held - n
                rows = table(part)
                if rows is not None:
                    stream.write(rows)
        return stream.close()
    finally:
        stream.abort()
