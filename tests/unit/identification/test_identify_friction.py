"""The Stribeck friction option of `diffforce identify` on synthetic logs: MuJoCo simulates the
3-joint arm's true twin with Coulomb friction plus a Stribeck excess of static friction at low
speed (identify_synth.simulate), logged as a robot logs. With `friction = "stribeck"` the fit must
recover the excess and its speed within their reported standard errors and predict held-out data
to the noise floor, where the Coulomb-only model cannot; the identified arm simulates that friction
(spatial.joint_friction), checked against the closed form."""
import json

import identify_synth as S
import numpy as np
import pytest

import diffforce as df
from diffforce import _io
from diffforce.physics import spatial

pytest.importorskip("mujoco")
pytestmark = pytest.mark.slow

STRIBECK, SPEED = (0.6, 0.45, 0.3), 0.05  # the excess: 1.5-2 times the Coulomb level
# the differentiator narrow enough to follow a velocity reversal, where the Stribeck term lives
SMOOTHING = dict(window=0.02, degree=3)
NOISE = np.sqrt(0.05 ** 2 + 0.01 ** 2 / 12)  # the torque noise and quantisation of degrade()


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("stribeck")
    (folder / "arm3.urdf").write_text(S.arm_urdf())
    truth = S.arm_urdf(S.true_links(), damping=S.TRUE_DAMPING)
    for name, seed in (("train.csv", 0), ("valid.csv", 5)):
        log = S.simulate(truth, duration=8.0, seed=seed, stribeck=STRIBECK, stribeck_speed=SPEED, substeps=10)
        _io.write_csv(folder / name, S.columns(S.degrade(log, seed=seed)))
    fit = lambda out, **kw: df.identify(folder / "arm3.urdf", [folder / "train.csv"], [folder / "valid.csv"],
                                        folder / out, armature=0.0, **SMOOTHING, **kw)
    return folder, fit("stribeck", friction="stribeck"), fit("coulomb")


def test_recovers_the_stribeck_excess_and_its_speed(logs):
    _, result, _ = logs
    values, se = result["values"], result["standard_errors"]
    for j in range(3):
        for key, true in (("stribeck", STRIBECK[j]), ("friction", S.TRUE_FRICTION[j]), ("damping", S.TRUE_DAMPING[j])):
            name = f"{key}_{j + 1}"
            assert abs(values[name] - true) < 4 * se[name], (name, values[name], true, se[name])
    speed = result["stribeck_speed"]
    assert abs(speed["value"] - SPEED) < 4 * speed["standard_error"] and speed["standard_error"] < 0.3 * SPEED, speed
    assert not speed["at_bound"] and result["arm"].stribeck_speed == pytest.approx(speed["value"])


def test_stribeck_model_predicts_held_out_data_better_than_coulomb(logs):
    _, stribeck, coulomb = logs
    ours = np.asarray(stribeck["identified"]["validation"]["rms_tau"])
    theirs = np.asarray(coulomb["identified"]["validation"]["rms_tau"])
    # the floor here is the torque noise plus the narrow differentiator's q̈ noise times the inertia
    assert np.all(ours < 2 * NOISE), ours
    assert np.all(theirs > 1.2 * ours), (theirs, ours)


def test_written_parameters_load_back_as_the_identified_friction(logs):
    folder, result, _ = logs
    text = (folder / "stribeck" / "parameters.toml").read_text()
    import tomllib
    table = tomllib.loads(text)
    arm = result["arm"]
    assert table["stribeck_speed"] == pytest.approx(float(arm.stribeck_speed))
    for j in range(3):
        assert table[f"stribeck_{j + 1}"] == pytest.approx(result["values"][f"stribeck_{j + 1}"])
    saved = json.loads((folder / "stribeck" / "result.json").read_text())
    assert saved["stribeck_speed"]["method"] == "profile likelihood"
    # the arm the simulator runs has that friction: the closed form at a few speeds
    dq = np.array([0.0, 0.02, -0.3])
    level = np.asarray(arm.friction) + np.asarray(arm.stribeck) * np.exp(-(dq / float(arm.stribeck_speed)) ** 2)
    expected = np.asarray(arm.damping) * dq + level * np.tanh(dq / float(arm.slip_speed))
    np.testing.assert_allclose(spatial.joint_friction(arm, dq), expected, rtol=1e-12, atol=1e-15)


def test_a_fixed_speed_and_bad_friction_options(logs, tmp_path):
    folder, _, _ = logs
    fixed = df.identify(folder / "arm3.urdf", [folder / "train.csv"], armature=0.0, friction="stribeck",
                        stribeck_speed=SPEED, **SMOOTHING)
    assert fixed["stribeck_speed"] == dict(value=SPEED, standard_error=0.0, method="fixed by the config")
    with pytest.raises(df.InputError, match="friction"):
        df.identify(folder / "arm3.urdf", [folder / "train.csv"], friction="sigmoidal")
    with pytest.raises(df.InputError, match="stribeck_speed"):
        df.identify(folder / "arm3.urdf", [folder / "train.csv"], friction="stribeck", stribeck_speed=-1.0)
