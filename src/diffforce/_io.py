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
    return repr(float(v)) if isinstance(v, float) else v


def write_csv(path, columns: dict[str, np.ndarray]) -> None:
    atomic_write_text(path, csv_text(columns))
