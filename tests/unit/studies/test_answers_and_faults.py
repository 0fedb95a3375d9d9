"""Answers a user can rely on, and faults that end in one line: impossible inputs refused or NaN,
starts inside a surface refused, tuned gains reported with their stability beyond the training
plants, names that are not paths, bounded sizes, real file-system faults (a full disk, a read-only
folder, dangling and looping symbolic links) and resumes after them."""
import json
import os
import subprocess
import sys
import tomllib

import jax
import numpy as np
import pytest
from paths import ROOT
from test_integrity import SWEEP  # a small grid: 6 rows of 0.3 s, chunks of 4

import diffforce as df
from diffforce import cli
from diffforce.errors import ConfigError, InputError
from diffforce.simulation import validation
from diffforce.studies.sweeps import run as sweep_run
from diffforce.studies.tuning import loop as tuning

TUNING = ROOT / "tuning"


def one_line_error(capsys, argv) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "Traceback" not in err, err
    return err


# ---------------------------------------------------------------------------------------------
# Impossible inputs never give plausible numbers

def test_curves_refuse_impossible_plants_before_computing():
    scn = df.scenario("stiffness_slanted", duration=1.0)
    with pytest.raises(InputError, match=r"plant k_e=-1: k_e=-1.0 is invalid: must be > 0 N/m"):
        df.settling_curve(scn, "force", [-1.0, 100.0])
    with pytest.raises(InputError, match=r"plant k_e=-1: k_e=-1.0 is invalid"):
        df.stability.stability_curve(scn, [-1.0, 100.0])
    with pytest.raises(InputError, match=r"k_e=nan"):
        df.stability.stability_curve(scn, [np.nan, 100.0])


def test_a_step_beyond_the_integrators_stability_gives_nan_under_jit():
    scn = df.scenario("stiffness_slanted", duration=0.2)
    final_force = jax.jit(lambda k: df.rollout(df.vary(scn, {"k_e": k}))["f_n"][-1])
    assert np.isfinite(final_force(1000.0))
    assert np.isnan(final_force(1e12))  # sqrt(k_e/m)·dt = 1000, RK4 is stable to 2.8
    with pytest.raises(InputError, match="too large for the stiffest mode"):
        df.simulate(df.vary(scn, {"k_e": 1e12}))


@pytest.mark.slow
def test_a_stiff_surface_under_hybrid_control_is_integrated_not_refused():
    """Table 9.3.1 manufactures ḟ_n from the model's k_e, so a plant 400 times stiffer than the model
    scales the force loop's stiffness, not its damping: one RK4 step per 1 ms gives the trajectory
    of eight to 1e-6 N, and the step rule must let it through (scaling kNv by k_e/k_e_model, it
    read 4.0, beyond RK4's 2.8, and the rollout came back NaN)."""
    scn = df.vary(df.scenario("hybrid_slanted", duration=0.5), {"k_e": 4e5})
    assert validation.step_rate(scn) < validation.STABLE_STEP["rk4"]
    f, fine = (np.asarray(df.rollout(s)["f_n"]) for s in (scn, scn.replace(substeps=8)))
    assert np.max(np.abs(f - fine)) < 1e-6


@pytest.mark.parametrize("name, k_e", [("stiffness_slanted", 1e6), ("hybrid_slanted", 4e6),
                                        pytest.param("panda_wipe_impedance", 2e6, marks=pytest.mark.slow)])
def test_accurate_substeps_are_the_fewest_within_the_step_rule(name, k_e):
    scn = df.vary(df.scenario(name), {"k_e": k_e})
    n = validation.accurate_substeps(scn)
    assert n > 1
    assert validation.step_rate(scn.replace(substeps=n)) <= validation.STABLE_STEP["rk4"]
    assert validation.step_rate(scn.replace(substeps=n - 1)) > validation.STABLE_STEP["rk4"]


def test_a_start_inside_the_surface_is_refused():
    scn = df.with_params(df.scenario("stiffness_slanted"), angle_deg=60.0)  # the start stays where the 45° plane was
    with pytest.raises(InputError, match=r"starts 1.22\d* m inside the plant surface \(an initial spring force of 122\d"):
        df.check(scn)
    pressed = df.vary(df.scenario("stiffness_slanted"), {"offset": 3 / 2**0.5 - 0.002})  # 2 mm in: fine
    df.check(pressed)


# ---------------------------------------------------------------------------------------------
# Tuned gains come with their margins

@pytest.mark.slow
def test_tuned_gains_report_where_they_lose_stability(tmp_path):
    import yaml
    from scipy.optimize import brentq
    result = df.tune(TUNING / "hybrid_slanted_robust.toml", tmp_path / "run", progress=False)
    report = result.stability
    assert [p["k_e"] for p in report["plants"]] == [500.0, 1000.0, 2000.0] and all(p["stable"] for p in report["plants"])
    low, high = report["ranges"]["k_e"]["stable_from"], report["ranges"]["k_e"]["stable_to"]
    tuned = result.task.tuned(result.final_values)
    radius = lambda k: float(df.stability.margin(df.vary(tuned, {"k_e": k})).value) - 1.0
    np.testing.assert_allclose(high, brentq(radius, 2000.0, 1e4, xtol=1e-9), rtol=1e-8)
    assert low is None and 2000.0 < high < 2500.0  # stability lost just beyond the stiffest training plant
    assert any(f"loses stability at k_e = {high:.6g}" in w for w in result.warnings)
    # gains.yaml: the gains in their units, the model's k_e, the margins and the warning, as deployed
    saved = yaml.safe_load((tmp_path / "run" / "gains.yaml").read_text())
    fields = df.parameter_table(tuned)
    assert {k: v["value"] for k, v in saved["gains"].items() if v["tuned"]} == result.final.gains
    assert all(v["tuned"] for v in saved["gains"].values())  # the planar hybrid law has just these four
    assert all(v["unit"] == fields[k].unit for k, v in saved["gains"].items())
    assert saved["controller"] == "HybridGains" and saved["model"] == {"k_e_model": 1000.0}
    assert saved["stability"]["ranges"]["k_e"]["stable_to"] == high and saved["warnings"] == result.warnings
    assert saved["stability"]["ranges"]["k_e"]["stable_from"].startswith("below the searched range (5 N/m)")
    assert set(saved["stability"]) == set(json.loads((tmp_path / "run" / "result.json").read_text())["stability"])
    # with a margin term the same task stays stable far beyond it, for a few per cent more J
    margin = df.tune(TUNING / "hybrid_slanted_robust_margin.toml", progress=False)
    assert margin.stability["ranges"]["k_e"]["stable_to"] > 5 * 2000.0 and not margin.warnings
    canonical = float(jax.jit(result.task.loss)(result.task.encode(margin.final_values)))
    assert result.final.loss < canonical < 1.1 * result.final.loss


def test_the_tuning_config_is_checked_for_bounds_and_names():
    cfg = {"scenario": "stiffness_slanted", "duration": 0.2, "loss": {"terms": [{"kind": "ise", "channel": "force"}]},
           "tune": {"gains": ["kp"], "initial": {"kp": 10.0}, "bounds": {"kp": [20.0, 50.0]}}}
    with pytest.raises(ConfigError, match=r"\[tune.initial\]: kp = 10 is outside \[tune.bounds\] kp = \[20.0, 50.0\]"):
        tuning.task_and_settings(cfg)
    for name in ("../x", "a/b", "/abs", ".hidden"):
        with pytest.raises(ConfigError, match="key task = "):
            tuning.task_and_settings({**cfg, "task": name, "tune": {"gains": ["kp"]}})
    with pytest.raises(ConfigError, match=r"\[batch\]: 5,000 plants; at most 4,096"):
        tuning.task_and_settings({**cfg, "batch": {"k_e": {"log": [100.0, 1000.0, 5000]}}, "tune": {"gains": ["kp"]}})


# ---------------------------------------------------------------------------------------------
# Sizes and names

@pytest.mark.parametrize("argv,message", [
    (["stability", "stiffness_slanted", "--ke", "1:10:100000", "--out", "s"], "at most 10,000"),
    (["stability", "stiffness_slanted", "--control", "sampled", "--delay", "5000", "--out", "s"], "delay=5000 is invalid: at most 1000"),
    (["stability", "stiffness_slanted", "--delays", "1,x", "--ke", "1e4:1e6:5", "--out", "s"], "--delays '1,x': expected whole periods"),
    (["stability", "stiffness_slanted", "--delays", "0,-1", "--ke", "1e4:1e6:5", "--out", "s"], "needs delays >= 0"),
])
def test_sizes_are_bounded_before_any_work(tmp_path, capsys, monkeypatch, argv, message):
    monkeypatch.chdir(tmp_path)
    assert message in one_line_error(capsys, argv)
    assert not (tmp_path / "s").exists()
    with pytest.raises(InputError, match="substeps=1000 is invalid: at most 256"):
        df.check(df.scenario("stiffness_slanted", substeps=1000))


@pytest.mark.parametrize("change,message", [
    ({"metrics": {"names": ["peak", "peak"]}}, "'peak' appears more than once"),
    ({"figure": [{"x": "kp", "y": "kv", "metric": "force_peak", "file": "sub/a.png"}]}, "key figure[0].file = 'sub/a.png'"),
    ({"figure": [{"x": "kp", "y": "kv", "metric": "force_peak", "file": "/tmp/a.png"}]}, "key figure[0].file = '/tmp/a.png'"),
    ({"figure": [{"x": "kp", "y": "kv", "metric": "force_peak", "file": "a.jpg"}]}, "key figure[0].file = 'a.jpg'"),
    ({"figure": [{"x": "kp", "y": "kv", "metric": "force_peak", "file": "a.png"},
                 {"x": "kp", "y": "kv", "metric": "force_ise", "file": "a.png"}]}, "file 'a.png' is named by more than one figure"),
    ({"set": {"m1": {"a": {"b": {}}}}}, "key set.m1"),
])
def test_sweep_configs_with_bad_names_or_lists_are_refused(tmp_path, change, message):
    with pytest.raises(ConfigError) as err:
        sweep_run.run(tomllib.loads(SWEEP) | change, tmp_path / "out", progress=False)
    assert message in str(err.value)
    assert not (tmp_path / "out").exists()


def test_deeply_nested_config_values_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "deep.toml").write_text('scenario = "stiffness_slanted"\nx = ' + "[" * 5000 + "]" * 5000 + "\n")
    assert "values nest too deeply" in one_line_error(capsys, ["sweep", str(tmp_path / "deep.toml"), "--out", str(tmp_path / "o")])


@pytest.mark.slow
def test_changed_figures_redraw_on_resume_without_recomputing(tmp_path):
    cfg = tomllib.loads(SWEEP) | {"figure": [{"x": "kp", "y": "kv", "metric": "force_peak", "title": "first"}]}
    sweep_run.run(cfg, tmp_path, progress=False)
    before = (tmp_path / "sweep.csv").read_bytes()
    cfg["figure"][0]["title"] = "second"
    again = sweep_run.run(cfg, tmp_path, resume=True, progress=False).summary
    assert again["evaluated_rows"] == 0 and (tmp_path / "sweep.csv").read_bytes() == before
    (tmp_path / "sweep.toml").write_text(SWEEP + '[[figure]]\nx = "kp"\ny = "kv"\nmetric = "force_peak"\nfile = "peak.png"\n')
    assert cli.main(["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path), "--resume"]) == 0
    assert (tmp_path / "peak.png").stat().st_size > 10_000


@pytest.mark.slow
def test_a_sweep_json_of_the_wrong_shape_is_named(tmp_path, capsys):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    assert cli.main(["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "o")]) == 0
    capsys.readouterr()
    (tmp_path / "o" / "sweep.json").write_text("[1, 2]")
    err = one_line_error(capsys, ["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "o"), "--resume"])
    assert "sweep.json is damaged (it is a JSON list, not an object)" in err
    (tmp_path / "o" / "sweep.json").write_text('{"rows": 6}')
    assert "lacks 'config_digest'" in one_line_error(capsys, ["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "o"), "--resume"])


@pytest.mark.slow
def test_a_resume_on_another_device_count_is_refused(tmp_path, capsys):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    subprocess.run([sys.executable, "-m", "diffforce.cli", "sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "o")],
                   env=env, check=True, capture_output=True)
    assert len(json.loads((tmp_path / "o" / "sweep.json").read_text())["devices"]) == 2
    assert jax.device_count() == 1
    err = one_line_error(capsys, ["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "o"), "--resume"])
    assert "was started on 2 device(s)" in err and "this process has 1" in err


# ---------------------------------------------------------------------------------------------
# Real file-system faults

def test_dangling_and_looping_symlinks_as_out_are_one_line_errors(tmp_path, capsys):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    for link in ("dangling", "loop"):
        err = one_line_error(capsys, ["stability", "stiffness_slanted", "--out", str(tmp_path / link)])
        assert "is a symbolic link to nothing (dangling, or a loop)" in err


@pytest.fixture
def small_disk(tmp_path):
    """A real 64 MiB file system (tmpfs), where the machine lets us mount one (root)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.mark.slow
def test_a_disk_that_fills_during_a_sweep_is_one_line_and_the_sweep_resumes_once_space_returns(tmp_path, small_disk):
    """A real full disk: another writer fills the file system while the sweep runs (in a process of
    its own, as a user runs it); once the space returns, --resume gives the uninterrupted rows."""
    (tmp_path / "sweep.toml").write_text(SWEEP.replace("kp = [5.0, 10.0, 20.0]", "kp = { log = [1.0, 100.0, 4000] }"))
    command = [sys.executable, "-m", "diffforce.cli", "sweep", str(tmp_path / "sweep.toml"), "--out"]
    out = small_disk / "out"
    run = subprocess.Popen([*command, str(out)], stderr=subprocess.PIPE, text=True)
    while len(list((out / "chunks").glob("*.parquet"))) < 10 if (out / "chunks").exists() else run.poll() is None:
        pass
    fill = os.open(small_disk / "fill", os.O_WRONLY | os.O_CREAT)
    try:  # everything that is left
        while os.write(fill, b"\0" * 65536):
            pass
    except OSError:
        pass
    finally:
        os.close(fill)
    stderr = run.communicate()[1]
    errors = [line for line in stderr.replace("\r", "\n").splitlines() if "error:" in line]
    assert run.returncode == 2 and len(errors) == 1, stderr
    err = errors[0]
    assert "No space left on device" in err and "--resume" in err and "Traceback" not in err
    (small_disk / "fill").unlink()  # the space returns
    subprocess.run([*command, str(out), "--resume"], check=True, capture_output=True)
    subprocess.run([*command, str(tmp_path / "whole")], check=True, capture_output=True)
    assert (out / "sweep.csv").read_bytes() == (tmp_path / "whole" / "sweep.csv").read_bytes()


def test_a_read_only_figures_folder_is_refused_before_any_work(tmp_path, small_disk, capsys):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    err = one_line_error(capsys, ["sweep", str(tmp_path / "sweep.toml"), "--out", str(tmp_path / "o"),
                                  "--figures", str(small_disk / "figs")])
    assert "--figures" in err and "not writable" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_a_folder_with_chunks_but_no_sweep_json_resumes(tmp_path):
    (tmp_path / "chunks").mkdir()  # what a run killed (or out of space) right after creating it leaves
    summary = sweep_run.run(tomllib.loads(SWEEP), tmp_path, resume=True, progress=False).summary
    assert summary["complete"] and summary["rows"] == 6
