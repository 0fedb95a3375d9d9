"""Robust tuning from an identification: a synthetic Panda log identified, then a tuning config's
`[batch] from = "id/result.json"`. The plants must be the identified values ± sigma standard errors
(in log space for a mass) read from result.json (and samples have its covariance), the controller's model the mean."""
import json

import identify_synth as S
import numpy as np
import pytest

import diffforce as df
from diffforce.errors import ConfigError
from diffforce.simulation import robots
from diffforce.simulation.parameters import get_param
from diffforce.studies import identified as plants
from diffforce.studies.config import reader, schema
from diffforce.studies.tuning.loop import task_and_settings

pytestmark = pytest.mark.skipif(not robots.available(), reason="needs example-robot-data")

TUNE = """scenario = "panda_press_table"
duration = 0.02
control = "sampled"
[batch]
from = "id/result.json"
{batch}
[loss]
terms = [{{ kind = "ise", channel = "force" }}]
[tune]
gains = ["kf_p"]
steps = 2
"""


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    folder = tmp_path_factory.mktemp("identified")
    S.panda_logs(folder, samples=2000)
    df.identify(S.PANDA, [folder / "train.csv"], out=folder / "id", end_link="panda_link8", armature=0.0,
                links=["panda_link7"], window=0.05)
    return folder, json.loads((folder / "id" / "result.json").read_text())


def task_of(folder, batch):
    path = folder / "tune.toml"
    path.write_text(TUNE.format(batch=batch))
    return task_and_settings(reader.load(path))[0]


@pytest.mark.slow
def test_plants_are_the_mean_plus_minus_sigma_and_the_model_the_mean(identified):
    folder, result = identified
    v, se = result["values"], result["standard_errors"]
    task = task_of(folder, 'sigma = 2\nparameters = ["mass_7", "friction_2"]')
    m, s = v["panda_link7.mass"], se["panda_link7.mass"]
    f, sf = v["friction_2"], se["friction_2"]
    # a mass must stay > 0: it spreads in log space, mean·exp(±2 se/mean) (to first order mean ± 2 se)
    np.testing.assert_allclose(task.batch["mass_7"], [m, m * np.exp(2 * s / m), m, m * np.exp(-2 * s / m), m], rtol=1e-12)
    np.testing.assert_allclose(task.batch["friction_2"], [f, f, f + 2 * sf, f, f - 2 * sf], rtol=1e-12)
    plants = task.plants(task.initial)
    np.testing.assert_allclose(plants.plant.arm.mass[:, 6], task.batch["mass_7"], rtol=1e-12)
    np.testing.assert_allclose(plants.model.arm.mass[:, 6], m, rtol=1e-12)  # the model stays at the mean
    np.testing.assert_allclose(plants.model.arm.friction[:, 1], f, rtol=1e-12)
    # the mean of what has no name: link 7's centre of mass, plant and model; friction of joint 5 too
    com = [v[f"panda_link7.com_{c}"] for c in "xyz"]
    np.testing.assert_allclose(task.base.plant.arm.com[6], com, rtol=1e-12)
    np.testing.assert_allclose(task.base.model.arm.com[6], com, rtol=1e-12)
    assert float(get_param(task.base, "friction_5_model")) == pytest.approx(v["friction_5"], rel=1e-12)
    # and the identification is near the truth (20 % heavier link 7, friction 0.3 N m)
    assert abs(m - 1.2 * float(robots.panda().mass[6])) < 4 * s and abs(f - 0.3) < 4 * sf


def test_corners_and_samples_from_the_covariance(identified):
    folder, result = identified
    v, se = result["values"], result["standard_errors"]
    task = task_of(folder, 'parameters = ["mass_7", "damping_3"]\ndesign = "corners"')
    m, b = v["panda_link7.mass"], v["damping_3"]
    pairs = {(round(x, 12), round(y, 12)) for x, y in zip(task.batch["mass_7"], task.batch["damping_3"])}
    assert pairs == {(round(m * np.exp(i * se["panda_link7.mass"] / m), 12), round(b + j * se["damping_3"], 12))
                     for i in (-1, 1) for j in (-1, 1)}
    # samples: drawn straight from plants.batch (the tuner checks each plant it is given, one by one)
    spec = schema.identified_batch(dict(sigma=2, samples=4000, seed=3, parameters=["mass_7", "damping_7"], **{"from": "-"}))
    drawn = plants.batch(task.base, result, spec)
    names = result["covariance"]["names"]
    index = [names.index("panda_link7.mass"), names.index("damping_7")]
    expected = 4 * np.asarray(result["covariance"]["matrix"])[np.ix_(index, index)]
    np.testing.assert_allclose(np.mean([drawn["mass_7"], drawn["damping_7"]], axis=1),
                               [v["panda_link7.mass"], v["damping_7"]], atol=0.1 * np.sqrt(np.diag(expected)).max())
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    np.testing.assert_allclose(np.cov(np.stack([drawn["mass_7"], drawn["damping_7"]])) / scale, expected / scale, atol=0.1)


def test_one_line_errors(identified, tmp_path):
    folder, result = identified
    for batch, words in (('parameters = ["mass_9"]', "'mass_9' is not a parameter of scenario"),
                         ('parameters = ["k_e"]', "'k_e' is not identified in this result"),
                         ('sigma = -1', "batch.sigma = -1"),
                         ('k_e = [1.0]', "unknown field `k_e`")):
        with pytest.raises(ConfigError, match=words) as err:
            task_of(folder, batch)
        assert "\n" not in str(err.value)
    (folder / "tune.toml").write_text(TUNE.format(batch="").replace("id/result.json", "nowhere/result.json"))
    with pytest.raises(ConfigError, match="nowhere/result.json': no such file"):
        task_and_settings(reader.load(folder / "tune.toml"))
    other = tmp_path / "id"
    other.mkdir()
    (other / "result.json").write_text(json.dumps({**result, "joints": ["j1", "j2", "j3"], "links": ["l1", "l2", "l3"]}))
    (tmp_path / "tune.toml").write_text(TUNE.format(batch=""))
    with pytest.raises(ConfigError, match="has 3 joints .j1, j2, j3.; scenario 'panda_press_table' has 7"):
        task_and_settings(reader.load(tmp_path / "tune.toml"))


@pytest.mark.slow
def test_tunes_over_the_identified_plants(identified):
    folder, result = identified
    path = folder / "tune.toml"
    path.write_text(TUNE.format(batch='sigma = 2\nparameters = ["mass_7"]'))
    tuned = df.tune(path, stability=False)
    assert 1 <= tuned.evaluations <= 3 and np.isfinite(tuned.final.loss)
    assert tuned.task.n_plants == 3
