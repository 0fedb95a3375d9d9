"""Real sensors and actuators (physics/sensors.py): ideal settings reduce to the ideal loop, the
pipeline agrees with a NumPy re-implementation of its equations, a fixed seed is reproducible bit
for bit, the torque-rate limit holds in a rollout, the options read from and write to scenario
files, and the gradient of an expected loss over 16 noise seeds matches central differences of the
same expectation (common random numbers)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce.physics import sensors

pytest.importorskip("cmeel")


@pytest.fixture(scope="module")
def press():
    df.configure()
    return df.scenario("panda_press_table", duration=0.1, control="sampled")


def test_ideal_sensors_are_the_ideal_loop(press):
    ideal, same = df.simulate(press), df.simulate(press.replace(sensors=sensors.sensors()))
    for k in ideal:
        np.testing.assert_allclose(np.asarray(same[k]), np.asarray(ideal[k]), rtol=0, atol=1e-12, err_msg=k)


def test_the_pipeline_against_numpy():
    """Bias, first-order low-pass and delay of the wrist force, and the torque-rate limit, step by
    step against the published equations; the noise's own draws are checked for their statistics."""
    dt, cutoff, delay, rate = 1e-3, 40.0, 3, 200.0
    s = sensors.sensors(force_bias=(0.5, -0.2, 1.0), force_cutoff=cutoff, force_delay=delay, torque_rate=rate)
    rng = np.random.default_rng(0)
    forces, commands = rng.normal(size=(50, 3)) * 10, rng.normal(size=(50, 2)) * 5
    memory = sensors.initial(s, jnp.asarray(forces[0]), jnp.asarray(commands[0]))
    alpha = 1 - np.exp(-2 * np.pi * cutoff * dt)
    y, line, tau = forces[0].copy(), [forces[0].copy()] * delay, commands[0].copy()
    for f, c in zip(forces, commands):
        seen, _, memory = sensors.read(s, memory, jnp.asarray(f), jnp.zeros(2), dt, 0)
        applied, memory = sensors.actuate(s, memory, jnp.asarray(c), dt)
        y = y + alpha * (f + np.array([0.5, -0.2, 1.0]) - y)
        line.append(y.copy())
        expected = line.pop(0)
        tau = tau + np.clip(c - tau, -rate * dt, rate * dt)
        np.testing.assert_allclose(np.asarray(seen), expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(applied), tau, rtol=1e-12, atol=1e-12)
    noisy = sensors.sensors(force_noise=2.0, velocity_noise=0.1, seed=7)
    memory = sensors.initial(noisy, jnp.zeros(3), jnp.zeros(2))
    draws = []
    for k in range(2000):
        f, v, memory = sensors.read(noisy, memory, jnp.zeros(3), jnp.zeros(2), dt, k)
        draws.append(np.concatenate([np.asarray(f) / 2.0, np.asarray(v) / 0.1]))
    draws = np.asarray(draws)  # unit normal, independent across axes and periods
    assert abs(draws.mean()) < 0.05 and abs(draws.std() - 1) < 0.05
    assert abs(np.corrcoef(draws[:-1, 0], draws[1:, 0])[0, 1]) < 0.1 and abs(np.corrcoef(draws[:, 0], draws[:, 3])[0, 1]) < 0.1


def test_quantisation_and_its_straight_through_derivative():
    s = sensors.sensors(velocity_quantum=0.01)
    memory = sensors.initial(s, jnp.zeros(3), jnp.zeros(2))
    v = lambda dq: sensors.read(s, memory, jnp.zeros(3), dq, 1e-3, 0)[1]
    np.testing.assert_allclose(v(jnp.array([0.0149, -0.0251])), [0.01, -0.03], atol=1e-15)
    np.testing.assert_allclose(jax.jacfwd(v)(jnp.array([0.0149, -0.0251])), np.eye(2))


@pytest.mark.slow
def test_a_noisy_rollout_is_reproducible_and_the_rate_limit_holds(press):
    rate = 50.0  # N m/s: binds against the velocity noise times the damping
    noisy = press.replace(sensors=sensors.sensors(force_noise=0.5, force_cutoff=100.0, force_delay=2,
                                                  velocity_noise=1e-3, torque_rate=rate, seed=3))
    a, b = df.simulate(noisy), df.simulate(noisy)
    assert all(np.array_equal(np.asarray(a[k]), np.asarray(b[k]), equal_nan=True) for k in a)
    other = df.simulate(df.with_params(noisy, seed=4))
    assert not np.array_equal(np.asarray(other["tau1"]), np.asarray(a["tau1"]))
    tau = np.stack([np.asarray(a[f"tau_cmd{i + 1}"]) for i in range(7)], 1)
    assert np.max(np.abs(np.diff(tau, axis=0))) <= rate * 1e-3 * (1 + 1e-9) + 1e-12
    assert np.max(np.abs(np.diff(tau, axis=0))) > 0.5 * rate * 1e-3  # it binds


def test_options_in_scenario_files_and_their_errors(press, tmp_path):
    noisy = press.replace(sensors=sensors.sensors(force_noise=0.5, force_cutoff=100.0, force_delay=2, torque_rate=1e3, seed=3))
    back = df.scenario(str(noisy.to_file(tmp_path / "noisy.toml")))
    assert back.sensors.force_delay == 2 and float(back.sensors.seed) == 3 and float(back.sensors.force_cutoff) == 100.0
    with pytest.raises(df.InputError, match=r"force_noise=-1.0 is invalid: must be >= 0"):
        df.simulate(df.with_params(noisy, force_noise=-1.0))
    with pytest.raises(df.InputError, match=r"seed=1.5 is invalid: must be a whole number"):
        df.simulate(df.with_params(noisy, seed=1.5))
    with pytest.raises(df.InputError, match='sensors need control="sampled"'):
        df.simulate(noisy.replace(control="continuous"))
    with pytest.raises(df.InputError, match="force_delay"):
        sensors.sensors(force_delay=-1)
    with pytest.raises(df.InputError, match="robot"):
        df.simulate(df.scenario("stiffness_slanted", duration=0.01, control="sampled").replace(sensors=sensors.sensors()))
    text = (tmp_path / "noisy.toml").read_text().replace('control = "sampled"', 'control = "continuous"')
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(df.InputError, match=r"\[sensors\] needs"):
        df.scenario(str(tmp_path / "bad.toml"))


@pytest.mark.slow
def test_gradient_of_the_expected_loss_over_seeds_matches_central_differences(press):
    """E over 16 seeds of the force tracking loss, as a function of the normal stiffness gain: the
    same 16 seeds at every gain (common random numbers), so the expectation is a smooth function
    of the gain and its gradient, vmapped over seeds, is what central differences give."""
    from diffforce.analysis import losses
    table = float(press.plant.surface.offset)  # moved up to the tip: pressing from the start
    base = df.with_params(press, offset=table + 0.0505).replace(
        steps=40, sensors=sensors.sensors(force_noise=0.5, force_cutoff=200.0, velocity_noise=1e-3))
    term = losses.time_average([losses.tracking("force", scale=1.0)], 0.04)
    gain = next(f.name for f in base.gains.fields() if f.name in ("k_n", "kp_n", "k_f"))
    seeds = jnp.arange(16.0)

    def expected(g):
        one = lambda seed: df.rollout(df.with_params(base, **{gain: g, "seed": seed}), term)
        return jnp.mean(jax.vmap(one)(seeds))
    g0 = float(df.get_param(base, gain))
    value, grad = jax.jit(jax.value_and_grad(expected))(g0)
    h = 1e-4 * abs(g0)
    f = jax.jit(expected)
    fd = (float(f(g0 + h)) - float(f(g0 - h))) / (2 * h)
    assert np.isfinite(float(value)) and abs(float(grad) - fd) <= 1e-5 * abs(fd) + 1e-12, (float(grad), fd)
