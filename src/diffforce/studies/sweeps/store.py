"""A sweep's rows on disk: one Parquet file per chunk, and sweep.csv beside them.

The Parquet chunks are the record. Each is complete or absent (written to a temporary file, synced
and renamed), so a killed run loses at most the chunks in flight and `--resume` continues after the
last one. Each carries a SHA-256 checksum of its values in its metadata: a resume verifies every
chunk, and recomputes the rows of a damaged one instead of reading it as data. sweep.csv (the command line's contract) is appended in row order once a chunk's Parquet
file exists, and rebuilt from the chunks on resume, so it is complete and exact when the command
ends. Writing runs on a background thread: chunk k is written while chunk k+1 is computed, and at
most one chunk waits to be written, so memory stays bounded by the chunk.
"""
import hashlib
import re
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from diffforce import _io
from diffforce.errors import InputError

CHUNK_NAME = re.compile(r"rows_(\d{12})_(\d{12})\.parquet")
CHECKSUM = b"diffforce_sha256"


def checksum(table: pa.Table) -> bytes:
    """SHA-256 of a chunk's columns: their names, dtypes and values, in order."""
    h = hashlib.sha256()
    for name in table.column_names:
        values = np.ascontiguousarray(table.column(name).to_numpy())
        h.update(name.encode() + b"\0" + str(values.dtype).encode() + b"\0" + values.tobytes())
    return h.hexdigest().encode()


class RowStore:
    """The rows of one sweep in `folder`: folder/chunks/rows_LO_HI.parquet and folder/sweep.csv."""

    def __init__(self, folder, columns: list[str]):
        self.folder = Path(folder)
        self.chunks = self.folder / "chunks"
        self.csv = self.folder / "sweep.csv"
        self.columns = list(columns)
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="diffforce-writer")
        self._pending: Future | None = None

    def exists(self) -> bool:
        return self.chunks.exists() or (self.csv.exists() and self.csv.stat().st_size > 0)

    def create(self) -> None:
        self.chunks.mkdir(parents=True, exist_ok=True)
        _io.atomic_write_text(self.csv, ",".join(self.columns) + "\n")

    def files(self) -> list[tuple[int, int, Path]]:
        """(first row, end row, path) of every chunk file, in row order; checks they are contiguous."""
        if not self.chunks.is_dir():
            raise InputError(f"{self.folder}: has sweep.csv but no chunks/ folder (written by an older diffforce?): "
                             "choose another --out")
        found = []
        for path in self.chunks.iterdir():
            m = CHUNK_NAME.fullmatch(path.name)
            if m:
                found.append((int(m[1]), int(m[2]), path))
        found.sort()
        expected = 0
        for lo, hi, path in found:
            if lo != expected or hi <= lo:
                raise InputError(f"{path}: chunk starts at row {lo}, but the rows before it end at {expected}: "
                                 "the folder was changed by hand; choose another --out")
            expected = hi
        return found

    def damaged(self) -> list[tuple[int, int, Path]]:
        """(first row, end row, path) of every chunk that cannot be trusted: unreadable, of other
        columns or row count, or whose values do not match the checksum written with them."""
        bad = []
        for lo, hi, path in self.files():
            try:
                table = pq.read_table(path)
                ok = (table.column_names == self.columns and table.num_rows == hi - lo
                      and (table.schema.metadata or {}).get(CHECKSUM) == checksum(table))
            except (OSError, pa.ArrowException):
                ok = False
            if not ok:
                bad.append((lo, hi, path))
        return bad

    def complete_rows(self) -> int:
        """Rows 0..n-1 recorded in chunks (after `damaged` ones were recomputed)."""
        files = self.files()
        return files[-1][1] if files else 0

    def rebuild_csv(self) -> None:
        """sweep.csv anew from the chunks (after a kill it may lag behind them, or end in a torn line)."""
        parts = [(",".join(self.columns) + "\n").encode()]
        parts += [_io.csv_bytes(pq.read_table(path), header=False) for _, _, path in self.files()]
        _io.atomic_write_bytes(self.csv, b"".join(parts))

    def put(self, first_row: int, columns: dict[str, np.ndarray], csv: bool = True) -> None:
        """Write a chunk of rows in the background, after the previous one is written; csv=False
        writes its Parquet file only (rows recomputed out of order: sweep.csv is rebuilt after)."""
        table = pa.table({k: np.asarray(columns[k]) for k in self.columns})
        table = table.replace_schema_metadata({CHECKSUM: checksum(table)})
        self.wait()
        self._pending = self._pool.submit(self._write, first_row, table, csv)

    def wait(self) -> None:
        """Block until the chunk being written is on disk; re-raise what went wrong writing it."""
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()

    def close(self) -> None:
        try:
            self.wait()
        finally:
            self._pool.shutdown()

    def _write(self, first_row: int, table: pa.Table, csv: bool = True) -> None:
        buf = pa.BufferOutputStream()
        pq.write_table(table, buf, compression="none")  # floats barely compress; snappy tripled the cost
        name = f"rows_{first_row:012d}_{first_row + table.num_rows:012d}.parquet"
        _io.atomic_write_bytes(self.chunks / name, buf.getvalue().to_pybytes())
        if csv:
            _io.append_bytes(self.csv, _io.csv_bytes(table, header=False))

    def read(self, names=None) -> dict[str, np.ndarray]:
        """The named columns (all by default) of every complete chunk, as NumPy arrays."""
        names = self.columns if names is None else list(names)
        tables = [pq.read_table(path, columns=names) for _, _, path in self.files()]
        if not tables:
            return {n: np.zeros(0) for n in names}
        table = pa.concat_tables(tables)
        return {n: table.column(n).to_numpy() for n in names}
