"""Sweeps hardened: chunks that hold other rows or another sweep's are recomputed on resume; the size
check plans a robot's rate; output paths through a loop of symbolic links are one-line errors."""
import json
import shutil
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from paths import ROOT

import diffforce as df
from diffforce import _io, cli
from diffforce.errors import ConfigError, InputError
from diffforce.studies.sweeps import definition, evaluation, store
from diffforce.studies.sweeps import run as sweep_run

SWEEP = textwrap.dedent("""
    scenario = "stiffness_slanted"
    duration = 0.3
    chunk = 2
    [axes]
    kp = [5.0, 10.0, 20.0]
    kv = [5.0, 10.0]
""")
RESULTS = ROOT / "benchmarks" / "results"


def config(kv=(5.0, 10.0)) -> dict:
    cfg = tomllib.loads(SWEEP)
    cfg["axes"]["kv"] = list(kv)
    return cfg


@pytest.fixture(scope="module")
def fresh(tmp_path_factory) -> Path:
    """A fresh, uninterrupted run: the rows a repaired folder must end up with."""
    out = tmp_path_factory.mktemp("fresh")
    sweep_run.run(config(), out, progress=False)
    return out


def chunk_files(folder: Path) -> list[Path]:
    return sorted((folder / "chunks").glob("rows_*.parquet"))


def copy_over(target: Path, source: Path) -> None:
    shutil.copyfile(source, target)


def other_sweeps_chunk(target: Path, tmp_path: Path) -> None:
    other = tmp_path / "other"  # another config, the same columns and row ranges
    sweep_run.run(config(kv=(6.0, 11.0)), other, progress=False)
    shutil.copyfile(chunk_files(other)[1], target)


def rows_rewritten(target: Path, tmp_path: Path) -> None:
    table = pq.read_table(target)
    meta = table.schema.metadata
    i = table.column_names.index("row")
    table = table.set_column(i, "row", pa.array(table.column("row").to_numpy() - 2))  # rows 0, 1 in the file of rows 2, 3
    sums = store.checksum(table, meta[store.ROWS], meta[store.SWEEP])  # consistent with what it now holds
    pq.write_table(table.replace_schema_metadata({**meta, store.CHECKSUM: sums}), target)


@pytest.mark.slow
@pytest.mark.parametrize("fault,why", [
    (lambda target, tmp_path: copy_over(target, chunk_files(tmp_path / "s")[0]), "records rows '0,2'"),
    (other_sweeps_chunk, "written by another sweep"),
    (rows_rewritten, "row column is not 2..3"),
])
def test_a_chunk_of_other_rows_or_another_sweep_is_recomputed_on_resume(tmp_path, fresh, capsys, fault, why):
    out = tmp_path / "s"
    sweep_run.run(config(), out, progress=False)
    target = chunk_files(out)[1]  # rows 2, 3
    fault(target, tmp_path)
    assert pq.read_table(target).num_rows == 2  # the same size: readable, and passes its own checksum
    columns = definition.sweep_from_config(config()).columns
    digest = json.loads((out / "sweep.json").read_text())["config_digest"]
    bad = store.RowStore(out, columns, digest).damaged()
    assert [(lo, hi, path) for lo, hi, path, _ in bad] == [(2, 4, target)] and why in bad[0][3]

    summary = sweep_run.run(config(), out, resume=True, progress=False).summary
    assert why in capsys.readouterr().out and summary["complete"]
    rows = _io.read_csv(out / "sweep.csv")
    np.testing.assert_array_equal(rows["row"], np.arange(6))  # 0..n-1, each once
    assert (out / "sweep.csv").read_bytes() == (fresh / "sweep.csv").read_bytes()
    assert not store.RowStore(out, columns, digest).damaged()


def spatial_rate(dof: int) -> float:
    """Rollout steps/s of a dof-joint arm on 2 CPU devices, scaled from the Panda's measured rate."""
    batched = json.loads((RESULTS / "spatial.json").read_text())["batched"]
    panda = next(v for k, v in batched.items() if "2 CPU devices" in k)["batched_steps_per_s"]
    return panda * 7 / dof


def planar_rate() -> float:
    """One pass's rollout steps/s of the planar sweep on 2 CPU devices (two passes measured)."""
    runs = json.loads((RESULTS / "sweep.json").read_text())["throughput"]
    measured = runs["JAX sweep, 2 CPU devices (one per core)"]
    return measured["rollout_steps_per_s"] * measured["passes"]


@pytest.mark.slow  # loading the Panda
def test_a_robot_sweep_is_planned_at_its_own_rate_and_refused_at_a_day_scale(tmp_path):
    df.configure()
    rows, duration = 200_000, 150.0  # 3e10 steps: a day of a 7-joint arm, minutes of a planar one
    robot = definition.Sweep(df.scenario("panda_press_table", duration=duration),
                             (definition.Axis("k_n", low=50.0, high=5000.0, log=True),), samples=rows)
    steps = robot.base.steps * robot.base.substeps
    expected_h = rows * steps * robot.passes / spatial_rate(7) / 3600
    assert expected_h > 48
    with pytest.raises(ConfigError) as refused:
        definition.check_size(robot, tmp_path / "robot")
    message = str(refused.value)
    assert len(message.splitlines()) == 1 and "--allow-large" in message
    assert f"{rows:,} rows" in message and f"{steps:,} steps" in message and "7-joint spatial arm" in message
    days = float(message.split(" days on a 2-core CPU")[0].rsplit(" ", 1)[1])
    assert 1 / 1.5 < days * 24 / expected_h < 1.5
    assert definition.check_size(robot, tmp_path / "robot", allow_large=True)["hours"] > 48

    planar = definition.Sweep(df.scenario("stiffness_slanted", duration=duration),
                              (definition.Axis("kp", low=2.0, high=50.0, log=True),), samples=rows)
    est = definition.check_size(planar, tmp_path / "planar")  # the same rows and steps: within the day
    expected_s = rows * planar.base.steps * planar.base.substeps * planar.passes / planar_rate()
    assert 1 / 1.5 < est["hours"] * 3600 / expected_s < 1.5 and est["hours"] < 24


def test_a_chunk_beyond_the_machines_memory_is_refused(tmp_path, monkeypatch):
    df.configure()
    rows = 2_000_000
    sweep = definition.Sweep(df.scenario("stiffness_slanted", duration=0.01),
                             (definition.Axis("kp", low=2.0, high=50.0),), samples=rows, chunk=rows)
    monkeypatch.setattr(definition.budget, "machine_memory", lambda: 2**29)
    chunk_bytes = rows * len(sweep.columns) * 8  # its columns alone, held once
    assert chunk_bytes > 0.5 * 2**29
    with pytest.raises(ConfigError, match=r"--chunk, or --allow-large"):
        definition.check_size(sweep, tmp_path)
    small = definition.check_size(definition.Sweep(sweep.base, sweep.axes, samples=rows, chunk=4096), tmp_path)
    assert small["memory"] < 0.5 * 2**29


@pytest.fixture
def loop(tmp_path, monkeypatch) -> Path:
    """tmp_path/a -> b -> a, and a sweep config; no sweep may get as far as compiling."""
    (tmp_path / "a").symlink_to("b")
    (tmp_path / "b").symlink_to("a")
    (tmp_path / "ok.toml").write_text(SWEEP)
    monkeypatch.chdir(tmp_path)

    def no_work(*args, **kwargs):
        raise AssertionError("the sweep got as far as computing")
    monkeypatch.setattr(sweep_run, "sweep_from_config", no_work)
    monkeypatch.setattr(sweep_run, "run_chunks", no_work)
    monkeypatch.setattr(evaluation, "evaluator", no_work)
    return tmp_path


@pytest.mark.parametrize("argv,named", [
    (["--out", "a/s"], "--out='a/s': 'a' is a symbolic link to nothing"),
    (["--out", "a"], "--out='a': 'a' is a symbolic link to nothing"),
    (["--out", "s", "--figures", "a/f"], "--figures='a/f': 'a' is a symbolic link to nothing"),
    (["--out", "s", "--figures", "b"], "--figures='b': 'b' is a symbolic link to nothing"),
])
def test_sweep_outputs_through_a_symlink_loop_are_one_line_errors_before_any_work(loop, capsys, argv, named):
    assert cli.main(["sweep", "ok.toml", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert named in err and len(err.splitlines()) == 1
    assert not (loop / "s").exists()


def test_the_python_api_checks_out_before_any_work(loop):
    with pytest.raises(InputError, match=r"--out='.*a/s': '.*a' is a symbolic link to nothing"):
        sweep_run.run(config(), loop / "a" / "s", progress=False)
    (loop / "s").mkdir()
    (loop / "s" / "chunks").symlink_to("c")
    (loop / "s" / "c").symlink_to("chunks")
    with pytest.raises(InputError, match=r"--out='.*s/chunks': '.*s/chunks' is a symbolic link to nothing"):
        sweep_run.run(config(), loop / "s", progress=False)
