"""`diffforce identify` on synthetic logs: a 3-joint arm whose "true" twin (masses ±20 %, shifted
centres of mass, viscous and Coulomb friction, torque offsets) MuJoCo simulates, logged with noise,
quantisation, time-stamp jitter and offsets (identify_synth.py). Identification must recover the
true parameters within their reported standard errors, predict held-out data to the noise floor,
keep every link physical (checked through Pinocchio's inertia), match or beat linear least squares
on Pinocchio's joint-torque regressor, and write a URDF that Pinocchio reads as the identified arm."""
import json

import identify_synth as S
import numpy as np
import pytest

import diffforce as df
from diffforce import _io
from diffforce.cli import main
from diffforce.identification import logs, smoothing
from diffforce.physics import spatial, urdf

pin = pytest.importorskip("pinocchio")
pytest.importorskip("mujoco")

NOISE = np.sqrt(0.05 ** 2 + 0.01 ** 2 / 12)  # the torque noise and quantisation of degrade()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("identify")
    (folder / "arm3.urdf").write_text(S.arm_urdf())
    truth = S.arm_urdf(S.true_links(), damping=S.TRUE_DAMPING)
    for name, seed in (("train.csv", 0), ("valid.csv", 5)):
        _io.write_csv(folder / name, S.columns(S.degrade(S.simulate(truth, duration=8.0, seed=seed), seed=seed)))
    result = df.identify(folder / "arm3.urdf", [folder / "train.csv"], [folder / "valid.csv"], folder / "out", armature=0.0)
    return folder, result


@pytest.mark.slow
def test_predicts_held_out_data_to_the_noise_floor(run):
    folder, result = run
    saved = json.loads((folder / "out" / "result.json").read_text())
    valid = np.asarray(saved["identified"]["validation"]["rms_tau"])
    prior = np.asarray(saved["prior"]["validation"]["rms_tau"])
    assert np.all(valid < 1.1 * NOISE) and np.all(prior > 4 * NOISE)
    np.testing.assert_allclose(saved["noise_tau"], NOISE, rtol=0.1)


def test_recovers_the_true_parameters_within_their_standard_errors(run):
    _, result = run
    values, se = result["values"], result["standard_errors"]
    truth = {}
    for k, (m, c, _inertia) in enumerate(S.true_links()):
        truth[f"l{k + 1}.mass"] = m
        truth.update({f"l{k + 1}.com_{x}": c[i] for i, x in enumerate("xyz")})
    for j in range(3):
        truth.update({f"damping_{j + 1}": S.TRUE_DAMPING[j], f"friction_{j + 1}": S.TRUE_FRICTION[j],
                      f"offset_{j + 1}": S.TRUE_OFFSET[j]})
    z = {k: (values[k] - v) / se[k] for k, v in truth.items()}
    assert max(map(abs, z.values())) < 4, z
    # well determined where the data excite them: friction to a few per cent of its size
    assert all(se[f"{key}_{j + 1}"] < 0.02 for key in ("damping", "friction") for j in range(3))


def test_every_identified_link_is_physical_for_pinocchio(run):
    _, result = run
    arm = result["arm"]
    assert all(result["consistent"])
    for k in range(arm.dof):
        body = pin.Inertia(float(arm.mass[k]), np.asarray(arm.com[k]), np.asarray(arm.inertia[k]))
        moments = np.linalg.eigvalsh(body.inertia)  # Pinocchio's inertia about the com
        assert body.mass > 0 and moments.min() > 0
        assert all(moments[i] <= moments[(i + 1) % 3] + moments[(i + 2) % 3] for i in range(3))


def _pinocchio_rnea(model, q, dq, ddq):
    data = model.createData()
    return np.array([pin.rnea(model, data, a, b, c) for a, b, c in zip(q, dq, ddq)])


@pytest.mark.slow
def test_the_identified_urdf_is_the_identified_arm_for_pinocchio(run):
    folder, result = run
    arm = result["arm"]
    model = pin.buildModelFromUrdf(str(folder / "out" / "model.urdf"))
    rng = np.random.default_rng(0)
    q, dq, ddq = rng.normal(size=(3, 20, 3))
    ours = np.array([spatial.rnea(arm, *map(np.asarray, x)) for x in zip(q, dq, ddq)])
    np.testing.assert_allclose(_pinocchio_rnea(model, q, dq, ddq), ours, rtol=1e-9, atol=1e-9)
    again = urdf.load(folder / "out" / "model.urdf")
    np.testing.assert_allclose(again.damping, arm.damping, rtol=1e-12)


def test_matches_or_beats_linear_least_squares_on_pinocchios_regressor(run):
    folder, result = run
    model = pin.buildModelFromUrdf(str(folder / "arm3.urdf"))
    data = model.createData()
    rows = {}
    for part, path in (("training", "train.csv"), ("validation", "valid.csv")):
        s = smoothing.samples(logs.segments(folder / path, logs.read(folder / path, 3)))
        Y = np.array([np.hstack([pin.computeJointTorqueRegressor(model, data, a, b, c), np.diag(b), np.diag(np.sign(b)),
                                 np.eye(3)]) for a, b, c in zip(s["q"], s["dq"], s["ddq"])])
        rows[part] = (Y, s["tau"])
    Y, tau = rows["training"]
    coef = np.linalg.lstsq(Y.reshape(-1, Y.shape[-1]), tau.ravel(), rcond=None)[0]
    Yv, tau_v = rows["validation"]
    linear = np.sqrt(np.mean((Yv @ coef - tau_v) ** 2, axis=0))
    ours = np.asarray(result["identified"]["validation"]["rms_tau"])
    assert np.all(ours <= 1.02 * linear), (ours, linear)


def test_poorly_excited_directions_stay_at_the_prior(run):
    _, result = run
    # the base joint turns about z only: link 1's mass and x-y inertia are not in the torques
    assert result["unexcited_directions"] > 0
    assert abs(result["values"]["l1.com_x"] - result["prior_values"]["l1.com_x"]) < 1e-6


@pytest.mark.slow
def test_cli_short_form_and_its_errors(run, tmp_path, capsys):
    folder, _ = run
    out = tmp_path / "cli"
    assert main(["identify", "--robot", str(folder / "arm3.urdf"), "--log", str(folder / "train.csv"),
                 "--armature", "0", "--out", str(out)]) == 0
    saved = json.loads((out / "result.json").read_text())
    assert set(saved["prior"]) == {"training", "validation"} and len(saved["identified"]["validation"]["rms_tau"]) == 3
    assert (out / "model.urdf").is_file() and (out / "torques.png").stat().st_size > 10_000
    cols = _io.read_csv(folder / "train.csv")
    cols["t"][10] = 0.0
    _io.write_csv(tmp_path / "bad.csv", cols)
    capsys.readouterr()
    assert main(["identify", "--robot", str(folder / "arm3.urdf"), "--log", str(tmp_path / "bad.csv"),
                 "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("diffforce identify: error: log file") and "row 11, column 't'" in err and "\n" not in err


def test_config_form_with_a_bad_key(run, tmp_path, capsys):
    folder, _ = run
    config = tmp_path / "id.toml"
    config.write_text(f'robot = "{folder / "arm3.urdf"}"\nlogs = ["{folder / "train.csv"}"]\nwindo = 0.04\n')
    assert main(["identify", str(config), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "windo" in err and "\n" not in err
    for extra, word in (('friction = "sigmoid"\n', "friction"),
                        ('[surface]\nmu = true\nmethod = "equation_error"\n', "mu")):
        config.write_text(f'robot = "{folder / "arm3.urdf"}"\nlogs = ["{folder / "train.csv"}"]\n' + extra)
        assert main(["identify", str(config), "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err.strip()
        assert word in err and "\n" not in err, err


@pytest.mark.slow
def test_surface_spring_and_offset_from_a_press(run, tmp_path):
    """A press on a table at z = 0.25 m: the tool pushed down through it and back; the force is
    the spring law k_e d + b_e ḋ on the penetration d from Pinocchio's forward kinematics, with
    noise. The fit recovers k_e, b_e and the offset (the equation-error fit: this log has no torques)."""
    folder, _ = run
    model = pin.buildModelFromUrdf(str(folder / "arm3.urdf"))
    data = model.createData()
    tool = model.getFrameId("tool")
    t = np.arange(3000) * 1e-3
    q = np.stack([0.2 * np.sin(t), 0.6 + 0.1 * np.sin(2 * np.pi * 0.5 * t), -0.9 - 0.05 * np.sin(2 * np.pi * 0.5 * t)], 1)
    dq = np.gradient(q, t, axis=0)
    k_e, b_e, offset = 3000.0, 20.0, 0.25
    z, dz = [], []
    for a, b in zip(q, dq):
        pin.forwardKinematics(model, data, a, b)
        pin.updateFramePlacements(model, data)
        z.append(data.oMf[tool].translation[2])
        dz.append(pin.getFrameVelocity(model, data, tool, pin.LOCAL_WORLD_ALIGNED).linear[2])
    z, dz = np.asarray(z), np.asarray(dz)
    assert z.min() < offset - 0.01 < offset + 0.01 < z.max()
    rng = np.random.default_rng(0)
    f = np.where(z < offset, np.maximum(k_e * (offset - z) - b_e * dz, 0.0), 0.0) + rng.normal(0, 0.2, len(t))
    cols = S.columns(dict(t=t, q=q, dq=dq, tau=np.zeros_like(q), f=f), forces=("f_n",))
    _io.write_csv(tmp_path / "press.csv", cols)
    config = tmp_path / "id.toml"
    config.write_text(f'robot = "{folder / "arm3.urdf"}"\nlogs = ["{folder / "train.csv"}"]\narmature = 0.0\n'
                      f'[surface]\nlogs = ["{tmp_path / "press.csv"}"]\nthreshold = 2.0\nmethod = "equation_error"\n')
    assert main(["identify", str(config), "--out", str(tmp_path / "o")]) == 0
    fit = json.loads((tmp_path / "o" / "result.json").read_text())["surface"]
    for key, true in (("k_e", k_e), ("b_e", b_e), ("offset", offset)):
        assert abs(fit[key] - true) < 4 * fit["standard_errors"][key] + 1e-3 * abs(true), (key, fit)
    assert fit["rms_force"] < 0.3
