"""Sweeps: config, row layout, closed-form rows, sharding, resume, divergent rows."""
import itertools
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from paths import ROOT
from sweep_configs import SHORT, parsed, short_sweep

from diffforce import _io, plots
from diffforce.analysis import metrics
from diffforce.errors import ConfigError, InputError
from diffforce.simulation import spatial_system
from diffforce.simulation.system import system_of
from diffforce.studies.config import reader as config
from diffforce.studies.sweeps import definition as sweep
from diffforce.studies.sweeps import evaluation
from diffforce.studies.sweeps import run as sweep_run


def evaluate_all(s) -> dict[str, np.ndarray]:
    """All rows of a sweep, chunk by chunk, without files."""
    chunks = []
    evaluation.run_chunks(s, on_chunk=lambda lo, columns: chunks.append(columns), progress=False)
    return {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}


def test_grid_rows_run_through_the_product_last_axis_fastest():
    s = sweep.sweep_from_config(short_sweep())
    expected = np.array(list(itertools.product([300.0, 3000.0], np.geomspace(2, 50, 3), [15.0, 40.0])))
    assert s.n_rows == 12
    np.testing.assert_array_equal(s.parameters(0, 12), expected)
    np.testing.assert_array_equal(s.parameters(5, 9), expected[5:9])


def test_random_rows_are_seeded_in_range_and_independent_of_chunking():
    cfg = parsed("""
        scenario = "stiffness_slanted"
        [axes]
        kp = { loguniform = [1.0, 100.0] }
        kv = { uniform = [5.0, 6.0] }
        k_e = [300.0, 1000.0]
        [sample]
        n = 1000
        seed = 7
    """)
    s = sweep.sweep_from_config(cfg)
    rows = s.parameters(0, 1000)
    np.testing.assert_array_equal(np.concatenate([s.parameters(0, 333), s.parameters(333, 1000)]), rows)
    np.testing.assert_array_equal(sweep.sweep_from_config(cfg).parameters(0, 1000), rows)
    assert rows[:, 0].min() >= 1 and rows[:, 0].max() <= 100 and rows[:, 1].min() >= 5 and rows[:, 1].max() <= 6
    assert set(rows[:, 2]) == {300.0, 1000.0}
    # log-uniform: about half the samples below the geometric midpoint 10
    assert 0.4 < np.mean(rows[:, 0] < 10) < 0.6
    other = sweep.sweep_from_config(cfg | {"sample": {"n": 1000, "seed": 8}}).parameters(0, 1000)
    assert not np.array_equal(other, rows)


@pytest.mark.parametrize("change, message", [
    ({"axes": {"kq": [1.0]}}, "unknown key 'kq'"),
    ({"axes": {"kp": [-1.0, 2.0]}}, "kp = -1.0"),
    ({"axes": {"k_e": [0.0]}}, "k_e = 0.0"),
    ({"axes": {"kp": {"uniform": [1.0, 2.0]}}}, "need random sampling"),
    ({"axes": {}}, r"key axes = \{\}: Expected `object` of length >= 1"),
    ({"metrics": {"names": ["settling"]}}, "'settling' in key 'names'"),
    ({"metrics": {"target": "middle"}}, "key metrics.target = 'middle': Invalid enum value 'middle'"),
    ({"chunk": 0}, "key chunk = 0: Expected `int` >= 1"),
    ({"metrics": {"threshold": "x"}}, "key metrics.threshold = 'x': Expected `float`, got `str`"),
    ({"figure": [{"x": "kp", "y": "kv"}]}, r"\[figure\[0\]\]: Object missing required field `metric`"),
    ({"sample": {"n": 10, "colour": 1}}, r"\[sample\]: Object contains unknown field `colour`"),
    ({"figure": [{"x": "kp", "y": "m1", "metric": "force_peak"}]}, "key 'y' = 'm1'"),
    ({"figure": [{"x": "kp", "y": "kv", "metric": "force_peak"}]}, "axis 'k_e' is neither"),
    ({"figure": [{"x": "kp", "y": "kv", "metric": "force_rise_time", "facet": "k_e"}]}, "not a column"),
    ({"set": {"kp": 3.0}}, "'kp' is also fixed"),
])
def test_bad_configs_name_the_key_and_value(change, message):
    with pytest.raises(ConfigError, match=message):
        sweep.sweep_from_config(short_sweep() | change)


@pytest.mark.slow
def test_final_force_matches_the_closed_form_steady_state():
    # Stiffness control on the plane settles at f = k_e k_p (u_d - u_e) / (k_p + k_e) = k_e f_d / (k_p + k_e).
    s = sweep.sweep_from_config(short_sweep(duration=10.0, chunk=16) | {"axes": {"k_e": [300.0, 3000.0],
                                                                               "kp": [20.0, 60.0, 180.0], "kv": [15.0]}})
    rows = evaluate_all(s)
    expected = rows["k_e"] * 2.0 / (rows["kp"] + rows["k_e"])
    np.testing.assert_allclose(rows["force_final"], expected, rtol=2e-4)
    np.testing.assert_allclose(rows["position_final"], 3.0, atol=1e-3)
    assert np.all(rows["stable"] == 1) and np.all(rows["dt_ok"] == 1)


@pytest.mark.slow
def test_rows_equal_the_single_rollout_metrics():
    s = sweep.sweep_from_config(short_sweep())
    rows = evaluate_all(s)
    for i in (0, 7, 11):
        scn = s.scenario(s.parameters(i, i + 1)[0])
        for channel in metrics.CHANNELS:
            m = metrics.response_metrics(scn, channel)  # y_final from its own first rollout
            for name in s.metrics:
                np.testing.assert_allclose(rows[f"{channel}_{name}"][i], float(m[name]), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_diverging_rows_are_flagged_and_leave_the_others_alone():
    # kv = 4000 N s/m with dt = 1 ms puts the damping mode far outside RK4's stability region.
    good = short_sweep() | {"axes": {"k_e": [1000.0], "kp": [10.0, 20.0], "kv": [15.0]}}
    mixed = short_sweep() | {"axes": {"k_e": [1000.0], "kp": [10.0, 20.0], "kv": [15.0, 4000.0]}}
    got = {name: evaluate_all(sweep.sweep_from_config(cfg)) for name, cfg in (("good", good), ("mixed", mixed))}
    bad = got["mixed"]["kv"] == 4000.0
    assert np.all(got["mixed"]["stable"][bad] == 0) and np.all(got["mixed"]["dt_ok"][bad] == 0)
    assert np.all(np.isnan(got["mixed"]["force_settling_time"][bad]))
    for k in got["good"]:
        if k != "row":  # equal to rounding: a batch of another size is vectorised differently
            np.testing.assert_allclose(got["mixed"][k][~bad], got["good"][k], rtol=1e-10, atol=1e-12, err_msg=k)


def _run_cli(args, devices: int, tmp_path):
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "JAX_PLATFORMS": "cpu"}
    return subprocess.run([sys.executable, "-m", "diffforce.cli", "sweep", *args], env=env, capture_output=True,
                          text=True, cwd=tmp_path, timeout=300)


@pytest.mark.slow
def test_two_devices_give_the_same_rows_as_one(tmp_path):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SHORT.format(duration=0.5, chunk=6) + '[[figure]]\nx = "kp"\ny = "kv"\nmetric = "force_peak"\nfacet = "k_e"\n')
    for devices in (1, 2):
        run = _run_cli([str(cfg), "--out", f"out{devices}"], devices, tmp_path)
        assert run.returncode == 0, run.stderr
        assert f"on {devices} device(s)" in run.stdout
    one, two = (_io.read_csv(tmp_path / f"out{d}" / "sweep.csv") for d in (1, 2))
    assert len(one["row"]) == 12
    for k in one:
        np.testing.assert_array_equal(one[k], two[k], err_msg=k)
    # The command's process uses multi-output fusion and maps rows in lanes; here: a plain vmap.
    s = sweep.sweep_from_config(parsed(cfg.read_text()))
    plain = jax.jit(jax.vmap(s.row_metrics))(s.parameters(0, 12))
    for k, v in plain.items():
        np.testing.assert_allclose(one[k], np.where(one["stable"] == 1, v, np.nan), rtol=1e-10, atol=1e-10, err_msg=k)
    assert (tmp_path / "out2" / "sweep_1_force_peak.png").stat().st_size > 10_000


MULTIPROCESS = """
import sys, jax
jax.config.update("jax_cpu_collectives_implementation", "gloo")
jax.distributed.initialize(sys.argv[1], num_processes=2, process_id=int(sys.argv[2]))
from diffforce.cli import main
sys.exit(main(["sweep", sys.argv[3], "--out", sys.argv[4]]))
"""


@pytest.mark.slow
def test_two_processes_through_jax_distributed_give_the_same_rows(tmp_path):
    import socket
    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        address = f"localhost:{sock.getsockname()[1]}"
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(SHORT.format(duration=0.5, chunk=6))
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1", "JAX_PLATFORMS": "cpu"}
    procs = [subprocess.Popen([sys.executable, "-c", MULTIPROCESS, address, str(i), str(cfg), str(tmp_path / f"p{i}")],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    outputs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    assert "on 2 device(s)" in outputs[0][0]
    assert not (tmp_path / "p1").exists()  # only process 0 writes
    single = _run_cli([str(cfg), "--out", "single"], 1, tmp_path)
    assert single.returncode == 0, single.stderr
    assert (tmp_path / "p0" / "sweep.csv").read_text() == (tmp_path / "single" / "sweep.csv").read_text()


@pytest.mark.slow
def test_a_killed_sweep_resumes_where_it_stopped(tmp_path, monkeypatch):
    cfg = short_sweep(chunk=4)
    sweep_run.run(cfg, tmp_path / "whole", progress=False)

    real_write, chunks = _io.atomic_write_bytes, []

    def dying_write(path, data):  # the process dies while the third chunk's Parquet file is written
        if str(path).endswith(".parquet"):
            chunks.append(path)
            if len(chunks) == 3:
                raise KeyboardInterrupt
        real_write(path, data)

    monkeypatch.setattr(_io, "atomic_write_bytes", dying_write)
    with pytest.raises(KeyboardInterrupt):
        sweep_run.run(cfg, tmp_path / "killed", progress=False)
    monkeypatch.setattr(_io, "atomic_write_bytes", real_write)
    killed_csv = tmp_path / "killed" / "sweep.csv"
    with open(killed_csv, "ab") as f:
        f.write(b"8,300,2.0,0.1")  # and sweep.csv ends in a torn line
    with pytest.raises(InputError, match="--resume"):
        sweep_run.run(cfg, tmp_path / "killed", progress=False)
    summary = sweep_run.run(cfg, tmp_path / "killed", resume=True, progress=False).summary
    assert summary["resumed_at_row"] == 8 and summary["evaluated_rows"] == 4
    assert killed_csv.read_bytes() == (tmp_path / "whole" / "sweep.csv").read_bytes()
    assert summary["unstable_rows"] == 0 and summary["complete"]

    other = cfg | {"axes": {**cfg["axes"], "kv": [15.0, 41.0]}}
    with pytest.raises(InputError, match="another config"):
        sweep_run.run(other, tmp_path / "killed", resume=True, progress=False)


@pytest.mark.slow
def test_a_resumed_sweep_recomputes_a_damaged_chunk_and_refuses_a_folder_changed_by_hand(tmp_path):
    cfg = short_sweep(chunk=4)
    sweep_run.run(cfg, tmp_path / "whole", progress=False)
    expected = (tmp_path / "whole" / "sweep.csv").read_bytes()
    sweep_run.run(cfg, tmp_path, progress=False)
    chunks = sorted((tmp_path / "chunks").iterdir())
    chunks[0].write_bytes(b"not parquet")  # unreadable
    data = bytearray(chunks[1].read_bytes())
    for at in (40, 41):  # two flipped bytes inside the first column's values: still readable Parquet
        data[at] ^= 0xFF
    chunks[1].write_bytes(bytes(data))
    import pyarrow.parquet as pq
    assert pq.read_table(chunks[1]).column("row").to_pylist() != [4, 5, 6, 7]  # readable, and wrong
    summary = sweep_run.run(cfg, tmp_path, resume=True, progress=False).summary
    assert (tmp_path / "sweep.csv").read_bytes() == expected and summary["complete"]
    from diffforce.studies.sweeps.store import RowStore
    assert not RowStore(tmp_path, sweep.sweep_from_config(cfg).columns).damaged()
    sorted((tmp_path / "chunks").iterdir())[0].unlink()
    with pytest.raises(InputError, match="starts at row 4"):
        sweep_run.run(cfg, tmp_path, resume=True, progress=False)
    (tmp_path / "sweep.json").unlink()
    with pytest.raises(InputError, match="no sweep.json"):
        sweep_run.run(cfg, tmp_path, resume=True, progress=False)


@pytest.mark.slow
def test_float32_rows_are_close_to_float64_and_the_difference_is_reported(tmp_path):
    cfg = short_sweep(chunk=12)
    summary = sweep_run.run(cfg | {"dtype": "float32"}, tmp_path / "f32", progress=False).summary
    sweep_run.run(cfg, tmp_path / "f64", progress=False)
    f32, f64 = (_io.read_csv(tmp_path / d / "sweep.csv") for d in ("f32", "f64"))
    for k in ("force_final", "force_peak", "position_final", "force_ise"):
        np.testing.assert_allclose(f32[k], f64[k], rtol=2e-2, err_msg=k)  # float32: ~1e-3, peaks ~1e-2
        assert not np.array_equal(f32[k], f64[k])  # really computed in float32
    report = summary["float64_difference"]
    assert report["rows"] == 12
    worst = max(abs(f32["force_final"] - f64["force_final"]) / abs(f64["force_final"]))
    assert report["relative_difference"]["force_final"]["max"] == pytest.approx(worst, rel=1e-6)


@pytest.mark.slow
def test_the_committed_sweep_configs_parse():
    root = ROOT / "sweeps"
    for path in sorted(root.glob("*.toml")):
        s = sweep.sweep_from_config(config.load(path))
        # studies, not toys: the planar arms' sweeps run thousands of rows, a robot's hundreds (3 s each)
        assert s.n_rows >= (256 if system_of(s.base) is spatial_system else 64 * 64) and s.figures, path


@pytest.mark.slow
def test_a_random_sweep_runs_and_draws_its_scatter_figure(tmp_path):
    cfg = parsed("""
        scenario = "stiffness_slanted"
        duration = 0.5
        [axes]
        kp = { loguniform = [1.0, 100.0] }
        kv = [10.0, 300.0, 8000.0]
        [sample]
        n = 40
        [[figure]]
        x = "kp"
        y = "kv"
        metric = "force_peak"
        file = "scatter.png"
    """)
    summary = sweep_run.run(cfg, tmp_path, progress=False).summary
    table = _io.read_csv(tmp_path / "sweep.csv")
    assert len(table["row"]) == 40 and summary["complete"]
    # kv = 8000 N s/m is far beyond RK4's stability at dt = 1 ms: those rows, and only those, diverge
    np.testing.assert_array_equal(table["stable"] == 0, table["kv"] == 8000.0)
    assert summary["unstable_rows"] == int(np.sum(table["kv"] == 8000.0)) > 0
    assert not (tmp_path / "scatter.png").exists()  # computing draws nothing: the command or the user draws
    s = sweep.sweep_from_config(cfg)
    plots.plot_sweep(sweep_run.SweepResult(s, tmp_path, {}).table(), s, s.figures[0], tmp_path / "scatter.png")
    assert (tmp_path / "scatter.png").stat().st_size > 10_000
