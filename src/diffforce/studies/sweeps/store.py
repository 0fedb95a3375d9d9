"""A sweep's rows on disk: one Parquet file per chunk, and sweep.csv beside them.

The Parquet chunks are the record. Each is complete or absent (written to a temporary file, synced
and renamed), so a killed run loses at most the chunks in flight and `--resume` continues after the
last one. Each carries in its metadata its row range, the sweep's identity (its config's digest) and
a SHA-256 checksum of these and its values: a resume verifies every chunk against its file name,
this sweep and its own `row` column, and recomputes the rows of a damaged one (or one copied from
elsewhere) instead of reading it as data. sweep.csv (the command line's contract) is appended in row order once a chunk's Parquet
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
ROWS = b"diffforce_rows"  # "first,end": the rows first..end-1 the chunk holds
SWEEP = b"diffforce_sweep"  # the identity (config digest) of the sweep that wrote it


def checksum(table: pa.Table, rows: bytes, sweep: bytes) -> bytes:
    """SHA-256 of a chunk's row range, sweep identity and columns (names, dtypes and values, in order)."""
    h = hashlib.sha256(rows + b"\0" + sweep + b"\0")
    for name in table.column_names:
        values = np.ascontiguousarray(table.column(name).to_numpy())
        h.update(name.encode() + b"\0" + str(values.dtype).encode() + b"\0" + values.tobytes())
    return h.hexdigest().encode()


class RowStore:
    """The rows of one sweep in `folder`: folder/chunks/rows_LO_HI.parquet and folder/sweep.csv."""

    def __init__(self, folder, columns: list[str], identity: str | None = None):
        self.folder = Path(folder)
        # the sweep's config digest: written into each chunk, and required of it by `damaged`
        # (None: a reader that does not know it, which checks all else)
        self.identity = None if identity is None else identity.encode()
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

    def damaged(self) -> list[tuple[int, int, Path, str]]:
        """(first row, end row, path, why) of every chunk that cannot be trusted: unreadable, of
        other columns, whose metadata or values do not match the checksum written with them, or
        that holds rows other than its name says or another sweep's (a file copied over it)."""
        bad = []
        for lo, hi, path in self.files():
            try:
                why = self._fault(pq.read_table(path), lo, hi)
            except (OSError, pa.ArrowException) as err:
                why = f"unreadable ({type(err).__name__})"
            if why:
                bad.append((lo, hi, path, why))
        return bad

    def _fault(self, table: pa.Table, lo: int, hi: int) -> str | None:
        """Why a chunk read from the file named for rows lo..hi-1 cannot be trusted, or None."""
        meta = table.schema.metadata or {}
        rows, sweep = meta.get(ROWS, b""), meta.get(SWEEP, b"")
        if table.column_names != self.columns:
            return "it has other columns"
        if meta.get(CHECKSUM) != checksum(table, rows, sweep):
            return "its values do not match their checksum"
        if rows != f"{lo},{hi}".encode():
            return f"it records rows {rows.decode(errors='replace')!r}, its name {lo},{hi}"
        if self.identity is not None and sweep != self.identity:
            return f"it was written by another sweep (digest {sweep.decode(errors='replace')!r})"
        if not np.array_equal(table.column("row").to_numpy(), np.arange(lo, hi)):
            return f"its row column is not {lo}..{hi - 1}"
        return None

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
        rows = f"{first_row},{first_row + table.num_rows}".encode()
        sweep = self.identity or b""
        table = table.replace_schema_metadata({ROWS: rows, SWEEP: sweep, CHECKSUM: checksum(table, rows, sweep)})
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
