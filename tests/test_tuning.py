"""Gradients through the rollout, the canonical loss, and the tuner's contracts."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import diffforce as df
from diffforce import config, losses, tuning
import reference_ode as ref

CANONICAL = "tuning/hybrid_slanted_robust.toml"


def short_loss(name, steps=100, spring="one_sided", **fixed):
    base = df.with_params(df.scenario(name, spring=spring).replace(steps=steps), **fixed)
    terms = [losses.tracking("position", 0.01), losses.tracking("force", 0.1)]
    return jax.jit(lambda **p: df.rollout(df.with_params(base, **p), losses.time_average(terms, steps * 1e-3)))


# stiffness_slanted (and stiffness_ellipse below) start on the surface and leave it inside the first RK4 step: the kink of one-sided contact inside a step
# makes the discrete loss non-smooth there, so its derivative check uses the two-sided spring.
@pytest.mark.parametrize("name,spring,params", [
    ("hybrid_slanted", "one_sided", {"kTp": 10.0, "kNv": 10.0, "k_e": 1200.0, "k_e_model": 1000.0}),
    ("stiffness_slanted", "two_sided", {"kp": 10.0, "kv": 10.0, "m1": 1.0, "angle_deg": 45.0}),
])
def test_check_grads_both_modes(name, spring, params):
    loss = short_loss(name, spring=spring)
    keys = list(params)
    f = lambda x: loss(**dict(zip(keys, x)))
    check_grads(f, (jnp.array(list(params.values())),), order=1, modes=["fwd", "rev"], atol=1e-5, rtol=1e-5)


def test_ellipse_axes_gradient_matches_central_differences():
    loss = short_loss("stiffness_ellipse", spring="two_sided")
    f = lambda x: loss(kp=10.0, a=x[0], b=x[1])
    x = jnp.array([2.0, 1.0])
    grad, h = jax.grad(f)(x), 1e-6
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        np.testing.assert_allclose(grad[i], (f(x + e) - f(x - e)) / (2 * h), rtol=1e-5)


def canonical_loss_numpy(gains, k_e):
    """SPEC §5 recomputed with the independent NumPy model: ZOH, one RK4 step per 1 ms period."""
    system = ref.System("plane", "hybrid", gains, ref.sine(1.0), ref.rise, k_e=k_e, k_e_model=1000.0)
    q = np.array([(3 / np.sqrt(2)) / np.sqrt(2), -(3 / np.sqrt(2)) / np.sqrt(2)])
    y, dt, total = np.concatenate([q, np.zeros(2)]), 1e-3, 0.0
    for k in range(6000):
        t = k * dt
        f = system.force(y[:2])
        tau = system.torque(t, y[:2], y[2:], f)
        x = system.h(y[:2])
        total += ((np.sin(t) - x[1]) / 0.01) ** 2 + ((1 - np.exp(-t) - f[0]) / 0.1) ** 2 + 1e-3 * np.sum((tau - system.G) ** 2)
        field = lambda s, yy: np.concatenate([yy[2:], (tau - system.G - system.J(yy[:2]).T @ system.force(yy[:2])) / system.M])
        k1 = field(t, y); k2 = field(t, y + dt / 2 * k1); k3 = field(t, y + dt / 2 * k2); k4 = field(t, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return total / 6000


def test_canonical_loss_is_spec_value_and_independent_recomputation():
    task, _ = tuning.task_from_config(config.load(CANONICAL))
    J = float(task.loss(jnp.log(jnp.full(4, 10.0))))
    assert abs(J - 9.7752) < 5e-5  # SPEC §5: J = 9.7752 at the book gains
    independent = np.mean([canonical_loss_numpy([10.0] * 4, k) for k in (500.0, 1000.0, 2000.0)])
    np.testing.assert_allclose(J, independent, rtol=1e-9)


def test_canonical_gradient_matches_central_differences():
    task, _ = tuning.task_from_config(config.load(CANONICAL))
    theta = jnp.log(jnp.array([30.0, 20.0, 50.0, 8.0]))
    value, grad = jax.jit(tuning.value_and_grad_forward(task.loss))(theta)
    f = jax.jit(task.loss)
    h = 1e-5
    for i in range(4):
        e = jnp.zeros(4).at[i].set(h)
        fd = (f(theta + e) - f(theta - e)) / (2 * h)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-5)
    assert abs(float(value) - float(f(theta))) < 1e-12


def test_gradients_finite_at_contact_onset():
    # Both scenarios start exactly on the surface (d = 0), where max(0, d) has its kink.
    for name, keys in (("stiffness_slanted", ("kp", "kv", "k_e")), ("hybrid_slanted", ("kNp", "kNv", "k_e"))):
        loss = short_loss(name, steps=50)
        f = lambda x: loss(**dict(zip(keys, x)))
        x = jnp.array([10.0, 10.0, 1000.0])
        for grad in (jax.grad(f)(x), jax.jacfwd(f)(x)):
            assert np.all(np.isfinite(np.asarray(grad))), grad


def test_aggregates():
    x = jnp.array([1.0, 5.0, 2.0, 8.0])
    assert float(losses.aggregate(x, "mean")) == 4.0
    assert float(losses.aggregate(x, "max")) == 8.0
    assert float(losses.aggregate(x, "cvar", 0.5)) == 6.5  # mean of the worst half


SMALL = """
task = "small"
scenario = "hybrid_slanted"
duration = 0.5
control = "sampled"
[set]
k_e_model = 1000.0
[batch]
k_e = [800.0, 1200.0]
[loss]
terms = [{ kind = "ise", channel = "position", scale = 0.01 }, { kind = "ise", channel = "force", scale = 0.1 }]
[tune]
gains = ["kTp", "kNp"]
optimizer = "OPT"
learning_rate = LR
steps = 6
checkpoint_every = 2
"""


def small_cfg(tmp_path, opt="adam", lr=0.2):
    path = tmp_path / "small.toml"
    path.write_text(SMALL.replace("OPT", opt).replace("LR", str(lr)))
    return config.load(path)


def test_resume_gives_the_same_result(tmp_path):
    cfg = small_cfg(tmp_path)
    whole = tuning.tune(cfg, tmp_path / "whole", progress=False)
    tuning.tune(cfg, tmp_path / "parts", steps=3, progress=False)  # "killed" after 3 steps
    resumed = tuning.tune(cfg, tmp_path / "parts", resume=True, progress=False)
    assert resumed["final"] == whole["final"]
    assert [h["loss"] for h in resumed["history"]] == [h["loss"] for h in whole["history"]]
    assert whole["final"]["loss"] < whole["initial"]["loss"]
    saved = json.loads((tmp_path / "whole" / "result.json").read_text())
    assert {"task", "initial", "final", "history", "rollouts", "wall_s", "versions"} <= set(saved)


def test_non_finite_steps_are_rejected(tmp_path):
    cfg = small_cfg(tmp_path, opt="sgd", lr=5e4)  # a step of e^(huge) in the gains diverges
    result = tuning.tune(cfg, tmp_path / "bad", progress=False)
    rejected = [h for h in result["history"] if h.get("rejected")]
    assert rejected and rejected[0]["lr_scale"] == 0.5
    assert all(np.isfinite(h["loss"]) for h in result["history"])
    assert all(np.isfinite(result["final"]["gains"][g]) for g in ("kTp", "kNp"))


@pytest.mark.parametrize("change,message", [
    (("scenario", "nope"), "key 'scenario' = 'nope' is not one of"),
    (("duration", "long"), "key 'duration' = 'long' must be float"),
    (("colour", 3), "config: unknown key 'colour'"),
])
def test_malformed_config_names_the_key(tmp_path, change, message):
    cfg = small_cfg(tmp_path)
    cfg[change[0]] = change[1]
    with pytest.raises(config.ConfigError, match=message):
        tuning.task_from_config(cfg)


def test_malformed_nested_keys(tmp_path):
    cfg = small_cfg(tmp_path)
    cfg["tune"]["gains"] = ["kp"]
    with pytest.raises(config.ConfigError, match=r"\[tune\]: gain 'kp' in key 'gains' is not one of kTp"):
        tuning.task_from_config(cfg)
    cfg = small_cfg(tmp_path)
    cfg["loss"]["terms"][0]["kind"] = "ise2"
    with pytest.raises(config.ConfigError, match=r"#1: key 'kind' = 'ise2'"):
        tuning.task_from_config(cfg)
    cfg = small_cfg(tmp_path)
    cfg["batch"]["k_e"] = [1.0, "x"]
    with pytest.raises(config.ConfigError, match=r"\[batch\] k_e"):
        tuning.task_from_config(cfg)
    with pytest.raises(config.ConfigError, match="does not exist"):
        config.load(tmp_path / "missing.toml")


@pytest.mark.parametrize("path", sorted(__import__("pathlib").Path("tuning").glob("*.toml")), ids=str)
def test_every_shipped_config_parses(path):
    task, settings = tuning.task_from_config(config.load(path))
    assert task.n_plants >= 1 and settings["steps"] >= 1
