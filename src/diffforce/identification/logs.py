"""Robot logs for identification: CSV or Parquet files of time, joint positions, velocities and
torques (and optionally a wrist force or a normal force), read, checked and cut into segments.

A log's columns are found by a mapping from the canonical names `t, q1..qn, dq1..dqn, tau1..taun,
fx, fy, fz, f_n` to the file's own names (default: the canonical names). Every fault of a log is an
InputError of one line naming the file, the row (1-based data row, the header not counted) and the
column. Velocities are optional (then derived from q).

A segment is a stretch of samples with no gap: a time step above `gap` times the file's median step
starts a new segment, so nothing is ever differentiated across a gap. A segment is also cut at the
training/validation split time. Each segment is differentiated on its own (smoothing.py).
"""
import dataclasses
import re
from pathlib import Path

import numpy as np

from diffforce.errors import InputError

FORCES = ("fx", "fy", "fz", "f_n")


@dataclasses.dataclass(frozen=True)
class Segment:
    """Samples without a gap (arrays of k samples; dq None where the log has no velocities)."""
    file: str
    first_row: int  # 1-based data row of the segment's first sample in its file
    t: np.ndarray  # (k,) [s]
    q: np.ndarray  # (k, n)
    dq: np.ndarray | None
    tau: np.ndarray  # (k, n)
    force: dict  # name -> (k,) for the force columns present


def _table(path: Path):
    """The file as a pyarrow Table, by its suffix: .csv (any compression Arrow knows) or .parquet/.pq."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq
    if not path.is_file():
        raise InputError(f"log file {str(path)!r} does not exist")
    suffixes = [s.lower() for s in path.suffixes]
    try:
        if suffixes and suffixes[-1] in (".parquet", ".pq"):
            return pq.read_table(path)
        if ".csv" in suffixes:
            return pacsv.read_csv(path)
    except (pa.ArrowInvalid, pa.ArrowException, OSError, UnicodeDecodeError) as err:
        raise InputError(f"log file {str(path)!r} cannot be read: {str(err).splitlines()[0]}") from None
    raise InputError(f"log file {str(path)!r} has suffix {''.join(path.suffixes)!r}: must be .csv or .parquet")


def _numeric(table, name: str, where: str) -> np.ndarray:
    """A column as float64; an InputError naming the first row that is not a number."""
    import pyarrow as pa
    column = table.column(name)
    try:
        values = column.cast(pa.float64()).to_numpy(zero_copy_only=False)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        raw = column.to_pylist()
        for row, value in enumerate(raw, start=1):
            try:
                float(value)
            except (TypeError, ValueError):
                raise InputError(f"log file {where}: row {row}, column {name!r} is {value!r}: must be a number") from None
        raise InputError(f"log file {where}: column {name!r} is of type {column.type}: must be numbers") from None
    return np.asarray(values, float)


def default_columns(n: int) -> dict:
    """The canonical column names of an n-joint log."""
    names = {"t": "t"}
    for kind in ("q", "dq", "tau"):
        names.update({f"{kind}{i}": f"{kind}{i}" for i in range(1, n + 1)})
    names.update({f: f for f in FORCES})
    return names


def read(path, n: int, columns: dict | None = None) -> dict:
    """One log as {"t": (N,), "q": (N, n), "dq": (N, n) or None, "tau": (N, n), "force": {...}},
    checked: every named column present and numeric, no NaN, strictly increasing time, and as many
    joints as the robot has. `columns` maps canonical names to the file's (defaults: the same)."""
    path = Path(path)
    where = repr(str(path))
    table = _table(path)
    names = default_columns(n)
    unknown = set(columns or {}) - set(names)
    if unknown:
        raise InputError(f"column mapping names {sorted(unknown)[0]!r}: not a log quantity; allowed: t, q1..q{n}, "
                         f"dq1..dq{n}, tau1..tau{n}, {', '.join(FORCES)}")
    names.update(columns or {})
    present = set(table.column_names)
    # a wrong joint count, said as such (not as a missing q4): the file's own qK columns counted
    for kind in ("q", "tau"):
        if names[f"{kind}1"] == f"{kind}1":
            found = sorted(int(m[1]) for c in present if (m := re.fullmatch(rf"{kind}(\d+)", c)))
            if found and found[-1] != n:
                raise InputError(f"log file {where} has joint columns {kind}1..{kind}{found[-1]}: the robot has {n} "
                                 f"joints (columns {kind}1..{kind}{n})")
    for key in ("t", *(f"{k}{i}" for k in ("q", "tau") for i in range(1, n + 1))):
        if names[key] not in present:
            shown = ", ".join(table.column_names[:12]) + (", ..." if len(table.column_names) > 12 else "")
            raise InputError(f"log file {where} has no column {names[key]!r} ({key}); its columns: {shown}")
    if table.num_rows < 2:
        raise InputError(f"log file {where} has {table.num_rows} rows: needs at least 2")
    has_dq = [names[f"dq{i}"] in present for i in range(1, n + 1)]
    if any(has_dq) and not all(has_dq):
        missing = names[f"dq{has_dq.index(False) + 1}"]
        raise InputError(f"log file {where} has no column {missing!r}: give every joint's velocity or none")
    wanted = ["t"] + [f"{k}{i}" for k in ("q", "dq", "tau") for i in range(1, n + 1) if k != "dq" or all(has_dq)]
    wanted += [f for f in FORCES if names[f] in present]
    data = {key: _numeric(table, names[key], where) for key in wanted}
    for key, values in data.items():
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise InputError(f"log file {where}: row {bad[0] + 1}, column {names[key]!r} is {values[bad[0]]}: "
                             "must be a finite number (drop the row or fill it)")
    t = data["t"]
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        k = back[0] + 1
        raise InputError(f"log file {where}: row {k + 1}, column {names['t']!r} is {t[k]!r}, not after row {k}'s "
                         f"{t[k - 1]!r}: time must increase strictly")
    stack = lambda kind: np.stack([data[f"{kind}{i}"] for i in range(1, n + 1)], axis=1)
    if all(has_dq):
        _time_unit(where, names["t"], t, stack("q"), stack("dq"))
    return dict(t=t, q=stack("q"), dq=stack("dq") if all(has_dq) else None, tau=stack("tau"),
                force={f: data[f] for f in FORCES if f in data})


# How far the positions' finite differences may disagree with the logged velocities (their median
# ratio over moving samples) before the time column is taken to be in another unit (ms, µs).
TIME_UNIT_FACTOR = 10.0


def _time_unit(where: str, column: str, t, q, dq) -> None:
    """Refuse a time column whose steps the logged velocities contradict: t in milliseconds makes the
    differences Δq/Δt a thousand times smaller than q̇, and every acceleration a million."""
    moving = np.abs(dq[1:]) > 1e-3 * max(float(np.max(np.abs(dq))), 1e-300)
    if not np.any(moving):
        return
    differences = np.abs(np.diff(q, axis=0) / np.diff(t)[:, None])
    ratio = float(np.median(differences[moving] / np.abs(dq[1:][moving])))
    if not 1 / TIME_UNIT_FACTOR <= ratio <= TIME_UNIT_FACTOR:
        step = float(np.median(np.diff(t)))
        raise InputError(f"log file {where}: column {column!r} has a median step of {step:.4g} s, with which the positions' "
                         f"differences are {ratio:.3g} times the logged velocities: must be seconds (the two agree within "
                         f"a factor of {TIME_UNIT_FACTOR:g}; a time in ms or µs is not)")


def segments(path, log: dict, gap: float = 5.0, cuts=()) -> list[Segment]:
    """The log cut at gaps (a step above `gap` times the median step) and at the times in `cuts`
    (a sample at or after a cut starts a new segment)."""
    t = log["t"]
    dt = np.diff(t)
    start = np.zeros(len(t), bool)
    start[0] = True
    start[1:] = dt > gap * np.median(dt)
    for cut in cuts:
        k = np.searchsorted(t, cut)
        if 0 < k < len(t):
            start[k] = True
    bounds = list(np.flatnonzero(start)) + [len(t)]
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        part = lambda x: None if x is None else x[a:b]
        out.append(Segment(str(path), a + 1, t[a:b], log["q"][a:b], part(log["dq"]), log["tau"][a:b],
                           {k: v[a:b] for k, v in log["force"].items()}))
    return out


def split(files, n: int, columns=None, validate=(), validation_fraction: float = 0.3, gap: float = 5.0):
    """(training segments, validation segments) of the log files: the `validate` files are the
    validation data when given; otherwise the last `validation_fraction` of each training file's
    duration is (0: no validation data)."""
    if not 0.0 <= validation_fraction < 1.0:
        raise InputError(f"validation_fraction={validation_fraction!r}: must be in [0, 1)")
    if not gap > 1.0:
        raise InputError(f"gap={gap!r}: must be > 1 (a multiple of the median time step)")
    training, validation = [], []
    for path in files:
        log = read(path, n, columns)
        if validate or validation_fraction == 0.0:
            training += segments(path, log, gap)
            continue
        t = log["t"]
        cut = t[0] + (1.0 - validation_fraction) * (t[-1] - t[0])
        for seg in segments(path, log, gap, cuts=(cut,)):
            (training if seg.t[0] < cut else validation).append(seg)
    for path in validate:
        validation += segments(path, read(path, n, columns), gap)
    return training, validation
