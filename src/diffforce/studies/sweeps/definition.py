"""Parameter studies: what a sweep is, read from its config, and the metrics of one row.

A sweep evaluates a grid (the Cartesian product of its axes) or a seeded random sample of
parameter combinations. Each row is one scenario with its axis values, varied on the base by the
rule of `vary`; its metrics are reduced inside the rollout's scan (no per-step storage), so memory
grows with the chunk size, not with the horizon or the number of rows. evaluation.py runs rows
over a device mesh; run.py stores them chunk by chunk (store.py) and resumes.
"""
import dataclasses
import math
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import msgspec
import numpy as np

from diffforce.analysis import metrics
from diffforce.analysis import stability as stability_lib
from diffforce.errors import ConfigError, InputError
from diffforce.simulation.parameters import parameter_names, vary
from diffforce.simulation.rollout import combine, rollout
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import system_of
from diffforce.simulation.validation import SINGULAR, STABLE_STEP, check, computable, step_rate, valid
from diffforce.studies import budget
from diffforce.studies.config import reader, schema

# Metrics of each channel written by default, and those that may be asked for as well.
DEFAULT_METRICS = ("settling_time", "error_settling_time", "overshoot", "peak", "final", "steady_state_error", "ise")
METRICS = (*DEFAULT_METRICS, "rise_time", "peak_time", "iae", "itae", "jump_margin", "band_crossings")
# Rows each device advances together. On the 2-core CPU with multi-output fusion, 4096 rows of
# stiffness_slanted ran fastest in batches of 64 (1.05e8 counted steps/s, against 0.8e8 at 32 and
# 128, and 0.47e8 for the whole share at once without fusion); benchmarks/bench_sweep.py measures it.
LANES = 64


@dataclasses.dataclass(frozen=True)
class Axis:
    """One swept parameter: discrete values, or a continuous range (random samples only)."""

    name: str
    values: np.ndarray | None = None  # grid values
    low: float | None = None  # continuous range [low, high]
    high: float | None = None
    log: bool = False  # log-uniform rather than uniform

    def __len__(self) -> int:
        return len(self.values)

    @property
    def extremes(self) -> np.ndarray:
        """The values that bound this axis (eager validation; every row is checked when it runs)."""
        return np.array([self.values.min(), self.values.max()]) if self.values is not None else np.array([self.low, self.high])

    def draw(self, u: np.ndarray) -> np.ndarray:
        """Map uniform samples u in [0, 1) to this axis."""
        if self.values is not None:
            return self.values[np.minimum((u * len(self.values)).astype(np.int64), len(self.values) - 1)]
        if self.log:
            return np.exp(np.log(self.low) + u * (np.log(self.high) - np.log(self.low)))
        return self.low + u * (self.high - self.low)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parameter study: base scenario, axes, what to measure and how to chunk it."""

    base: Scenario
    axes: tuple[Axis, ...]
    model: str = "fixed"  # what the controller's model does while the axes vary the plant (`vary`)
    samples: int | None = None  # None: the Cartesian product of the axes; else this many random rows
    seed: int = 0
    metrics: tuple[str, ...] = DEFAULT_METRICS
    target: str = "final"  # settling band around the last sample ("final") or the reference's end value
    threshold: float = 0.02
    tolerance: float = 0.01
    chunk: int = 4096
    figures: tuple[dict, ...] = ()
    dtype: str = "float64"  # or "float32": ~2x the rows per second, metrics to ~1e-3 relative
    lanes: int = LANES  # rows each device advances together (lax.map batch): cache-sized
    stability: bool = False  # an exact stability margin per row (analysis/stability.py), beside `stable`

    @property
    def names(self) -> list[str]:
        return [a.name for a in self.axes]

    @property
    def n_rows(self) -> int:
        return self.samples if self.samples is not None else math.prod(len(a) for a in self.axes)

    @property
    def passes(self) -> int:
        """Rollouts per row: a first one finds y_final when the band is around the last sample.

        (Keeping the channel's samples instead, to find the band afterwards, was measured slower:
        any per-step output of the scan makes XLA's multi-output-fused loop ~200x slower on CPU.)
        """
        return 2 if self.target == "final" else 1

    @property
    def columns(self) -> list[str]:
        metric_columns = [f"{c}_{m}" for c in metrics.CHANNELS for m in self.metrics]
        singular = ["singular"] if self.base.plant.arm.can_be_singular else []
        saturated = list(system_of(self.base).STUDY_COLUMNS)
        return ["row", *self.names, *metric_columns, "stable", *self.margin_columns, "dt_ok", "valid", *singular,
                *saturated]

    def row_margin(self, values) -> dict:
        """The linearisation's verdict on one row (stability.margin), next to the simulation's;
        NaN for an invalid row."""
        scn = self.scenario(values)
        return {self.margin_kind.name: jnp.where(valid(scn), stability_lib.margin(scn).value, jnp.nan)}

    @property
    def margin_kind(self) -> stability_lib.MarginKind:
        """What the margin column measures (the spectral abscissa or radius), by the base's control."""
        return stability_lib.MARGIN_KINDS[self.base.control]

    @property
    def margin_columns(self) -> list[str]:
        return [self.margin_kind.name] if self.stability else []

    def parameters(self, start: int, stop: int) -> np.ndarray:
        """(stop - start, n_axes) parameter values of rows start..stop-1.

        Grid rows run through the product with the last axis fastest. Random rows draw from
        counter-based keys fold_in(seed, row), so a row's values depend on neither the chunk size
        nor the device count.
        """
        return self.parameters_of(np.arange(start, stop))

    def parameters_of(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), n_axes) parameter values of the given row numbers."""
        if self.samples is None:
            index = np.unravel_index(rows, [len(a) for a in self.axes])
            return np.stack([a.values[i] for a, i in zip(self.axes, index)], axis=1)
        u = np.asarray(_uniform_rows(self.seed, rows, len(self.axes)))
        return np.stack([a.draw(u[:, i]) for i, a in enumerate(self.axes)], axis=1)

    def scenario(self, values) -> Scenario:
        """The scenario of one row: axis values (n_axes,) varied on the base by the rule of `vary`."""
        return vary(self.base, {n: values[i] for i, n in enumerate(self.names)}, self.model)

    def row_metrics(self, values) -> dict:
        """Metrics of one row; pure and jittable. Unused metrics cost nothing: the scan drops them."""
        scn = self.scenario(values)
        if self.dtype != "float64":
            scn = scn.astype(jnp.dtype(self.dtype))
        channels = tuple(metrics.CHANNELS)

        if self.target == "reference":
            end = scn.dt * scn.steps
            targets = {"position": scn.reference.position(end), "force": scn.reference.force(end)}
        else:
            targets = metrics.final_values(scn, channels)
        reducers = {c: metrics.step_metrics(c, metrics.bands(targets[c], self.threshold, self.tolerance, scn.q0))
                    for c in channels}
        singular = scn.plant.arm.can_be_singular
        if singular:  # how close the arm came to a singular J_p
            reducers["reach"] = metrics.least("manipulability")
        if system_of(scn).EFFORT_LIMITED:  # how long any joint's command was beyond its effort limit
            reducers["saturated"] = metrics.saturation_time(scn.plant.arm.dof)
        result = rollout(scn, combine(**reducers))
        # Rows are checked one by one (the axes' combinations included): an invalid row, or one
        # whose step the integrator cannot take stably, gets NaN metrics and valid = 0; a row whose
        # arm came near a singular configuration gets NaN metrics and singular = 1.
        rate = step_rate(scn)
        ok = computable(scn)
        near = result["reach"] < SINGULAR if singular else jnp.zeros((), bool)
        out = {f"{c}_{m}": jnp.where(ok & ~near, result[c][m], jnp.nan) for c in channels for m in self.metrics}
        out["stable"] = result["force"]["stable"]
        out["dt_ok"] = rate <= STABLE_STEP[scn.integrator]
        out["valid"] = ok
        if singular:
            out["singular"] = near
        if "saturated" in result:
            out["saturated_s"] = jnp.where(ok, result["saturated"], jnp.nan)
        return out

@partial(jax.jit, static_argnums=2)  # compiled once per chunk shape, not re-traced every chunk
def _uniform_rows(seed, rows, n_axes):
    """U[0, 1) samples (len(rows), n_axes) from counter-based keys fold_in(key(seed), row)."""
    key = jax.random.key(seed)
    return jax.vmap(lambda r: jax.random.uniform(jax.random.fold_in(key, r), (n_axes,)))(rows)


# ---------------------------------------------------------------------------------------------
# Config

def _axis(name: str, declared, random: bool) -> Axis:
    where = f"[axes] {name}"
    if isinstance(declared, dict) and len(declared) == 1 and next(iter(declared)) in ("uniform", "loguniform"):
        (how, args), = declared.items()
        if not random:
            raise ConfigError(f"{where}: {how} ranges need random sampling ([sample] n = ...); a grid needs a list, linear or log")
        if not (isinstance(args, list) and len(args) == 2 and all(isinstance(v, int | float) for v in args) and args[0] < args[1]):
            raise ConfigError(f"{where}: {how} = {args!r} must be [lo, hi] with lo < hi")
        if how == "loguniform" and args[0] <= 0:
            raise ConfigError(f"{where}: loguniform = {args!r} needs lo > 0")
        return Axis(name, low=float(args[0]), high=float(args[1]), log=how == "loguniform")
    return Axis(name, values=reader.values_of(declared, where))


def sweep_from_config(cfg: dict) -> Sweep:
    """A Sweep from a parsed TOML config; ConfigError names a bad key, its value and the rule."""
    c, base = reader.decode_study(cfg, schema.SweepConfig)
    try:
        check(base)
    except InputError as err:
        raise ConfigError(f"config: the base scenario is invalid: {err}") from None
    samples, seed = (c.sample.n, c.sample.seed) if c.sample is not None else (None, 0)

    reader.check_keys(c.axes, parameter_names(base), "[axes]")
    axes = tuple(_axis(name, declared, samples is not None) for name, declared in c.axes.items())
    overlap = [a.name for a in axes if a.name in c.set]
    if overlap:
        raise ConfigError(f"[axes]: {overlap[0]!r} is also fixed in [set]")

    names = tuple(c.metrics.names if c.metrics.names is not None else DEFAULT_METRICS)
    for i, n in enumerate(names):
        if n not in METRICS:
            raise ConfigError(f"[metrics]: {n!r} in key 'names' is not one of {', '.join(METRICS)}")
        if n in names[:i]:
            raise ConfigError(f"[metrics]: {n!r} appears more than once in key 'names'")
    figures = tuple(_figure(f, i, axes, names) for i, f in enumerate(c.figure))
    files = [f.file for f in figures]
    if len(set(files)) != len(files):
        raise ConfigError(f"[[figure]]: file {next(f for f in files if files.count(f) > 1)!r} is named by more than one figure")
    sweep = Sweep(base, axes, c.model, samples, seed, names, c.metrics.target, c.metrics.threshold, c.metrics.tolerance,
                  c.chunk, figures, dtype=c.dtype, lanes=c.lanes, stability=c.metrics.stability)
    _validate_axes(sweep)
    return sweep


# Sizes refused unless the user raises the limit (--allow-large): work that would not fit.
LIMITS = {"rows": 10**9, "hours": 24.0, "memory_share": 0.5}  # memory: a share of this machine's
CSV_BYTES_PER_CELL = 20  # shortest round-trip floats, measured on sweep.csv files
CHUNK_FILE_BYTES = 8192  # a Parquet file's footer and its file system blocks, beyond its values
# A chunk's columns are held about this many times at once: the devices' result, its host copy,
# and the chunk being written while the next one computes.
CHUNK_COPIES = 3


def estimate(sweep: Sweep, devices: int = 1) -> dict:
    """Rows, integrator steps per row, the step rate planned and its source, bytes on disk (Parquet
    chunks plus sweep.csv), memory (a chunk's columns and every lane's state) and expected run time
    on a 2-core CPU."""
    rows, cells = sweep.n_rows, sweep.n_rows * len(sweep.columns)
    files = -(-rows // sweep.chunk)
    steps = sweep.base.steps * sweep.base.substeps  # substeps counted: each is a step of the integrator
    rate, source = budget.step_rate(sweep.base)
    rate = min(rate, rows * budget.step_rate(sweep.base, batched=False)[0])  # a few rows fill no batch
    chunk = -(-min(sweep.chunk, rows) // devices) * devices
    lanes = devices * min(sweep.lanes, chunk // devices)
    return {"rows": rows, "steps": steps, "passes": sweep.passes, "rate": rate, "rate_source": source,
            "bytes": cells * (8 + CSV_BYTES_PER_CELL) + files * CHUNK_FILE_BYTES,
            "memory": CHUNK_COPIES * chunk * len(sweep.columns) * 8 + lanes * budget.lane_state_bytes(sweep.base),
            "hours": rows * steps * sweep.passes / rate / 3600}


def check_size(sweep: Sweep, out, allow_large: bool = False) -> dict:
    """Refuse a sweep that would not fit on the disk, or beyond LIMITS (run time, rows, memory)
    unless allow_large."""
    import os
    import shutil
    est = estimate(sweep, jax.device_count())
    out = Path(os.path.abspath(out))  # not resolve(): it raises on a loop of symbolic links
    where = out
    while not where.exists():
        where = where.parent
    free = shutil.disk_usage(where).free
    if where == out:  # a resumed sweep's own files are part of what it needs
        free += sum(f.stat().st_size for f in where.rglob("*") if f.is_file())
    said = (f"{est['rows']:,} rows × {est['steps']:,} steps × {est['passes']} pass(es), about {est['bytes'] / 1e9:.3g} GB "
            f"on disk, {est['memory'] / 1e9:.3g} GB of memory and {budget.duration_text(est['hours'])} on a 2-core CPU at "
            f"{est['rate']:.3g} steps/s ({est['rate_source']})")
    if est["bytes"] > free:
        raise ConfigError(f"the sweep needs {said}, but {where} has {free / 1e9:.3g} GB free")
    budget.plan(sweep.base, "the sweep", cost=sweep.passes, resumable=True, allow_large=allow_large)  # one row's horizon
    if allow_large:
        return est
    if est["rows"] > LIMITS["rows"] or est["hours"] > LIMITS["hours"]:
        raise ConfigError(f"the sweep needs {said}: beyond {LIMITS['rows']:,} rows or {LIMITS['hours']:g} h; "
                          "sample fewer rows or a shorter duration, or pass --allow-large to run it anyway")
    memory = budget.machine_memory()
    if est["memory"] > LIMITS["memory_share"] * memory:
        raise ConfigError(f"the sweep needs {said}: beyond {LIMITS['memory_share']:.0%} of this machine's "
                          f"{memory / 1e9:.3g} GB; pass a smaller --chunk, or --allow-large to run it anyway")
    return est


def _validate_axes(sweep: Sweep) -> None:
    """Check every axis value on the base scenario (docs/spec.md §9), so a bad value fails before the run.

    The step-size rule depends on combinations (k_e with k_p, say): it is not raised here but
    reported per row as `dt_ok`, beside `stable`, which says whether the rollout stayed finite.
    """
    for i, axis in enumerate(sweep.axes):
        for v in axis.extremes:
            values = np.array([a.extremes[0] if j != i else v for j, a in enumerate(sweep.axes)])
            try:
                check(sweep.scenario(values), step_size=False)
            except InputError as err:
                raise ConfigError(f"[axes] {axis.name} = {float(v)!r}: {err}") from None


def _figure(figure: schema.Figure, i: int, axes, names) -> schema.Figure:
    """The figure checked against the sweep's axes and columns, its file named (by default
    sweep_<i>_<metric>.png)."""
    where = f"[[figure]] #{i + 1}"
    axis_names = [a.name for a in axes]
    for key in ("x", "y", "facet"):
        value = getattr(figure, key)
        if value is not None and value not in axis_names:
            raise ConfigError(f"{where}: key {key!r} = {value!r} is not one of the axes {', '.join(axis_names)}")
    allowed = [f"{c}_{m}" for c in metrics.CHANNELS for m in names]
    if figure.metric not in allowed:
        raise ConfigError(f"{where}: key 'metric' = {figure.metric!r} is not a column of this sweep; allowed: {', '.join(allowed)}")
    reader.check_keys(figure.at, axis_names, f"{where} at")
    used = {figure.x, figure.y, figure.facet, *figure.at}
    free = [a.name for a in axes if a.name not in used and a.values is not None and len(a.values) > 1]
    if free:
        raise ConfigError(f"{where}: axis {free[0]!r} is neither x, y nor facet: fix it with at = {{{free[0]} = VALUE}}")
    return msgspec.structs.replace(figure, file=figure.file or f"sweep_{i + 1}_{figure.metric}.png")
