"""An identification's result.json as untrusted input (issue 50, class 3): decoded against its
schema and checked whole when a tuning reads it, each fault one line naming the file, the key and
the rule; and the batch's spread kept inside each parameter's valid range (log space for what must
stay > 0), against the closed forms of a log-normal."""
import json
import math

import numpy as np
import pytest

from diffforce.errors import ConfigError
from diffforce.simulation import robots
from diffforce.studies import identified as plants
from diffforce.studies.config import schema


def result(**changes) -> dict:
    """A small result.json of the shape diffforce writes: link 2's mass, two joints' friction."""
    r = {"robot": "arm", "joints": ["j1", "j2"], "links": ["l1", "l2"],
         "values": {"l2.mass": 1.5, "friction_1": 0.2, "friction_2": 0.1, "offset_1": -0.3},
         "standard_errors": {"l2.mass": 0.1, "friction_1": 0.02, "friction_2": None, "offset_1": 0.01},
         "prior_values": {"l2.mass": 1.2, "friction_1": 0.0, "friction_2": 0.0, "offset_1": 0.0},
         "covariance": {"names": ["l2.mass", "friction_1"], "matrix": [[0.01, 0.001], [0.001, 0.0004]]},
         "noise_tau": [0.05, 0.05]}
    for path, value in changes.items():
        node = r
        *parents, last = path.split("__")
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value
    return r


def read(tmp_path, r):
    path = tmp_path / "result.json"
    path.write_text(json.dumps(r) if not isinstance(r, str) else r)
    return plants.read(path)


def test_what_diffforce_writes_is_read(tmp_path):
    assert read(tmp_path, result())["values"]["l2.mass"] == 1.5  # a null standard error included


@pytest.mark.parametrize("change,said", [
    (dict(values__friction_1=None), r"key values.friction_1 = None: Expected `float`, got `null`"),
    (dict(values__friction_1="0.2"), r"key values.friction_1 = '0.2': Expected `float`, got `str`"),
    (dict(standard_errors__friction_1="big"), r"key standard_errors.friction_1 = 'big': Expected `float \| null`"),
    (dict(standard_errors__friction_1=-0.02), r"key standard_errors.friction_1 = -0.02: must be finite and >= 0"),
    (dict(standard_errors__friction_9=0.1), r"key standard_errors.friction_9: no identified value of that name"),
    (dict(covariance__matrix=[[0.01, 0.001]]), r"key covariance.matrix: must be 2 x 2"),
    (dict(covariance__matrix=[[0.01, 0.001, 0.0], [0.001, 0.0004, 0.0]]), r"key covariance.matrix: must be 2 x 2"),
    (dict(covariance__matrix=[[0.01, 0.002], [0.001, 0.0004]]), r"key covariance.matrix: must be symmetric"),
    (dict(covariance__matrix=[[0.01, 0.1], [0.1, 0.0004]]), r"not positive semi-definite \(its smallest eigenvalue is -0.09"),
    (dict(covariance__names=["l2.mass", "l9.mass"]), r"key covariance.names: 'l9.mass' is no identified value"),
    (dict(joints="j1"), r"key joints = 'j1': Expected `array`, got `str`"),
])
def test_a_damaged_result_is_named_by_its_key(tmp_path, change, said):
    r = result(**change)
    with pytest.raises(ConfigError, match=said) as err:
        read(tmp_path, r)
    assert str(err.value).startswith(f"[batch] from = '{tmp_path / 'result.json'}': ") and "\n" not in str(err.value)


@pytest.mark.parametrize("values,said", [
    ({"l2.mass": 1e30}, r"key values.l2.mass = 1e\+30: beyond 100 times the prior's 1.2"),
    ({"l2.mass": -1.5}, r"key values.l2.mass = -1.5: must be > 0"),
    ({"l2.mass": 0.0}, r"key values.l2.mass = 0.0: must be > 0"),
    ({"friction_1": -0.2}, r"key values.friction_1 = -0.2: must be >= 0"),
    ({"offset_1": 250.0}, r"key values.offset_1 = 250.0: beyond 100 times the prior's 0.0"),
    ({"friction_1": math.nan}, r"key values.friction_1 = nan: must be finite"),  # Python's json writes NaN
])
def test_an_implausible_value_is_refused(tmp_path, values, said):
    r = result()
    r["values"].update(values)
    with pytest.raises(ConfigError, match=said):
        read(tmp_path, r)


def test_a_surface_and_a_stribeck_speed_are_checked_alike(tmp_path):
    good = {"k_e": 2e4, "standard_errors": {"k_e": 300.0}, "covariance": {"names": ["k_e"], "matrix": [[9e4]]}}
    read(tmp_path, {**result(), "surface": good, "stribeck_speed": {"value": 0.05, "standard_error": 0.01}})
    for extra, said in (({"surface": {**good, "k_e": -1.0}}, "key surface.values.k_e = -1.0: must be > 0"),
                        ({"surface": {**good, "covariance": {"names": ["k_e"], "matrix": [[-1.0]]}}},
                         "key surface.covariance.matrix: not positive semi-definite"),
                        ({"stribeck_speed": {"value": 0.0}}, "key values.stribeck_speed = 0.0: must be > 0"),
                        ({"stribeck_speed": {"value": 0.05, "standard_error": -1.0}},
                         "key standard_errors.stribeck_speed = -1.0")):
        with pytest.raises(ConfigError, match=said):
            read(tmp_path, {**result(), **extra})


@pytest.mark.parametrize("text,said", [("{", "not JSON"), ("[1, 2]", "needs the keys joints, links, values"),
                                       ("[" * 100_000 + "]" * 100_000, "not JSON")])
def test_what_is_no_result_is_named(tmp_path, text, said):
    with pytest.raises(ConfigError, match=said):
        read(tmp_path, text)


# ---------------------------------------------------------------------------------------------
# The batch's spread, on the Panda press (its parameter table): slow for the scenario's load

@pytest.fixture(scope="module")
def press():
    if not robots.available():
        pytest.skip("needs example-robot-data")
    import diffforce as df
    df.configure()
    return df.scenario("panda_press_table")


def panda_result(mass=1.8, se=1.0, friction=0.05, se_f=0.1):
    arm = robots.panda()
    return {"joints": list(arm.names), "links": list(arm.links),
            "values": {f"{arm.links[6]}.mass": mass, "friction_2": friction},
            "standard_errors": {f"{arm.links[6]}.mass": se, "friction_2": se_f},
            "covariance": {"names": [f"{arm.links[6]}.mass", "friction_2"], "matrix": [[se**2, 0.0], [0.0, se_f**2]]}}


def spec(**kw):
    return schema.identified_batch({"from": "-", **kw})


@pytest.mark.slow
def test_a_positive_parameter_spreads_in_log_space_and_stays_positive(press):
    # the documented use: sigma = 2 over a link mass of 1.8 kg whose standard error is about 1 kg
    with pytest.warns(UserWarning, match=r"friction_2 at 1 of 5 plants below 0 .* clipped at 0"):
        batch = plants.batch(press, panda_result(), spec(sigma=2, parameters=["mass_7", "friction_2"]))
    m, s = 1.8, 1.0
    np.testing.assert_allclose(batch["mass_7"], [m, m * math.exp(2 * s / m), m, m * math.exp(-2 * s / m), m], rtol=1e-12)
    np.testing.assert_allclose(batch["friction_2"], [0.05, 0.05, 0.25, 0.05, 0.0], rtol=1e-12)
    # every plant passes the scenario's checks (the clipped friction at 0 is a valid plant)
    from diffforce.simulation.validation import check_plants
    check_plants(press, batch, step_size=False)
    corners = plants.batch(press, panda_result(friction=0.5), spec(sigma=1, design="corners", parameters=["mass_7"]))
    np.testing.assert_allclose(sorted(corners["mass_7"]), [m * math.exp(-s / m), m * math.exp(s / m)], rtol=1e-12)


@pytest.mark.slow
def test_samples_of_a_positive_parameter_are_log_normal(press):
    m, s, k = 1.8, 0.5, 2.0
    drawn = plants.batch(press, panda_result(mass=m, se=s), spec(sigma=k, samples=20000, seed=4, parameters=["mass_7"]))
    x = drawn["mass_7"]
    assert np.all(x > 0)
    logs = np.log(x)  # log-normal: the logarithm normal with mean log m and deviation k·s/m
    assert abs(np.mean(logs) - math.log(m)) < 4 * k * s / m / math.sqrt(len(x))
    assert abs(np.std(logs) / (k * s / m) - 1) < 0.03


@pytest.mark.slow
def test_a_null_standard_error_of_a_varied_parameter_is_named(press):
    r = panda_result()
    r["standard_errors"]["friction_2"] = None
    with pytest.raises(ConfigError, match=r"the standard error of 'friction_2' \(friction_2\) is null in the result"):
        plants.batch(press, r, spec(sigma=2))
    assert list(plants.batch(press, r, spec(sigma=2, parameters=["mass_7"]))) == ["mass_7"]  # the others are fine


@pytest.mark.slow
def test_a_value_far_from_the_scenarios_own_is_refused_where_the_file_names_no_prior(press):
    # a file without prior_values: the scenario's URDF is the prior (the Panda's link 7: 1.4955 kg)
    r = panda_result(mass=1e30)
    with pytest.raises(ConfigError, match=r"values.panda_link7.mass = 1e\+30: beyond 100 times scenario "
                                          r"'panda_press_table''s own mass_7 = 1.4955"):
        plants.apply(press, r)
    assert float(plants.apply(press, panda_result(mass=140.0)).plant.arm.mass[6]) == 140.0  # within 100 x: the user's
