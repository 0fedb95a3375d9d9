"""One rule for plant versus model in every command: varying the plant keeps the controller's model
("fixed", the default) unless asked to follow it ("follows"); --set / [set] configure both.

Each study is checked against the scenario built by hand with explicit plant and model values, so
a study that moved the model when it should not (or the reverse) gets different physics and fails.
"""
import tomllib

import jax
import numpy as np
import pytest

import diffforce as df
from diffforce import cli
from diffforce.analysis import metrics, stability
from diffforce.errors import ConfigError, InputError
from diffforce.studies.sweeps import definition as sweep
from diffforce.studies.tuning import task as task_lib

K_E, K_E_MODEL = 2000.0, 1000.0


def base(duration=0.5):
    return df.with_params(df.scenario("hybrid_slanted", duration=duration), k_e_model=K_E_MODEL)


def by_hand(model, duration=0.5):
    """The plant with k_e = K_E and the model the rule says: K_E_MODEL (fixed) or K_E (follows)."""
    return df.with_params(base(duration), k_e=K_E, k_e_model=K_E_MODEL if model == "fixed" else K_E)


def test_vary_keeps_or_moves_the_model_and_an_explicit_model_value_wins():
    scn = base()
    assert float(df.get_param(df.vary(scn, {"k_e": K_E}), "k_e_model")) == K_E_MODEL
    assert float(df.get_param(df.vary(scn, {"k_e": K_E}, "follows"), "k_e_model")) == K_E
    assert float(df.get_param(df.vary(scn, {"k_e": K_E, "k_e_model": 3.0}, "follows"), "k_e_model")) == 3.0
    assert float(df.get_param(df.vary(scn, {"m1": 2.0}), "m1_model")) == 1.0
    # under vmap, as the studies use it
    batch = jax.vmap(lambda ke: df.vary(scn, {"k_e": ke}))(np.array([500.0, 2000.0]))
    np.testing.assert_array_equal(batch.model.contact.k_e, [K_E_MODEL, K_E_MODEL])
    with pytest.raises(InputError, match="model='bogus' is not one of"):
        df.vary(scn, {"k_e": K_E}, "bogus")
    # --set / [set] / with_params configure the scenario: plant and model alike
    assert float(df.get_param(df.with_params(scn, k_e=K_E), "k_e_model")) == K_E


def force_ise(scn):
    return float(df.rollout(scn, metrics.step_metrics("force", metrics.bands(1.0)))["ise"])


TUNE = """
task = "rule"
scenario = "hybrid_slanted"
duration = 0.5
{model}
[set]
k_e_model = 1000.0
[batch]
k_e = [2000.0]
[loss]
terms = [{{ kind = "ise", channel = "force" }}]
[tune]
gains = ["kNp"]
"""

SWEEP = """
scenario = "hybrid_slanted"
duration = 0.5
{model}
[set]
k_e_model = 1000.0
[axes]
k_e = [2000.0]
"""


@pytest.mark.slow
@pytest.mark.parametrize("model", ["fixed", "follows"])
def test_tuning_batch_follows_the_rule(model):
    cfg = tomllib.loads(TUNE.format(model=f'model = "{model}"'))
    task, _ = task_lib.task_from_config(cfg)
    plant = jax.tree.map(lambda x: x[0], task.plants(task.initial))
    assert float(plant.model.contact.k_e) == (K_E_MODEL if model == "fixed" else K_E)
    loss = float(task.loss(task.encode(task.initial)))
    # two programs compiled apart: round-off, which the integral of a small error amplifies to
    # ~6e-12 at XLA's optimisation level 0; the other rule's ISE differs by 36 %
    np.testing.assert_allclose(loss, force_ise(by_hand(model)) / 0.5, rtol=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["fixed", "follows"])
def test_sweep_axes_follow_the_rule(model):
    s = sweep.sweep_from_config(tomllib.loads(SWEEP.format(model=f'model = "{model}"')))
    row = jax.jit(jax.vmap(s.row_metrics))(s.parameters(0, 1))
    expected = metrics.response_metrics(by_hand(model), "force")["ise"]
    np.testing.assert_allclose(row["force_ise"][0], expected, rtol=1e-10)  # as above


def test_the_default_is_fixed_in_every_config():
    cfg = tomllib.loads(TUNE.format(model=""))
    assert task_lib.task_from_config(cfg)[0].model == "fixed"
    assert sweep.sweep_from_config(tomllib.loads(SWEEP.format(model=""))).model == "fixed"
    with pytest.raises(ConfigError, match="key model = 'bogus'"):
        task_lib.task_from_config(tomllib.loads(TUNE.format(model='model = "bogus"')))


@pytest.mark.slow
@pytest.mark.parametrize("model", ["fixed", "follows"])
def test_settling_and_stability_curves_follow_the_rule(model):
    curve = df.settling_curve(base(2.0), "force", np.array([K_E]), "step", model=model)
    expected = metrics.response_metrics(by_hand(model, 2.0), "force")["settling_time"]
    assert np.isfinite(expected)
    np.testing.assert_allclose(curve.t_s[0], expected, rtol=1e-9)  # jvp and plain evaluation round apart
    margins = stability.stability_curve(base(), np.array([K_E]), model)
    np.testing.assert_allclose(margins.margin.value[0], stability.margin(by_hand(model)).value,
                               rtol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("model", ["fixed", "follows"])
def test_commands_take_the_model_rule(tmp_path, capsys, model):
    args = ["hybrid_slanted", "--set", "k_e_model=1000", "--ke", "2000", "--model", model]
    assert cli.main(["stability", *args, "--out", str(tmp_path / "st")]) == 0
    out = capsys.readouterr().out
    margin = float(stability.margin(df.with_params(df.scenario("hybrid_slanted"), k_e=K_E,
                                                   k_e_model=K_E_MODEL if model == "fixed" else K_E)).value)
    assert f"spectral_abscissa from {margin:.4g}" in out
    assert cli.main(["settling", *args, "--channel", "force", "--metric", "step", "--duration", "2", "--out", str(tmp_path / "se")]) == 0
    capsys.readouterr()
    with open(tmp_path / "se" / "settling.csv") as f:
        t_s = float(f.read().splitlines()[1].split(",")[1])
    expected = float(metrics.response_metrics(by_hand(model, 2.0), "force")["settling_time"])
    np.testing.assert_allclose(t_s, expected, rtol=1e-9)
