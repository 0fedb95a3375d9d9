"""Careless and hostile input at the command line and the API's seams (docs/spec.md §7, §9): one line
that names what is wrong, strict JSON, faults that name their file, work bounded before it starts."""
import errno
import json
import math
import os
import re

import numpy as np
import pytest
from paths import ROOT

from diffforce import _io, cli
from diffforce.errors import InputError
from diffforce.simulation.library import scenario
from diffforce.simulation.parameters import get_param, vary, with_params
from diffforce.simulation.validation import MAX_SUBSTEPS, accurate_substeps
from diffforce.studies import settling
from diffforce.studies.tuning import loop as tuning
from diffforce.studies.tuning import margins


def one_line_error(capsys, argv, code=2) -> str:
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    assert exit_.value.code == code
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


def run(capsys, argv) -> tuple[int, str]:
    code = cli.main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("argv,said", [
    (["simulate", "no_such_scenario", "--out", "x.csv"], "invalid choice: 'no_such_scenario'"),
    (["settling", "stiffness_slanted", "--channel", "torque", "--ke", "1,2", "--out", "d"], "invalid choice: 'torque'"),
    (["tune"], "the following arguments are required"),
    (["simulate", "stiffness_slanted", "--duration", "ten", "--out", "x.csv"], "invalid float value: 'ten'"),
])
def test_the_parser_reports_in_one_line(capsys, argv, said):
    assert said in one_line_error(capsys, argv)


@pytest.mark.parametrize("argv,said", [
    (["stability", "stiffness_slanted", "--control", "sampled", "--delays", "-2,3", "--out", "OUT"],
     "--delays '-2,3' needs delays >= 0"),
    (["settling", "stiffness_slanted", "--channel", "force", "--ke", "-40,2e3", "--out", "OUT"],
     "--ke='-40,2e3': stiffness values must be positive"),
    (["settling", "stiffness_slanted", "--channel", "force", "--ke", "-1e3:1e4:3", "--out", "OUT"], "--ke='-1e3:1e4:3' must be"),
    (["settling", "stiffness_slanted", "--channel", "force", "--ke", "10:1e999:4", "--out", "OUT"], "--ke='10:1e999:4' must be"),
    (["simulate", "stiffness_slanted", "--duration", "-.5", "--out", "OUT/x.csv"], "duration=-0.5"),
])
def test_values_with_a_minus_sign_or_beyond_float_are_named_by_their_option(capsys, tmp_path, argv, said):
    argv = [a.replace("OUT", str(tmp_path / "o")) for a in argv]
    with _no_warnings():
        code, err = run(capsys, argv)
    assert code == 2 and err.count("\n") == 1 and said in err, err


class _no_warnings:
    """Fails on any warning (a RuntimeWarning line before the error is a second line)."""

    def __enter__(self):
        import warnings
        self._catch = warnings.catch_warnings()
        self._catch.__enter__()
        warnings.simplefilter("error")

    def __exit__(self, *exc):
        self._catch.__exit__(*exc)


def test_simulate_refuses_an_output_under_a_symlink_loop_before_simulating(capsys, tmp_path, monkeypatch):
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    from diffforce.cli import commands
    monkeypatch.setattr(commands, "simulate", lambda scn: pytest.fail("simulated before checking --out"))
    for out in (tmp_path / "a" / "x.csv", tmp_path / "a"):
        code, err = run(capsys, ["simulate", "stiffness_slanted", "--duration", "0.01", "--out", str(out)])
        assert code == 2 and err.count("\n") == 1 and "symbolic link to nothing" in err and "--out" in err, err


@pytest.mark.parametrize("failing", ["fsync", "write"])
def test_a_full_disk_names_the_file_it_was_writing(capsys, tmp_path, monkeypatch, failing):
    """ENOSPC from write() or fsync() carries no file name of its own: the message must add it."""
    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if failing == "fsync":
        monkeypatch.setattr(os, "fsync", full)
    else:
        import builtins
        real_open = builtins.open
        monkeypatch.setattr(os, "fdopen", lambda fd, mode="r", *a, **k: _Full(real_open(fd, mode, *a, **k)))
    out = tmp_path / "deep" / "traj.csv"
    code, err = run(capsys, ["simulate", "stiffness_slanted", "--duration", "0.01", "--out", str(out)])
    assert code == 2 and err.count("\n") == 1, err
    assert str(out) in err and "No space left on device" in err and "free space" in err, err
    assert not out.exists() and not list(out.parent.glob(".*.tmp"))  # nothing half-written left behind


class _Full:
    def __init__(self, f):
        self.f = f

    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __getattr__(self, name):
        return getattr(self.f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.f.close()


def test_strict_json_writes_non_finite_numbers_as_null(tmp_path):
    import jax.numpy as jnp
    obj = {"nan": float("nan"), "inf": -math.inf, "np": np.array([1.0, np.nan, np.inf]), "jax": jnp.asarray(np.nan),
           "nested": [{"x": np.float32("inf")}, (np.int64(3), np.bool_(True))], "fine": 0.1}
    path = tmp_path / "r.json"
    _io.write_json(path, obj)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text

    def strict_constant(name):
        raise AssertionError(f"non-standard JSON token {name}")
    back = json.loads(text, parse_constant=strict_constant)
    assert back == {"nan": None, "inf": None, "np": [1.0, None, None], "jax": None,
                    "nested": [{"x": None}, [3, True]], "fine": 0.1}


def test_a_tuning_report_says_not_found_where_no_fixed_point_was_found():
    rep = {"margin": "spectral_radius", "stable_below": 1.0,
           "units": {"spectral_radius": "1", "damping_ratio": "1", "natural_frequency": "rad/s", "k_e": "N/m"},
           "plants": [{"k_e": 500.0, "spectral_radius": float("nan"), "damping_ratio": float("nan"),
                       "natural_frequency": float("nan"), "stable": None},
                      {"k_e": 2000.0, "spectral_radius": 0.9, "damping_ratio": 0.5, "natural_frequency": 3.0, "stable": True}],
           "ranges": {"k_e": {"unit": "N/m", "training": [500.0, 2000.0], "status": margins.UNKNOWN, "stable_from": None,
                              "stable_to": None, "searched": [5.0, 2e5], "log": True}}}
    warned = " ".join(margins.warnings_of(rep))
    text = margins.summary(rep)
    assert "unstable" not in warned and "unknown" in warned and "k_e=500" in warned
    assert "unstable" not in text and "unknown" in text and "0.9" in text


def test_stable_interval_tells_unknown_from_unstable():
    from diffforce.analysis import stability
    values = np.array([1.0, 2.0, 3.0, 4.0])

    def curve(m):
        margin = stability.Margin(np.asarray(m), np.zeros(4), np.zeros(4), "sampled")
        return stability.StabilityCurve(None, "fixed", "k_e", values, margin, None, None, [])
    unknown, unstable = curve([0.5, np.nan, 0.5, 0.5]), curve([0.5, 1.5, 0.5, 0.5])
    assert unknown.unknown_inside(1.5, 3.5) and unknown.stable_interval(1.5, 3.5) == (None, None)
    assert np.isnan(unstable.stable_interval(1.5, 3.5)[0]) and not unstable.unknown_inside(1.5, 3.5)


@pytest.mark.parametrize("damage,said", [
    (lambda c: c | {"history": "lots"}, "history"),
    (lambda c: c | {"counts": None}, "counts"),
    (lambda c: c | {"counts": {"loss": 0}}, "counts lack"),
    (lambda c: c | {"history": [h | {"loss": "low"} for h in c["history"]]}, "loss"),
    (lambda c: c | {"history": c["history"][::-1]}, "in order"),
    (lambda c: c | {"wall": [1]}, "wall"),
    (lambda c: c | {"state": {"x": 1}}, "optimiser state"),
    (lambda c: [c], "not an object"),
])
@pytest.mark.slow
def test_a_damaged_checkpoint_is_named_with_what_is_wrong(tmp_path, damage, said):
    from tuning_configs import small_cfg
    cfg = small_cfg(tmp_path, "adam", steps=2)
    run_dir = tmp_path / "run"
    tuning.tune(cfg, run_dir, progress=False, stability=False)
    ckpt = run_dir / "checkpoint.json"
    good = json.loads(ckpt.read_text())
    ckpt.write_text(json.dumps(damage(good)))
    with pytest.raises(InputError) as err:
        tuning.tune(cfg, run_dir, steps=4, resume=True, progress=False, stability=False)
    message = str(err.value)
    assert str(ckpt) in message and "damaged" in message and said in message and "\n" not in message, message


@pytest.mark.slow
def test_a_checkpoint_with_a_rejected_evaluation_resumes_through_strict_json(tmp_path):
    from tuning_configs import small_cfg
    cfg = small_cfg(tmp_path, "adam", steps=2)
    run_dir = tmp_path / "run"
    tuning.tune(cfg, run_dir, progress=False, stability=False)
    ckpt = run_dir / "checkpoint.json"
    saved = json.loads(ckpt.read_text())
    saved["history"][-1] |= {"loss": None, "accepted": False, "rejected": "non-finite loss or gradient"}
    ckpt.write_text(json.dumps(saved))
    resumed = tuning.tune(cfg, run_dir, steps=3, resume=True, progress=False, stability=False)
    assert math.isnan(resumed.history[1]["loss"]) and resumed.final.evaluation != 2 and resumed.evaluations == 3
    json.loads((run_dir / "result.json").read_text(), parse_constant=lambda name: pytest.fail(name))


def test_settling_curve_names_bad_arguments():
    scn = scenario("stiffness_slanted", duration=0.1)
    for args, kwargs, said in (((scn, "force", []), {}, "k_e of shape (0,)"),
                               ((scn, "pressure", [1e3]), {}, "channel='pressure'"),
                               ((scn, "force", ["stiff"]), {}, "k_e=['stiff']"),
                               ((scn, "force", [1e3]), {"threshold": "2%"}, "threshold='2%'"),
                               ((scn, "force", [1e3]), {"model": "learned"}, "model='learned'")):
        with pytest.raises(InputError, match=re.escape(said)):
            settling.settling_curve(*args, **kwargs)


@pytest.mark.parametrize("set_value", [lambda s: with_params(s, k_e="stiff"), lambda s: with_params(s, m1=b"1"),
                                       lambda s: vary(s, {"offset": "2 cm"}), lambda s: with_params(s, kp={"a": 1})])
def test_a_non_numeric_parameter_is_named(set_value):
    with pytest.raises(InputError, match=r"^(k_e|m1|offset|kp)=.* is invalid: must be a number"):
        set_value(scenario("stiffness_slanted", duration=0.1))


def test_a_stiffness_search_beyond_the_substep_limit_is_refused_with_the_largest_allowed(capsys, tmp_path):
    """Stiffness control on the Cartesian arm: at large k_e the step rule needs
    sqrt((k_e + kp)/m1)·dt / n <= 1, so n <= MAX_SUBSTEPS holds up to k_e = m1 (MAX/dt)^2 - kp."""
    scn = scenario("stiffness_slanted")
    m1, kp, dt = float(get_param(scn, "m1")), float(get_param(scn, "kp")), float(scn.dt)
    closed_form = m1 * (MAX_SUBSTEPS / dt) ** 2 - kp
    code, err = run(capsys, ["stability", "stiffness_slanted", "--control", "sampled", "--delays", "0,2",
                             "--ke", "1e3:1e14:3", "--out", str(tmp_path / "s")])
    assert code == 2 and err.count("\n") == 1 and f"beyond the limit of {MAX_SUBSTEPS}" in err, err
    allowed = float(re.search(r"at most ([0-9.e+]+) N/m", err)[1])
    assert allowed == pytest.approx(closed_form, rel=2e-3)
    assert accurate_substeps(vary(scn, {"k_e": allowed * (1 - 1e-3)})) <= MAX_SUBSTEPS < \
        accurate_substeps(vary(scn, {"k_e": allowed * (1 + 1e-2)}))
    assert not (tmp_path / "s").exists()


# The planar arm's planned rates (bench_rollout.py's one rollout alone; bench_tuning.py's value and gradient in losses).
PLANAR_SINGLE_RATE, PLANAR_GRADIENT_COST = 2.2e7, 5.0


@pytest.mark.parametrize("change,said", [("duration = 1e9", "duration 1e+09 s"), ("dt = 1e-12", "dt 1e-12 s")])
def test_a_tuning_run_beyond_a_day_is_refused_with_its_estimate_before_compiling(capsys, tmp_path, monkeypatch, change, said):
    from diffforce.studies.tuning import loop
    text = (ROOT / "tuning" / "stiffness_slanted_fast.toml").read_text()
    key = change.split(" = ")[0]
    lines = [line for line in text.splitlines() if not line.startswith(f"{key} =")]
    lines.insert(lines.index("[loss]"), change)
    (tmp_path / "big.toml").write_text("\n".join(lines) + "\n")
    monkeypatch.setattr(loop.program_store, "compiled", lambda *a, **k: pytest.fail("compiled before refusing"))
    code, err = run(capsys, ["tune", str(tmp_path / "big.toml"), "--out", str(tmp_path / "o")])
    assert code == 2 and err.count("\n") == 1 and said in err and "beyond 24 h" in err and "--allow-large" in err, err
    days = float(re.search(r"about ([0-9.e+]+) days", err)[1])
    steps = 1e12 if key == "duration" else 1e13  # 10⁹ s at 1 ms, or 10 s at 10⁻¹² s
    planned = 150 * 2 * steps * PLANAR_GRADIENT_COST / PLANAR_SINGLE_RATE / 86400
    assert days == pytest.approx(planned, rel=1e-2)
    assert not (tmp_path / "o").exists()




def strict_json(path):
    def refuse(token):
        raise AssertionError(f"{path}: non-standard JSON token {token}")
    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.slow
def test_every_json_file_the_commands_write_is_strict(capsys, tmp_path):
    """tune (result.json with its stability report, checkpoint.json) and sweep (sweep.json, a row of
    it diverging) through the command line, and every JSON file committed in the repository; the
    writer's handling of NaN and ±Infinity is test_strict_json_writes_non_finite_numbers_as_null's."""
    from tuning_configs import small_cfg
    small_cfg(tmp_path, "adam", steps=2)
    assert cli.main(["tune", str(tmp_path / "small.toml"), "--out", str(tmp_path / "t")]) == 0
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('scenario = "stiffness_slanted"\nduration = 0.2\ncontrol = "sampled"\ndelay = 4\n'
                     '[axes]\nkv = [10.0, 9000.0]\n')  # kv = 9000 with a 4 ms delay diverges: NaN metrics
    assert cli.main(["sweep", str(sweep), "--out", str(tmp_path / "s")]) == 0
    written = [*(tmp_path / "t").glob("*.json"), *(tmp_path / "s").glob("*.json")]
    assert {p.name for p in written} >= {"result.json", "checkpoint.json", "sweep.json"}
    for path in [*written, *ROOT.glob("figures/*.json"), *ROOT.glob("benchmarks/results/*.json")]:
        strict_json(path)
