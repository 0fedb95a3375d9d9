"""Parameter studies: vmapped, chunked, resumable sweeps sharded over every JAX device.

A sweep evaluates a grid (the Cartesian product of its axes) or a seeded random sample of
parameter combinations. Each row is one scenario with its axis values; its metrics are reduced
inside the rollout's scan (no per-step storage), so memory grows with the chunk size, not with the
horizon or the number of rows. Chunks are laid out over a one-axis device mesh with `shard_map`:
the same code runs on one CPU, on every GPU of a host, or, after `jax.distributed.initialize()`, on
every device of several hosts. Each finished chunk is written as a Parquet file of its own and
appended to sweep.csv (table.RowStore), in the background while the next chunk computes, so a killed
sweep loses at most the chunks in flight and `--resume` continues after the last complete one.
"""
import dataclasses
import hashlib
import json
import math
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec
from tqdm import tqdm

from . import _io, config as cfglib, metrics, schema, stability as stability_lib
from .config import ConfigError
from .rollouts import combine, rollout
from .table import RowStore
from .scenarios import STABLE_STEP, UNSTABLE_STEP, Scenario, check, parameter_names, step_rate, valid, with_params

# Metrics of each channel written by default, and those that may be asked for as well.
DEFAULT_METRICS = ("settling_time", "error_settling_time", "overshoot", "peak", "final", "steady_state_error", "ise")
METRICS = (*DEFAULT_METRICS, "rise_time", "peak_time", "iae", "itae", "jump_margin", "band_crossings")
MESH_AXIS = "rows"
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
    pinned: dict  # model parameters held fixed while axes move the plant ([set] NAME_model)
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
    stability: bool = False  # an exact stability margin per row (stability.py), beside `stable`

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
        return ["row", *self.names, *metric_columns, "stable", *self.margin_columns, "dt_ok", "valid"]

    def row_margin(self, values) -> dict:
        """The linearisation's verdict on one row (stability.margin), next to the simulation's;
        NaN for an invalid row."""
        scn = self.scenario(values)
        (name,) = self.margin_columns
        return {name: jnp.where(valid(scn), stability_lib.margin(scn)[name], jnp.nan)}

    @property
    def margin_columns(self) -> list[str]:
        if not self.stability:
            return []
        return ["spectral_radius" if self.base.control == "sampled" else "spectral_abscissa"]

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
        """The scenario of one row: axis values (n_axes,) on the base, pinned model values kept."""
        return with_params(self.base, **{n: values[i] for i, n in enumerate(self.names)}, **self.pinned)

    def row_metrics(self, values) -> dict:
        """Metrics of one row; pure and jittable. Unused metrics cost nothing: the scan drops them."""
        scn = self.scenario(values)
        if self.dtype != "float64":
            scn = scn.astype(jnp.dtype(self.dtype))
        channels = tuple(metrics.CHANNELS)

        def reducer(targets):
            return combine(**{c: metrics.step_metrics(c, metrics.spec(targets[c], self.threshold, self.tolerance, scn.q0))
                              for c in channels})

        if self.target == "reference":
            end = scn.dt * scn.steps
            result = rollout(scn, reducer({"position": scn.reference.position(end), "force": scn.reference.force(end)}))
        else:
            result = rollout(scn, reducer(rollout(scn, combine(**{c: metrics.final_value(c) for c in channels}))))
        # Rows are checked one by one (the axes' combinations included): an invalid row, or one
        # whose step the integrator cannot take stably, gets NaN metrics and valid = 0.
        rate = step_rate(scn)
        ok = valid(scn) & (rate <= UNSTABLE_STEP[scn.integrator])
        out = {f"{c}_{m}": jnp.where(ok, result[c][m], jnp.nan) for c in channels for m in self.metrics}
        out["stable"] = result["force"]["stable"]
        out["dt_ok"] = rate <= STABLE_STEP[scn.integrator]
        out["valid"] = ok
        return out

@partial(jax.jit, static_argnums=2)  # compiled once per chunk shape, not re-traced every chunk
def _uniform_rows(seed, rows, n_axes):
    """U[0, 1) samples (len(rows), n_axes) from counter-based keys fold_in(key(seed), row)."""
    key = jax.random.key(seed)
    return jax.vmap(lambda r: jax.random.uniform(jax.random.fold_in(key, r), (n_axes,)))(rows)


# ---------------------------------------------------------------------------------------------
# Config

def _axis(name: str, spec, random: bool) -> Axis:
    where = f"[axes] {name}"
    if isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in ("uniform", "loguniform"):
        (how, args), = spec.items()
        if not random:
            raise ConfigError(f"{where}: {how} ranges need random sampling ([sample] n = ...); a grid needs a list, linear or log")
        if not (isinstance(args, list) and len(args) == 2 and all(isinstance(v, int | float) for v in args) and args[0] < args[1]):
            raise ConfigError(f"{where}: {how} = {args!r} must be [lo, hi] with lo < hi")
        if how == "loguniform" and args[0] <= 0:
            raise ConfigError(f"{where}: loguniform = {args!r} needs lo > 0")
        return Axis(name, low=float(args[0]), high=float(args[1]), log=how == "loguniform")
    return Axis(name, values=cfglib.values_of(spec, where))


def sweep_from_config(cfg: dict) -> Sweep:
    """A Sweep from a parsed TOML config; ConfigError names a bad key, its value and the rule."""
    c = schema.decode(cfg, schema.SweepConfig)
    base = cfglib.base_scenario(c)
    try:
        check(base)
    except ValueError as err:
        raise ConfigError(f"config: the base scenario is invalid: {err}") from None
    pinned = {k: v for k, v in c.set.items() if k.endswith("_model")}
    samples, seed = (c.sample.n, c.sample.seed) if c.sample is not None else (None, 0)

    cfglib.check_keys(c.axes, parameter_names(base), "[axes]")
    axes = tuple(_axis(name, spec, samples is not None) for name, spec in c.axes.items())
    overlap = [a.name for a in axes if a.name in c.set]
    if overlap:
        raise ConfigError(f"[axes]: {overlap[0]!r} is also fixed in [set]")

    names = tuple(c.metrics.names if c.metrics.names is not None else DEFAULT_METRICS)
    for n in names:
        if n not in METRICS:
            raise ConfigError(f"[metrics]: {n!r} in key 'names' is not one of {', '.join(METRICS)}")
    figures = tuple(_figure_spec(schema.as_dict(f), i, axes, names) for i, f in enumerate(c.figure))
    sweep = Sweep(base, axes, pinned, samples, seed, names, c.metrics.target, c.metrics.threshold, c.metrics.tolerance,
                  c.chunk, figures, dtype=c.dtype, lanes=c.lanes, stability=c.metrics.stability)
    _validate_axes(sweep)
    return sweep


# Sizes refused unless the user raises the limit (--allow-large): work that would not fit.
LIMITS = {"rows": 10**9, "hours": 24.0}
CSV_BYTES_PER_CELL = 20  # shortest round-trip floats, measured on sweep.csv files
PLANNING_RATE = 1e8  # rows × steps per second on one 2-core CPU (benchmarks/bench_sweep.py)


def estimate(sweep: Sweep) -> dict:
    """Rows, bytes on disk (Parquet chunks plus sweep.csv) and expected run time on a 2-core CPU."""
    rows, cells = sweep.n_rows, sweep.n_rows * len(sweep.columns)
    return {"rows": rows, "bytes": cells * (8 + CSV_BYTES_PER_CELL),
            "hours": rows * sweep.base.steps * sweep.passes / 2 / PLANNING_RATE / 3600}


def check_size(sweep: Sweep, out, allow_large: bool = False) -> dict:
    """Refuse a sweep that would not fit on the disk, or beyond LIMITS unless allow_large."""
    import shutil
    est = estimate(sweep)
    where = Path(out).resolve()
    while not where.exists():
        where = where.parent
    free = shutil.disk_usage(where).free
    said = f"{est['rows']:,} rows, about {est['bytes'] / 1e9:.3g} GB on disk and {est['hours']:.3g} h on a 2-core CPU"
    if est["bytes"] > free:
        raise ConfigError(f"the sweep needs {said}, but {where} has {free / 1e9:.3g} GB free")
    if not allow_large and (est["rows"] > LIMITS["rows"] or est["hours"] > LIMITS["hours"]):
        raise ConfigError(f"the sweep needs {said}: beyond {LIMITS['rows']:,} rows or {LIMITS['hours']:g} h; "
                          "sample fewer rows, or pass --allow-large")
    return est


def _validate_axes(sweep: Sweep) -> None:
    """Check every axis value on the base scenario (SPEC §9), so a bad value fails before the run.

    The step-size rule depends on combinations (k_e with k_p, say): it is not raised here but
    reported per row as `dt_ok`, beside `stable`, which says whether the rollout stayed finite.
    """
    for i, axis in enumerate(sweep.axes):
        for v in axis.extremes:
            values = np.array([a.extremes[0] if j != i else v for j, a in enumerate(sweep.axes)])
            try:
                check(sweep.scenario(values), step_size=False)
            except ValueError as err:
                raise ConfigError(f"[axes] {axis.name} = {float(v)!r}: {err}") from None


def _figure_spec(spec: dict, i: int, axes, names) -> dict:
    where = f"[[figure]] #{i + 1}"
    axis_names = [a.name for a in axes]
    for key in ("x", "y", "facet"):
        if key in spec and spec[key] not in axis_names:
            raise ConfigError(f"{where}: key {key!r} = {spec[key]!r} is not one of the axes {', '.join(axis_names)}")
    allowed = [f"{c}_{m}" for c in metrics.CHANNELS for m in names]
    if spec["metric"] not in allowed:
        raise ConfigError(f"{where}: key 'metric' = {spec['metric']!r} is not a column of this sweep; allowed: {', '.join(allowed)}")
    cfglib.check_keys(spec["at"], axis_names, f"{where} at")
    used = {spec["x"], spec["y"], spec.get("facet"), *spec["at"]}
    free = [a.name for a in axes if a.name not in used and a.values is not None and len(a.values) > 1]
    if free:
        raise ConfigError(f"{where}: axis {free[0]!r} is neither x, y nor facet: fix it with at = {{{free[0]} = VALUE}}")
    return {"file": f"sweep_{i + 1}_{spec['metric']}.png", **spec}


def config_digest(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------
# Evaluation over a device mesh

def mesh() -> jax.sharding.Mesh:
    """A one-axis mesh over every device of every process."""
    return jax.make_mesh((jax.device_count(),), (MESH_AXIS,))


def evaluator(sweep: Sweep, device_mesh: jax.sharding.Mesh, rows_per_device: int):
    """jit(values (B, n_axes) -> {column: (B,)}) with the rows split over the mesh's devices.

    Each device maps its share in batches of `sweep.lanes_for(...)` rows (lax.map), so the state of
    the rows advanced together stays in cache. check_vma=False: the controller's Jᵀ comes from
    jax.vjp of h, whose cotangent type check does not yet see through the per-device (varying)
    batch; the computation has no collectives.
    """
    rows = PartitionSpec(MESH_AXIS)
    share = lambda values: jax.lax.map(sweep.row_metrics, values, batch_size=min(sweep.lanes, rows_per_device))
    body = jax.shard_map(share, mesh=device_mesh, in_specs=rows, out_specs=rows, check_vma=False)
    return jax.jit(body)


def _on_mesh(values: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A global array from host values that every process holds alike (each places its own shards)."""
    return jax.make_array_from_callback(values.shape, sharding, lambda index: values[index])


def _to_host(tree) -> dict[str, np.ndarray]:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        tree = multihost_utils.process_allgather(tree, tiled=True)
    return {k: np.asarray(v) for k, v in tree.items()}


def run_chunks(sweep: Sweep, start: int = 0, on_chunk=None, progress: bool = True, device_mesh=None) -> dict:
    """Evaluate rows start..n_rows-1 chunk by chunk; call on_chunk(first_row, columns) after each.

    Chunk k+1 is dispatched before chunk k is fetched and handed on, so the devices never wait for
    the host. Rows that diverged (stable = 0) keep their parameters and flags, with NaN metrics:
    they never stop the sweep, and rows are independent lanes, so they never touch other rows.
    Returns the rows evaluated, how many diverged, the compile time and the run time [s].
    """
    if start >= sweep.n_rows:
        return {"rows": 0, "unstable_rows": 0, "invalid_rows": 0, "compile_s": 0.0, "run_s": 0.0, "chunk": 0}
    device_mesh = device_mesh or mesh()
    n_dev = device_mesh.size
    chunk = -(-min(sweep.chunk, sweep.n_rows - start) // n_dev) * n_dev  # whole rows per device
    sharding = NamedSharding(device_mesh, PartitionSpec(MESH_AXIS))
    t0 = time.perf_counter()
    shape = jax.ShapeDtypeStruct((chunk, len(sweep.axes)), jnp.result_type(float), sharding=sharding)
    evaluate = evaluator(sweep, device_mesh, chunk // n_dev).lower(shape).compile()  # one shape, one compile
    # Stability margins are computed apart, on one device: LAPACK's eigensolver inside shard_map
    # over several CPU devices deadlocked (JAX 0.10.2).
    margins = jax.jit(jax.vmap(sweep.row_margin)) if sweep.stability else None
    compile_s = time.perf_counter() - t0
    bar = tqdm(total=sweep.n_rows, initial=start, unit="row", unit_scale=True, dynamic_ncols=True,
               disable=not progress or jax.process_index() != 0, desc=f"sweep {sweep.base.name}")
    t0, done, unstable, invalid = time.perf_counter(), 0, 0, [0]

    def hand_on(lo, values, result):
        nonlocal done, unstable
        hi = lo + len(values)
        out = {k: v[: hi - lo] for k, v in _to_host(result).items()}
        if margins is not None:
            out.update({k: np.asarray(v) for k, v in margins(values).items()})
        stable = out["stable"].astype(bool)
        columns = {"row": np.arange(lo, hi), **{n: values[:, i] for i, n in enumerate(sweep.names)}}
        for k in sweep.columns[1 + len(sweep.names):]:
            v = out[k]
            if v.dtype == bool:
                columns[k] = v.astype(np.int64)
            else:  # a diverged row's metrics are NaN; its linear margin still says why it diverged
                columns[k] = v.astype(np.float64) if k in sweep.margin_columns else np.where(stable, v.astype(np.float64), np.nan)
        if on_chunk is not None:
            on_chunk(lo, columns)
        done, unstable = done + hi - lo, unstable + int(np.sum(~stable))
        invalid[0] += int(np.sum(~out["valid"].astype(bool)))
        rate = done * sweep.base.steps / (time.perf_counter() - t0)
        bar.set_postfix_str(f"{rate:.3g} rollout-steps/s", refresh=False)
        bar.update(hi - lo)

    in_flight = None
    for lo in range(start, sweep.n_rows, chunk):
        values = sweep.parameters(lo, min(lo + chunk, sweep.n_rows))
        padded = np.concatenate([values, np.repeat(values[-1:], chunk - len(values), axis=0)])
        result = evaluate(_on_mesh(padded, sharding))  # asynchronous
        if in_flight is not None:
            hand_on(*in_flight)
        in_flight = (lo, values, result)
    hand_on(*in_flight)
    bar.close()
    return {"rows": done, "unstable_rows": unstable, "invalid_rows": invalid[0], "compile_s": compile_s,
            "run_s": time.perf_counter() - t0,
            "chunk": chunk}


def float64_difference(sweep: Sweep, n: int = 64) -> dict:
    """Largest and median relative difference of a float32 sweep's metrics to float64, over n rows
    spread evenly through the sweep (rows whose float64 value is 0 or not finite are left out)."""
    rows = np.unique(np.linspace(0, sweep.n_rows - 1, min(n, sweep.n_rows)).astype(np.int64))
    values = sweep.parameters_of(rows)
    both = [jax.jit(jax.vmap(dataclasses.replace(sweep, dtype=d).row_metrics))(values) for d in ("float32", "float64")]
    report = {}
    for k in both[1]:
        if k in ("stable", "dt_ok"):
            continue
        lo, hi = (np.asarray(b[k], np.float64) for b in both)
        ok = np.isfinite(hi) & np.isfinite(lo) & (hi != 0)
        rel = np.abs(lo[ok] - hi[ok]) / np.abs(hi[ok])
        report[k] = {"max": float(rel.max()) if rel.size else None, "median": float(np.median(rel)) if rel.size else None}
    return {"rows": len(rows), "relative_difference": report}


# ---------------------------------------------------------------------------------------------
# The command

def run(cfg: dict, out, resume: bool = False, chunk: int | None = None, progress: bool = True, figures=None,
        allow_large: bool = False) -> dict:
    """Run (or resume) the sweep of a config into out/: chunks/*.parquet, sweep.csv, sweep.json and
    its figures (into the folder `figures` when given). One run at a time owns out/ (a lock)."""
    sweep = sweep_from_config(cfg)
    check_size(sweep, out, allow_large)
    if jax.process_index() != 0:  # several processes: only process 0 writes
        return _run(sweep, cfg, out, resume, chunk, progress, figures)
    with _io.owned(out):
        return _run(sweep, cfg, out, resume, chunk, progress, figures)


def _run(sweep: Sweep, cfg: dict, out, resume, chunk, progress, figures) -> dict:
    if chunk is not None:
        if chunk < 1:
            raise ConfigError(f"--chunk={chunk!r} must be a positive number of rows")
        sweep = dataclasses.replace(sweep, chunk=chunk)
    out = Path(out)
    meta_path = out / "sweep.json"
    store = RowStore(out, sweep.columns)
    digest = config_digest(cfg)
    writer = jax.process_index() == 0
    start, unstable_before, invalid_before = 0, 0, 0
    if store.exists():
        if not resume:
            raise ValueError(f"{store.csv} exists: pass --resume to continue that sweep, or choose another --out")
        if not meta_path.exists():
            raise ValueError(f"{out} has sweep rows but no sweep.json, so its config is unknown: choose another --out")
        found = json.loads(meta_path.read_text()).get("config_digest")
        if found != digest:
            raise ValueError(f"{store.csv} was written by another config (digest {found!r}, this one {digest!r}): "
                             "choose another --out")
        start = store.complete_rows()
        flags = store.read(["stable", "valid"])
        unstable_before, invalid_before = int(np.sum(flags["stable"] == 0)), int(np.sum(flags["valid"] == 0))
        if writer:
            store.rebuild_csv()
    elif writer:
        store.create()
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        start = int(multihost_utils.broadcast_one_to_all(np.int64(start)))

    meta = {"config": cfg, "config_digest": digest, "scenario": sweep.base.name, "rows": sweep.n_rows,
            "columns": sweep.columns, "dtype": sweep.dtype, "passes": sweep.passes, "steps": sweep.base.steps,
            "devices": [str(d) for d in jax.devices()], "versions": {"jax": jax.__version__, "numpy": np.__version__}}
    if writer:
        _io.write_json(meta_path, {**meta, "complete": start >= sweep.n_rows})
    t0 = time.perf_counter()
    try:
        timing = run_chunks(sweep, start, store.put if writer else None, progress)
    finally:
        store.close()
    wall = time.perf_counter() - t0  # compute and writing, compile included

    evaluated, seconds = timing["rows"], timing["run_s"]
    summary = {**meta, "complete": True, "resumed_at_row": start, "evaluated_rows": evaluated, "chunk": timing["chunk"],
               "compile_s": timing["compile_s"], "wall_s": seconds, "written_s": wall - timing["compile_s"],
               "unstable_rows": unstable_before + timing["unstable_rows"],
               "invalid_rows": invalid_before + timing["invalid_rows"],
               "rows_per_s": evaluated / seconds if evaluated else None,
               "rollout_steps_per_s": evaluated * sweep.base.steps / seconds if evaluated else None}
    if sweep.dtype != "float64":
        summary["float64_difference"] = float64_difference(sweep)
    if writer:
        fig_dir = Path(figures) if figures is not None else out
        summary["figures"] = [str(fig_dir / f["file"]) for f in sweep.figures]
        if sweep.figures:
            from . import plots
            fig_dir.mkdir(parents=True, exist_ok=True)
            needed = {"row", "stable", "dt_ok", *sweep.margin_columns} | {f[k] for f in sweep.figures for k in ("x", "y", "metric", "facet") if k in f}
            table = store.read([c for c in sweep.columns if c in needed | {a for f in sweep.figures for a in f["at"]}])
            for fig in sweep.figures:
                plots.plot_sweep(table, sweep, fig, fig_dir / fig["file"])
        _io.write_json(meta_path, summary)
    return summary
