"""Files written atomically (write to a temporary file, then rename): a killed run never leaves a
half-written result behind. A write that fails (a full disk, a read-only folder) raises an OSError
that names the file it was writing. JSON is strict (RFC 8259): NaN and ±Infinity are written as null,
which any JSON reader takes; docs/spec.md §7 states what null means in each file."""
import contextlib
import errno
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from diffforce.errors import InputError


def output_folder(folder, option: str = "--out", create: bool = True) -> Path:
    """The folder, created if need be (create=False: only checked, before any work); an InputError
    naming it when it cannot hold results."""
    folder = Path(folder)
    for part in (folder, *folder.parents):
        if part.is_symlink() and not part.exists():  # dangling, or a loop
            raise InputError(f"{option}={str(folder)!r}: {str(part)!r} is a symbolic link to nothing (dangling, or a loop)")
        if part.exists():
            if not part.is_dir():
                raise InputError(f"{option}={str(folder)!r}: {str(part)!r} is a file, not a folder")
            if not os.access(part, os.W_OK | os.X_OK):
                raise InputError(f"{option}={str(folder)!r}: {str(part)!r} is not writable")
            break
    if create:
        folder.mkdir(parents=True, exist_ok=True)
    return folder


@contextlib.contextmanager
def owned(folder):
    """Hold an advisory lock on an output folder for one run: a second run on the same folder, in
    this process or another, is refused instead of interleaving its writes. The operating system
    releases the lock when the process ends, however it ends."""
    from filelock import FileLock, Timeout
    folder = output_folder(folder)
    lock = FileLock(folder / ".lock", thread_local=False)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        raise InputError(f"{folder} is in use by another diffforce run (it holds {folder / '.lock'}): "
                         "wait for it to end, or choose another --out") from None
    try:
        yield folder
    finally:
        lock.release()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Files get the permissions the umask gives (mkstemp alone would make them 0600).
FILE_MODE = 0o666 & ~_umask()


@contextlib.contextmanager
def naming(path):
    """Re-raise an OSError of the block with `path` as its file name: the system's own error for a
    full disk (ENOSPC from write) names no file, and the user needs to know which one failed."""
    try:
        yield
    except OSError as err:
        if err.filename is not None or err.errno is None:
            raise
        raise type(err)(err.errno, err.strerror or os.strerror(err.errno), str(path)) from err


def remedy(err: OSError) -> str:
    """What to do about a failed write, by its cause."""
    if err.errno in (errno.ENOSPC, errno.EDQUOT):
        return "free space on that disk, or choose another output on another disk"
    if err.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return "fix its permissions, or choose another output"
    if err.errno == errno.ELOOP:
        return "the path goes through a loop of symbolic links: choose another output"
    return "fix the path, or choose another output"


def atomic_write_bytes(path, data: bytes) -> None:
    path = Path(path)
    with naming(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fchmod(f.fileno(), FILE_MODE)
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        fsync_dir(path.parent)


def fsync_dir(folder) -> None:
    """Make a rename in `folder` durable (the new name lives in the directory's own data)."""
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def append_bytes(path, data: bytes) -> None:
    with naming(path), open(path, "ab") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def save_figure(fig, path, **savefig) -> None:
    """A Matplotlib figure written atomically, in the format its suffix names."""
    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", **savefig)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_json(path, obj) -> None:
    atomic_write_text(path, json_text(obj))


def json_text(obj) -> str:
    """Strict JSON of obj (dicts, lists, numbers, NumPy and JAX arrays): non-finite numbers as null."""
    return json.dumps(strict(obj), indent=2, allow_nan=False) + "\n"


def strict(x):
    """obj with arrays as lists and every NaN or ±Infinity as None (JSON's null)."""
    if isinstance(x, dict):
        return {k: strict(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [strict(v) for v in x]
    if isinstance(x, bool | int | str) or x is None:
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, np.ndarray | np.generic) or hasattr(x, "__array__"):
        arr = np.asarray(x)
        return strict(arr.item() if arr.ndim == 0 else arr.tolist())
    raise TypeError(f"cannot write {type(x).__name__} as JSON")


def csv_bytes(columns, header: bool = True) -> bytes:
    """CSV of equal-length columns (a dict of arrays or a pyarrow Table), with a header unless told
    not to; floats in their shortest round-trip form, booleans as 0/1. Written in bulk by Arrow."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    if not isinstance(columns, pa.Table):
        columns = pa.table({k: (lambda a: a.astype(np.int64) if a.dtype == bool else a)(np.asarray(v))
                            for k, v in columns.items()})
    buf = io.BytesIO()
    if header:
        buf.write((",".join(columns.column_names) + "\n").encode())
    pacsv.write_csv(columns, buf, pacsv.WriteOptions(include_header=False))
    return buf.getvalue()


def write_csv(path, columns: dict[str, np.ndarray]) -> None:
    atomic_write_bytes(path, csv_bytes(columns))


def read_csv(path, columns=None) -> dict[str, np.ndarray]:
    """A numeric CSV with a header as float columns (inf and nan allowed), or only the named ones."""
    with open(path) as f:
        names = f.readline().strip().split(",")
    wanted = names if columns is None else list(columns)
    index = [names.index(n) for n in wanted]
    body = np.loadtxt(path, delimiter=",", skiprows=1, usecols=index, ndmin=2)
    return {n: body[:, i] for i, n in enumerate(wanted)}
