"""Evaluating a sweep's rows over a device mesh: chunk by chunk, each device mapping its share in
lanes, the next chunk dispatched before the last is fetched."""
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec
from tqdm import tqdm

from diffforce.studies import records
from diffforce.studies.sweeps.definition import Sweep

MESH_AXIS = "rows"


def mesh() -> jax.sharding.Mesh:
    """A one-axis mesh over every device of every process."""
    return jax.make_mesh((jax.device_count(),), (MESH_AXIS,))


def evaluator(sweep: Sweep, device_mesh: jax.sharding.Mesh, rows_per_device: int):
    """jit(values (B, n_axes) -> {column: (B,)}) with the rows split over the mesh's devices.

    Each device maps its share in batches of `sweep.lanes` rows (lax.map; fewer where its share is
    smaller), so the state of the rows advanced together stays in cache. check_vma=False: the controller's Jᵀ comes from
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


def run_chunks(sweep: Sweep, start: int = 0, on_chunk=None, progress: bool = True, device_mesh=None,
               stop: int | None = None) -> dict:
    """Evaluate rows start..stop-1 (by default to the last row) chunk by chunk; call
    on_chunk(first_row, columns) after each.

    Chunk k+1 is dispatched before chunk k is fetched and handed on, so the devices never wait for
    the host. Rows that diverged (stable = 0) keep their parameters and flags, with NaN metrics:
    they never stop the sweep, and rows are independent lanes, so they never touch other rows.
    Returns the rows evaluated, how many diverged, the compile time and the run time [s].
    """
    stop = sweep.n_rows if stop is None else min(stop, sweep.n_rows)
    if start >= stop:
        return {"rows": 0, "unstable_rows": 0, "invalid_rows": 0, "compile_s": 0.0, "run_s": 0.0, "chunk": 0}
    device_mesh = device_mesh or mesh()
    n_dev = device_mesh.size
    chunk = -(-min(sweep.chunk, stop - start) // n_dev) * n_dev  # whole rows per device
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
    for lo in range(start, stop, chunk):
        values = sweep.parameters(lo, min(lo + chunk, stop))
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


class Spread(records.Record, frozen=True):
    """Relative differences of one metric over the rows compared (None: no row to compare)."""

    max: float | None
    median: float | None


class Float64Difference(records.Record, frozen=True):
    """A float32 sweep's metrics against float64 (`float64_difference`)."""

    rows: int  # compared
    relative_difference: dict[str, Spread]  # per metric column


def float64_difference(sweep: Sweep, n: int = 64) -> Float64Difference:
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
        report[k] = Spread(max=float(rel.max()) if rel.size else None, median=float(np.median(rel)) if rel.size else None)
    return Float64Difference(rows=len(rows), relative_difference=report)
