"""Recording an open road: SUMO's FCD output turned into the run's trajectory table, and
SUMO's edge-based outputs into CSV tables.

The ring records every car from its own sensor (:meth:`hsc_cosim.session.ring_road.RingRoad.
write_trajectories`); an open road, where cars enter and leave and change lanes, takes
SUMO's FCD output (Parquet) and converts it after the session, batch by batch.
"""

from __future__ import annotations

import itertools
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hsc_cosim.metrics.trajectory import OPEN_ROAD_TRAJECTORY
from hsc_cosim.storage.atomic import TableStream, arrow_array, string_array, write_text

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

    stream = TableStream(stem, fmt, strings_only=True)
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


EMISSION_COLUMNS = {"sampledSeconds": "sampled_s", "fuel_abs": "fuel_mg", "CO2_abs": "co2_mg"}
"""``emissions.csv``: SUMO's edge-based emissions (HBEFA, mg) by edge and interval."""


TRAFFIC_COLUMNS = {
    "sampledSeconds": "sampled_s",
    "speed": "speed_mps",
    "density": "density_veh_per_km",
    "entered": "entered",
    "left": "left",
}
"""``edges.csv``: SUMO's edge-based traffic measures by edge and interval (a
configuration's network; speed: distance driven over time spent, density per km of
edge, all lanes)."""


def convert_edge_output(sumo_dir: Path, out: Path, name: str, columns: dict[str, str]) -> list[str]:
    """SUMO's edge-based output ``sumo_dir/name.xml`` -> ``out/name.csv`` (``begin_s,
    end_s, edge`` and ``columns``: SUMO's attribute -> our column, SUMO's units); returns
    the file written (none if SUMO wrote none)."""
    xml_file, csv_file = sumo_dir / f"{name}.xml", out / f"{name}.csv"
    if not xml_file.exists():
        return []
    rows = [",".join(["begin_s", "end_s", "edge", *columns.values()])]
    for _, el in ET.iterparse(xml_file):
        if el.tag == "interval":
            for e in el.iter("edge"):
                rows.append(
                    ",".join(
                        [
                            el.get("begin"),
                            el.get("end"),
                            e.get("id"),
                            *(e.get(a, "") for a in columns),
                        ]
                    )
                )
            el.clear()
    write_text("\n".join(rows) + "\n", csv_file)
    xml_file.unlink()
    return [csv_file.name]


def open_road_table(columns: Mapping[str, object]) -> pa.Table:
    """An open road's trajectory rows (:data:`~hsc_cosim.metrics.trajectory.
    OPEN_ROAD_TRAJECTORY`: its columns in its order, each of its type) from ``columns``
    (Arrow arrays or NumPy arrays by name)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    def column(values: object, kind: str) -> pa.Array | pa.ChunkedArray:
        t = pa.type_for_alias(kind)
        if not isinstance(values, pa.Array | pa.ChunkedArray):  # pa.array would import pandas
            strings = pa.types.is_string(t)
            values = string_array(list(values)) if strings else arrow_array(np.asarray(values))
        return values if values.type == t else pc.cast(values, t)

    return pa.table({name: column(columns[name], k) for name, k in OPEN_ROAD_TRAJECTORY.items()})
