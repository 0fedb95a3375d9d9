"""Data integrity: one run per output folder, permissions from the umask, input checked before work."""
import os
import stat
import subprocess
import sys
import textwrap
import tomllib

import pytest

from diffforce import _io, cli
from diffforce.errors import InputError
from diffforce.studies.sweeps import definition as sweep
from diffforce.studies.sweeps import run as sweep_run

SWEEP = textwrap.dedent("""
    scenario = "stiffness_slanted"
    duration = 0.3
    chunk = 4
    [axes]
    kp = [5.0, 10.0, 20.0]
    kv = [5.0, 10.0]
""")


@pytest.mark.slow
def test_a_second_run_on_the_same_folder_is_refused_while_the_first_holds_it(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from diffforce import _io
        with _io.owned({str(tmp_path)!r}):
            print("held", flush=True)
            time.sleep(30)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(InputError, match="in use by another diffforce run"):
            sweep_run.run(tomllib.loads(SWEEP), tmp_path, progress=False)
        assert not (tmp_path / "sweep.csv").exists()  # refused before touching anything
    finally:
        holder.kill()
        holder.wait()
    summary = sweep_run.run(tomllib.loads(SWEEP), tmp_path, progress=False).summary  # the lock died with its process
    assert summary["complete"] and summary["rows"] == 6


def test_results_get_the_permissions_the_umask_gives(tmp_path):
    _io.atomic_write_text(tmp_path / "a.txt", "x")
    mode = stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode)
    assert mode == 0o666 & ~_io._umask()


@pytest.mark.parametrize("argv,message", [
    (["simulate", "stiffness_slanted", "--gains", "kp=1,kp=2", "--out", "x.csv"], "'kp' is given twice"),
    (["simulate", "stiffness_slanted", "--duration", "0.01", "--out", "."], "is a directory"),
    (["simulate", "stiffness_slanted", "--duration", "0.01", "--out", "pyproject.toml/x.csv"], "is a file, not a folder"),
    (["settling", "stiffness_slanted", "--channel", "force", "--ke", "100,1000", "--set", "m1=-1", "--out", "s"], "m1=-1.0 is invalid"),
    (["settling", "stiffness_slanted", "--channel", "force", "--ke", "100,1e9", "--out", "s"], "--ke k_e=1e+09: dt=0.001 s is too large"),
    (["simulate", "stiffness_slanted", "--duration", "1e9", "--out", "x.csv"], "GiB to store, beyond 50% of this machine's memory"),
    (["sweep", "axis.toml", "--out", "s"], "asks for 1,000,000,000,000 points; at most 10,000,000 per axis"),
    (["sweep", "rows.toml", "--out", "s"], "the sweep needs 1,000,000,000 rows"),
    (["sweep", "ok.toml", "--out", "pyproject.toml/s"], "'pyproject.toml' is a file, not a folder"),
    (["settling", "stiffness_slanted", "--channel", "force", "--ke", "100", "--out", "pyproject.toml/s"], "is a file, not a folder"),
    (["simulate", "stiffness_slanted", "--gains", "kp=1e308", "--out", "x.csv"], "or substeps >= 1e+151"),
])
def test_bad_command_lines_are_one_line_errors_before_any_work(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "pyproject.toml").write_text("")
    (tmp_path / "axis.toml").write_text('scenario = "stiffness_slanted"\n[axes]\nkp = { log = [1.0, 100.0, 1000000000000] }\n')
    (tmp_path / "ok.toml").write_text(SWEEP)
    (tmp_path / "rows.toml").write_text('scenario = "stiffness_slanted"\n[axes]\nkp = { loguniform = [1.0, 100.0] }\n'
                                        '[sample]\nn = 1000000000\n')
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "s").exists() and not (tmp_path / "x.csv").exists()


# Traced values: what `check` cannot see comes out NaN and flagged, never as a plausible number.
@pytest.mark.slow
def test_an_invalid_traced_parameter_gives_nan_not_a_number():
    import jax
    import jax.numpy as jnp
    import numpy as np

    import diffforce as df
    base = df.scenario("stiffness_slanted").replace(steps=200)
    final_force = jax.jit(lambda m1: df.rollout(df.with_params(base, m1=m1))["f_n"][-1])
    assert np.isnan(final_force(-1.0)) and np.isfinite(final_force(1.0))
    ise = df.Reducer(lambda s0: jnp.zeros(()), lambda acc, s, w: acc + w * (s["f_d"] - s["f_n"]) ** 2, lambda acc: acc)
    batch = jax.vmap(lambda k: df.rollout(df.with_params(base, k_e=k), ise))(jnp.array([1000.0, -5.0, jnp.nan, 2000.0]))
    batch = np.asarray(batch)
    assert np.isnan(batch[1]) and np.isnan(batch[2]) and np.all(np.isfinite(batch[[0, 3]]))
    single = df.rollout(df.with_params(base, k_e=2000.0), ise)
    np.testing.assert_allclose(batch[3], single, rtol=1e-12)  # valid members are untouched


@pytest.mark.slow
def test_sweep_rows_are_validated_one_by_one(tmp_path):
    import numpy as np
    cfg = tomllib.loads(textwrap.dedent("""
        scenario = "stiffness_ellipse"
        duration = 0.2
        [axes]
        a = [1.95, 2.0, 2.5]         # the start (2, 0) stays within 5 cm of the ellipse
        b = [1.0, 2.0]
        k_e = [1000.0, 1e9]
    """))
    summary = sweep_run.run(cfg, tmp_path, progress=False).summary
    table = _io.read_csv(tmp_path / "sweep.csv")
    bad = (table["a"] == table["b"]) | (table["k_e"] == 1e9)  # a circle (interior combination); dt 31x the rule
    np.testing.assert_array_equal(table["valid"] == 0, bad)
    assert np.all(np.isnan(table["force_final"][bad])) and np.all(np.isfinite(table["force_final"][~bad]))
    assert summary["invalid_rows"] == int(bad.sum())


def test_integrator_and_spring_are_settable_in_configs():
    from diffforce.errors import ConfigError
    cfg = tomllib.loads(SWEEP) | {"integrator": "semi_implicit_euler", "spring": "two_sided"}
    s = sweep.sweep_from_config(cfg)
    assert s.base.integrator == "semi_implicit_euler" and s.base.spring == "two_sided"
    cfg["integrator"] = "euler"
    with pytest.raises(ConfigError, match="key integrator = 'euler': Invalid enum value 'euler'"):
        sweep.sweep_from_config(cfg)
