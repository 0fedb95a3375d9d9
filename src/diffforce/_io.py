"""Files written atomically (write to a temporary file, then rename): a killed run never leaves a
half-written result behind."""
import csv
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write_bytes(path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_json(path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=_jsonable) + "\n")


def _jsonable(x):
    if isinstance(x, np.ndarray | np.generic) or hasattr(x, "__array__"):
        arr = np.asarray(x)
        return arr.item() if arr.ndim == 0 else arr.tolist()
    raise TypeError(f"cannot write {type(x).__name__} as JSON")


def csv_text(columns: dict[str, np.ndarray]) -> str:
    """CSV with a header from equal-length columns; floats written with full precision."""
    names = list(columns)
    data = [np.asarray(columns[n]) for n in names]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(names)
    for row in zip(*data):
        writer.writerow([_cell(v) for v in row])
    return buf.getvalue()


def _cell(v):
    v = np.asarray(v).item()
    if isinstance(v, bool):
        return int(v)
    return repr(float(v)) if isinstance(v, float) else v


def write_csv(path, columns: dict[str, np.ndarray]) -> None:
    atomic_write_text(path, csv_text(columns))


# ---------------------------------------------------------------------------------------------
# An append-only CSV log for long runs: each chunk of rows goes in with one write and an fsync, and
# a run killed mid-write leaves at most one partial last line, which `complete_rows` cuts off.

def csv_rows(columns: dict[str, np.ndarray]) -> str:
    """The rows of csv_text, without its header."""
    return csv_text(columns).split("\n", 1)[1]


def append_text(path, text: str) -> None:
    with open(path, "ab") as f:
        f.write(text.encode())
        f.flush()
        os.fsync(f.fileno())


def complete_rows(path, header: list[str]) -> int:
    """Number of complete data rows in the CSV log at path, cutting off a partial last line.

    Raises ValueError when the file's header is not `header` (a log of another run).
    """
    path = Path(path)
    data = path.read_bytes()
    if not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        with open(path, "r+b") as f:
            f.truncate(cut)
        data = data[:cut]
    lines = data.decode().splitlines()
    if not lines or lines[0].split(",") != header:
        found = lines[0] if lines else "(empty)"
        raise ValueError(f"{path}: header {found!r} does not match this run's columns {','.join(header)!r}")
    return len(lines) - 1


def read_csv(path, columns=None) -> dict[str, np.ndarray]:
    """A numeric CSV with a header as float columns (inf and nan allowed), or only the named ones."""
    with open(path) as f:
        names = f.readline().strip().split(",")
    wanted = names if columns is None else list(columns)
    index = [names.index(n) for n in wanted]
    body = np.loadtxt(path, delimiter=",", skiprows=1, usecols=index, ndmin=2)
    return {n: body[:, i] for i, n in enumerate(wanted)}
