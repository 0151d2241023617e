"""The table of a replay's estimates, chunk by chunk: CSV or Parquet, through pyarrow's streaming writers. It is a
valid file after every chunk's write is flushed; the caller writes it under a partial name and renames it when the
replay ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq


class TableSink:
    """The estimates, one row per sample, as ``table`` says: "csv" or "parquet". ``loc`` is written as
    ``line`` or ``frame``, whichever the log counts in."""

    def __init__(self, path: Path, loc_name: str, columns: tuple[str, ...], table: str = "parquet") -> None:
        self.path = path  #: where it is written (a partial name, renamed by the caller when it is complete)
        self.parquet = table == "parquet"
        self.columns = columns
        self.schema = pa.schema(
            [(loc_name if c == "loc" else c, pa.int64() if c in _INTEGER else pa.float64()) for c in columns]
        )
        # opened now, so a replay that stops before its first sample still leaves a table with its header
        self._writer = pq.ParquetWriter(path, self.schema) if self.parquet else pacsv.CSVWriter(path, self.schema)

    def samples(self, cols: dict[str, np.ndarray]) -> None:
        arrays = [cols[c].astype(np.int64) if c in _INTEGER else cols[c] for c in self.columns]
        self._writer.write_table(pa.Table.from_arrays(arrays, schema=self.schema))

    def close(self) -> None:
        self._writer.close()


_INTEGER = ("loc", "tick", "mode_shadow")
