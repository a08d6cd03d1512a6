"""The LeRobot v3.0 files as this package writes and reads them: the
format's constants, the chunked parquet writer, the tasks table, and the
arrow conversions of the record arrays."""

from __future__ import annotations

import json
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..store import as_utc

CODEBASE_VERSION = "v3.0"
FORMAT = "wam_gad-lerobot"
FORMAT_VERSION = 2          # 2: two levels, masked Cartesian set point, full statistics
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 500
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
STREAMS = ("env_steps", "tracking_frames", "trackables", "trackable_samples", "hand_samples", "grasp_contacts",
           "calibrations")


def vec(a: np.ndarray, width: int) -> pa.FixedSizeListArray:
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    return pa.FixedSizeListArray.from_arrays(pa.array(a, pa.float64()), width)


def list_of_points(arrays: Sequence[np.ndarray], width: int = 3) -> pa.ListArray:
    """Variable-length lists of fixed-size points: one list per row."""
    offsets = np.zeros(len(arrays) + 1, np.int32)
    offsets[1:] = np.cumsum([a.shape[0] for a in arrays])
    flat = np.concatenate([np.asarray(a, np.float64).reshape(-1) for a in arrays]) if arrays else np.zeros(0)
    return pa.ListArray.from_arrays(pa.array(offsets), vec(flat, width))


def points(col: pa.ChunkedArray | pa.Array, width: int = 3) -> list[np.ndarray]:
    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    offsets = col.offsets.to_numpy()
    flat = col.values.values.to_numpy(zero_copy_only=False).reshape(-1, width)
    return [flat[offsets[j]:offsets[j + 1]].copy() for j in range(len(col))]


def fsl(col: pa.ChunkedArray | pa.Array, width: int) -> np.ndarray:
    col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    return col.values.to_numpy(zero_copy_only=False).reshape(-1, width).copy()


def iso(dt: datetime | None) -> str | None:
    return None if dt is None else dt.isoformat()


def from_iso(s: str | None) -> datetime | None:
    return None if s is None else as_utc(datetime.fromisoformat(s))


class ChunkedParquet:
    """Parquet files under ``<root>/<prefix>/chunk-XXX/file-YYY.parquet``;
    a new file starts (between episodes) once one passes ``max_mb``."""

    def __init__(self, root: Path, prefix: str, max_mb: float = DATA_FILE_SIZE_MB):
        self.root, self.prefix, self.max_bytes = root, prefix, max_mb * 1024 * 1024
        self.chunk = self.file = 0
        self._writer: pq.ParquetWriter | None = None
        self._bytes = 0
        self.files: list[str] = []

    def location(self) -> tuple[int, int]:
        """(chunk_index, file_index) the next episode goes to."""
        if self._writer is not None and self._bytes >= self.max_bytes:
            self._close_file()
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
        return self.chunk, self.file

    def write(self, table: pa.Table) -> None:
        if self._writer is None:
            rel = f"{self.prefix}/" + CHUNK_FILE.format(chunk_index=self.chunk, file_index=self.file)
            path = self.root / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, table.schema)
            self.files.append(rel)
            self._bytes = 0
        self._writer.write_table(table)
        self._bytes += table.nbytes

    def _close_file(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def close(self) -> None:
        self._close_file()


def write_tasks(root: Path, tasks: dict[str, int]) -> None:
    """``meta/tasks.parquet`` as pandas writes LeRobot's DataFrame indexed
    by task string (pandas metadata included, so ``pd.read_parquet`` gives
    the same frame back)."""
    names = list(tasks)
    table = pa.table({"task_index": pa.array([tasks[t] for t in names], pa.int64()),
                      "task": pa.array(names, pa.string())})
    pandas_meta = {"index_columns": ["task"], "column_indexes": [{"name": None, "field_name": None,
                   "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": "task", "field_name": "task", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, root / "meta/tasks.parquet")
