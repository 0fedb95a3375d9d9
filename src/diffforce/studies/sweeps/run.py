"""Running a sweep into a folder: rows stored chunk by chunk (store.RowStore) while they compute,
resumable after the last complete chunk, with a summary in sweep.json. One run owns a folder."""
import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import msgspec
import numpy as np

from diffforce import _io
from diffforce import progress as progress_lib
from diffforce.errors import ConfigError, InputError
from diffforce.studies import budget, records, runs
from diffforce.studies.config import reader
from diffforce.studies.sweeps.definition import Sweep, check_size, sweep_from_config
from diffforce.studies.sweeps.evaluation import Float64Difference, float64_difference, run_chunks
from diffforce.studies.sweeps.store import RowStore

SUMMARY = "sweep.json"


class SweepStart(records.Record, frozen=True):
    """sweep.json while the rows compute: what the sweep is, and where (a resume reads
    config_digest and devices back)."""

    config: dict[str, Any]  # the config as parsed
    config_digest: str  # runs.digest of it, figures left out
    scenario: str
    rows: int  # of the whole sweep
    columns: list[str]  # of sweep.csv and the chunks
    dtype: str
    passes: int  # rollouts per row
    steps: int  # of each rollout
    devices: list[str]  # the rows are sharded over; a resume needs as many
    versions: dict[str, str]  # runs.versions
    complete: bool  # every row is stored


class SweepSummary(SweepStart, frozen=True):
    """sweep.json once the run ends: the start's keys and how the run went."""

    resumed_at_row: int  # the first row this run computed (0: not resumed)
    evaluated_rows: int  # rows computed by this run
    chunk: int  # rows per chunk, all devices together (0: none computed)
    compile_s: float
    wall_s: float  # computing the rows, compile apart
    written_s: float  # computing and writing them, compile apart
    unstable_rows: int  # rows that diverged (stable = 0), over the whole sweep
    invalid_rows: int  # rows whose plant broke a rule of `valid`
    rows_per_s: float | None  # of this run (None: it computed none)
    rollout_steps_per_s: float | None
    # a float32 sweep's metrics against float64 on a few rows (absent for a float64 sweep)
    float64_difference: Float64Difference | msgspec.UnsetType = msgspec.UNSET


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """A sweep run into a folder (`run`): its definition, the folder, and the summary written to
    sweep.json (a `SweepSummary`: rows, evaluated rows, where it resumed, diverged and invalid
    rows, timing, devices)."""

    sweep: Sweep
    folder: Path
    summary: SweepSummary

    def table(self, columns=None) -> dict[str, np.ndarray]:
        """Columns of the rows stored in the folder (all by default), e.g. for figures."""
        wanted = self.sweep.columns if columns is None else [c for c in self.sweep.columns if c in set(columns)]
        return RowStore(self.folder, self.sweep.columns).read(wanted)


def run(cfg: dict | str | Path, out, resume: bool = False, chunk: int | None = None, progress: bool = True,
        allow_large: bool = False, force: bool = False) -> SweepResult:
    """Run (or resume) the sweep of a config (a parsed TOML dict or a .toml path) into out/:
    chunks/*.parquet, sweep.csv and sweep.json. One run at a time owns out/ (a lock). A folder that
    holds a sweep already needs resume, or force (its rows and summary replaced)."""
    if force and resume:
        raise ConfigError("--force and --resume: give one (--resume continues the sweep in --out, --force replaces it)")
    for folder in (Path(out), RowStore(out, []).chunks):  # before any work: a file, a loop of links in the way
        _io.output_folder(folder, "--out", create=False)
    cfg = reader.load(cfg) if isinstance(cfg, str | Path) else cfg
    sweep = sweep_from_config(cfg)
    if chunk is not None:
        if chunk < 1:
            raise ConfigError(f"--chunk={chunk!r} must be a positive number of rows")
        sweep = dataclasses.replace(sweep, chunk=chunk)
    est = check_size(sweep, out, allow_large)
    if progress and jax.process_index() == 0 and 3600 * est["hours"] >= progress_lib.ANNOUNCE_S:
        print(f"sweep {sweep.base.name}: {est['rows']:,} rows × {est['steps']:,} steps × {est['passes']} pass(es), planned "
              f"at about {budget.duration_text(est['hours'])} on this machine ({est['rate']:.3g} steps/s, "
              f"{est['rate_source']}), compiling apart", file=progress_lib.terminal(), flush=True)
    # figures are drawn from the stored rows: changing them on --resume redraws, it recomputes nothing
    folder = runs.RunFolder(out, "sweep", runs.digest({k: v for k, v in cfg.items() if k != "figure"}))
    if jax.process_index() != 0:  # several processes: only process 0 writes
        return _run(sweep, cfg, folder, resume, progress)
    with folder.owned():
        if force:
            folder.replace((RowStore(out, []).chunks.name, RowStore(out, []).csv.name, SUMMARY))
        return _run(sweep, cfg, folder, resume, progress)


def _repair(sweep: Sweep, store: RowStore, progress: bool) -> None:
    """Recompute the rows of every damaged chunk (store.damaged) in place of reading them as data."""
    bad = store.damaged()
    if bad and jax.process_count() > 1:
        raise InputError(f"{bad[0][2]} is damaged: resume in a single process to recompute its rows")
    for lo, hi, path, why in bad:
        print(f"{path} is damaged ({why}): recomputing rows {lo}..{hi - 1}")
        path.unlink()
        run_chunks(sweep, lo, lambda first, columns: store.put(first, columns, csv=False), progress, stop=hi)
    store.wait()


def _run(sweep: Sweep, cfg: dict, folder: runs.RunFolder, resume: bool, progress: bool) -> SweepResult:
    store = RowStore(folder.path, sweep.columns, folder.digest)
    writer = jax.process_index() == 0
    start, unstable_before, invalid_before = 0, 0, 0
    saved = {}
    if store.exists() and resume and (folder / SUMMARY).exists():
        saved = folder.read_json(SUMMARY, ("config_digest", "devices"))
    elif store.exists() and resume and any(store.chunks.glob("rows_*.parquet")):
        raise InputError(f"{folder.path} has sweep rows but no {SUMMARY}, so its config is unknown: choose another --out")
    devices = [str(d) for d in jax.devices()]
    if folder.start(resume, store.exists(), saved.get("config_digest"), folder / SUMMARY):
        if len(saved["devices"]) != len(devices):
            raise InputError(f"{folder.path} was started on {len(saved['devices'])} device(s) ({', '.join(map(str, saved['devices']))}), "
                             f"this process has {len(devices)}: rows computed on another number of devices differ in "
                             "rounding, so resume with the same devices (on CPU: XLA_FLAGS=--xla_force_host_platform_device_count="
                             f"{len(saved['devices'])}) or start again in another --out")
        _repair(sweep, store, progress)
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

    meta = SweepStart(config=cfg, config_digest=folder.digest, scenario=sweep.base.name, rows=sweep.n_rows,
                      columns=list(sweep.columns), dtype=sweep.dtype, passes=int(sweep.passes), steps=int(sweep.base.steps),
                      devices=devices, versions=runs.versions(), complete=start >= sweep.n_rows)
    if writer:
        folder.write_json(SUMMARY, records.builtins(meta))
    t0 = time.perf_counter()
    try:
        timing = run_chunks(sweep, start, store.put if writer else None, progress)
    finally:
        store.close()
    wall = time.perf_counter() - t0  # compute and writing, compile included

    evaluated, seconds = timing["rows"], timing["run_s"]
    started = {f: getattr(meta, f) for f in SweepStart.__struct_fields__} | {"complete": True}
    summary = SweepSummary(
        **started, resumed_at_row=start, evaluated_rows=evaluated, chunk=timing["chunk"],
        compile_s=timing["compile_s"], wall_s=seconds, written_s=wall - timing["compile_s"],
        unstable_rows=unstable_before + timing["unstable_rows"], invalid_rows=invalid_before + timing["invalid_rows"],
        rows_per_s=evaluated / seconds if evaluated else None,
        rollout_steps_per_s=evaluated * sweep.base.steps / seconds if evaluated else None,
        float64_difference=float64_difference(sweep) if sweep.dtype != "float64" else msgspec.UNSET)
    if writer:
        folder.write_json(SUMMARY, records.builtins(summary))
    return SweepResult(sweep, folder.path, summary)
