"""Running a sweep into a folder: rows stored chunk by chunk (table.RowStore) while they compute,
resumable after the last complete chunk, with a summary in sweep.json. One run owns a folder."""
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from diffforce import _io
from diffforce.studies import config as cfglib
from diffforce.studies.config import ConfigError
from diffforce.studies.evaluation import float64_difference, run_chunks
from diffforce.studies.sweep import Sweep, check_size, sweep_from_config
from diffforce.studies.table import RowStore


def run(cfg: dict | str | Path, out, resume: bool = False, chunk: int | None = None, progress: bool = True,
        allow_large: bool = False) -> dict:
    """Run (or resume) the sweep of a config (a parsed TOML dict or a .toml path) into out/:
    chunks/*.parquet, sweep.csv and sweep.json; returns the summary written to sweep.json.
    One run at a time owns out/ (a lock); `table(out, columns)` reads the rows back."""
    cfg = cfglib.load(cfg) if isinstance(cfg, str | Path) else cfg
    sweep = sweep_from_config(cfg)
    check_size(sweep, out, allow_large)
    if jax.process_index() != 0:  # several processes: only process 0 writes
        return _run(sweep, cfg, out, resume, chunk, progress)
    with _io.owned(out):
        return _run(sweep, cfg, out, resume, chunk, progress)


def table(sweep: Sweep, out, columns) -> dict[str, np.ndarray]:
    """Columns of the rows stored in out/ (e.g. for figures)."""
    return RowStore(Path(out), sweep.columns).read([c for c in sweep.columns if c in set(columns)])


def _run(sweep: Sweep, cfg: dict, out, resume, chunk, progress) -> dict:
    if chunk is not None:
        if chunk < 1:
            raise ConfigError(f"--chunk={chunk!r} must be a positive number of rows")
        sweep = dataclasses.replace(sweep, chunk=chunk)
    out = Path(out)
    meta_path = out / "sweep.json"
    store = RowStore(out, sweep.columns)
    digest = cfglib.digest(cfg)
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
            "devices": [str(d) for d in jax.devices()], "versions": cfglib.versions()}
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
        _io.write_json(meta_path, summary)
    return summary
