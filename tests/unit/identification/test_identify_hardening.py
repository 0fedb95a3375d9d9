"""`diffforce identify` on logs that cannot tell, and into folders that hold an identification
already (issue 50, classes 4 and 5): one line naming what is wrong, or a result that says so."""
import json
import types

import identify_synth as S
import numpy as np
import pytest

from diffforce import _io
from diffforce.cli import main
from diffforce.errors import InputError
from diffforce.identification import arm, command, logs


@pytest.mark.parametrize("scale,refused", [(1.0, False), (1e-3, True), (1e-6, True), (3.0, False), (20.0, True)])
def test_a_time_column_in_another_unit_is_named(scale, refused):
    """t = scale · seconds against velocities in rad/s: the positions' differences disagree with them
    by 1/scale (a time in ms: 1000 times)."""
    t = np.arange(500) * 1e-3
    q = np.stack([np.sin(2 * t), 0.5 * np.cos(3 * t)], 1)
    dq = np.stack([2 * np.cos(2 * t), -1.5 * np.sin(3 * t)], 1)
    if not refused:
        logs._time_unit("run.csv", "t", t / scale, q, dq)
        return
    with pytest.raises(InputError, match=r"log file run.csv: column 'time' has a median step of .* s, with which the "
                                         r"positions' differences are .* times the logged velocities: must be seconds"):
        logs._time_unit("run.csv", "time", t / scale, q, dq)


def test_a_motionless_log_is_not_judged_by_its_time_column():
    t = np.arange(10) * 1e3  # no motion: nothing to compare
    logs._time_unit("run.csv", "t", t, np.ones((10, 2)), np.zeros((10, 2)))


def test_a_finished_identification_is_refused_unless_forced(tmp_path):
    command.finished(tmp_path, force=False)  # an empty folder: fine
    (tmp_path / "result.json").write_text("{}")
    with pytest.raises(InputError, match=rf"^{tmp_path} holds an identification already .*: pass --force to replace it, "
                                         "or choose another --out$"):
        command.finished(tmp_path, force=False)
    command.finished(tmp_path, force=True)


def test_a_log_too_long_for_memory_is_refused_before_its_regressor(monkeypatch):
    from diffforce.studies import budget
    monkeypatch.setattr(budget, "machine_memory", lambda: 16 * 2**30)
    command._fits_in_memory(100_000, 7)  # 1.3 GiB
    with pytest.raises(InputError, match=r"logs of 2,000,000 samples: the regressor of 7 joints takes about 21.9 GiB, "
                                         r"beyond 50% of this machine's memory"):
        command._fits_in_memory(2_000_000, 7)


def test_a_noiseless_fit_is_not_taken_for_infinite_precision():
    tau = np.array([[10.0, 0.0], [-10.0, 0.0]])  # joint 2 never loaded
    exact = types.SimpleNamespace(tau=tau, rms=lambda theta: np.zeros(2))
    np.testing.assert_allclose(arm._noise(exact, None), [1e-2, 1e-6])
    noisy = types.SimpleNamespace(tau=tau, rms=lambda theta: np.array([0.05, 0.2]))
    np.testing.assert_allclose(arm._noise(noisy, None), [0.05, 0.2])  # a real residual is kept


# ---------------------------------------------------------------------------------------------
# Through the command line, on the synthetic 3-joint arm (an identification each: slow)

pin = pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    """A log of the arm held still at one pose: q constant, q̇ = 0, the torques Pinocchio's gravity
    load of the true arm, noiseless."""
    folder = tmp_path_factory.mktemp("still")
    (folder / "arm3.urdf").write_text(S.arm_urdf())
    truth = folder / "truth.urdf"
    truth.write_text(S.arm_urdf(S.true_links()))
    model = pin.buildModelFromUrdf(str(truth))
    q = np.array([0.3, 0.7, -0.9])
    tau = pin.computeGeneralizedGravity(model, model.createData(), q)
    t = np.arange(2000) * 1e-3
    cols = {"t": t}
    cols |= {f"q{i + 1}": np.full_like(t, q[i]) for i in range(3)}
    cols |= {f"dq{i + 1}": np.zeros_like(t) for i in range(3)}
    cols |= {f"tau{i + 1}": np.full_like(t, tau[i]) for i in range(3)}
    _io.write_csv(folder / "still.csv", cols)
    return folder


def identify(folder, out, *extra):
    return main(["identify", "--robot", str(folder / "arm3.urdf"), "--log", str(folder / "still.csv"), "--armature", "0",
                 "--out", str(out), *extra])


@pytest.mark.slow
def test_a_still_arm_is_refused_unless_asked_and_then_says_so(still, tmp_path, capsys):
    assert identify(still, tmp_path / "a") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "parameters lie in directions the logs do not excite" in err and \
        "--allow-unexcited" in err, err
    assert not (tmp_path / "a" / "model.urdf").exists()
    assert identify(still, tmp_path / "a", "--allow-unexcited") == 0
    said = capsys.readouterr().out
    assert "poorly excited:" in said
    result = json.loads((tmp_path / "a" / "result.json").read_text())
    assert result["unexcited_directions"] > 0
    # a noiseless fit keeps the floor's noise, not 0, and the standard errors are not those of certainty
    assert min(result["noise_tau"]) >= 1e-6
    truth = S.true_links()[2][0]
    mass, se = result["values"]["l3.mass"], result["standard_errors"]["l3.mass"]
    assert abs(mass - truth) < 1e3 * se, (mass, se, truth)
    # the folder now holds an identification: refused, then replaced with --force
    assert identify(still, tmp_path / "a", "--allow-unexcited") == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds an identification already" in err and "--force" in err
    before = (tmp_path / "a" / "result.json").stat().st_mtime_ns
    assert identify(still, tmp_path / "a", "--allow-unexcited", "--force") == 0
    assert (tmp_path / "a" / "result.json").stat().st_mtime_ns != before


@pytest.mark.slow
def test_a_log_timed_in_milliseconds_is_named_at_the_command_line(still, tmp_path, capsys):
    t = np.arange(1000) * 1e-3
    cols = {"t": t * 1e3}
    cols |= {f"q{i + 1}": 0.1 * np.sin(t + i) for i in range(3)}
    cols |= {f"dq{i + 1}": 0.1 * np.cos(t + i) for i in range(3)}
    cols |= {f"tau{i + 1}": np.sin(t) for i in range(3)}
    _io.write_csv(tmp_path / "ms.csv", cols)
    assert main(["identify", "--robot", str(still / "arm3.urdf"), "--log", str(tmp_path / "ms.csv"), "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "column 't' has a median step of 1 s" in err and "0.001 times" in err, err


def test_a_window_that_holds_too_few_samples_names_the_window_and_the_step():
    """A log in ms without velocities: nothing to compare the time column with, but the smoothing
    window of 0.04 s holds 1 sample at a step of 1 "s": named with the step, never as a degree the
    user did not give."""
    from diffforce.identification import smoothing
    t = np.arange(200) * 1.0  # milliseconds read as seconds
    seg = types.SimpleNamespace(t=t, q=np.sin(1e-3 * t)[:, None], dq=None,
                                tau=np.zeros((200, 1)), force={}, file="ms.csv")
    with pytest.raises(InputError, match=r"^smoothing window=0.04 s holds 3 samples at the log's median time step of 1 s, "
                                         r"too few for a polynomial of degree 3: widen the window, or check that column "
                                         r"t is in seconds$"):
        smoothing.samples([seg], window=0.04)
    assert smoothing.half_width(np.arange(200) * 1e-3, 0.04) == 20  # seconds: 41 samples per window
