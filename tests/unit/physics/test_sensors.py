"""Real sensors and actuators (physics/sensors.py): ideal settings reduce to the ideal loop, the
pipeline agrees with a NumPy re-implementation of its equations, a fixed seed is reproducible bit
for bit, the torque-rate limit holds in a rollout, the options read from and write to scenario
files, and the gradient of an expected loss over 16 noise seeds matches central differences of the
same expectation (common random numbers)."""
import dataclasses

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


@pytest.mark.slow
def test_ideal_sensors_are_the_ideal_loop(press):
    ideal, same = df.simulate(press), df.simulate(press.replace(sensors=sensors.sensors()))
    for k in ideal:
        np.testing.assert_allclose(np.asarray(same[k]), np.asarray(ideal[k]), rtol=0, atol=1e-12, err_msg=k)


def _start(s, force0=np.zeros(3), q0=np.zeros(2), dq0=np.zeros(2), tau0=np.zeros(2), dt=1e-3):
    return sensors.initial(s, *map(jnp.asarray, (force0, q0, dq0, tau0)), dt)


def _period(s, dt=1e-3):
    """One period of the sensors and actuators, compiled: (memory, force, q, q̇, command, k) ->
    (measured force, q, q̇, the torque the joints get, memory)."""
    def period(memory, force, q, dq, command, k):
        f, q_m, dq_m, memory = sensors.read(s, memory, force, q, dq, dt, k)
        tau, memory = sensors.actuate(s, memory, command, dt, k)
        return f, q_m, dq_m, tau, memory
    return jax.jit(period)


@pytest.mark.slow
def test_the_pipeline_against_numpy():
    """Bias, first-order low-pass and delay of the wrist force, and the torque-rate limit, step by
    step against the published equations; the noise's own draws are checked for their statistics."""
    dt, cutoff, delay, rate = 1e-3, 40.0, 3, 200.0
    bias = np.array([0.5, -0.2, 1.0])
    s = sensors.sensors(force_bias=bias, force_cutoff=cutoff, force_delay=delay, torque_rate=rate)
    rng = np.random.default_rng(0)
    forces, commands = rng.normal(size=(50, 3)) * 10, rng.normal(size=(50, 2)) * 5
    memory = _start(s, forces[0], tau0=commands[0])
    alpha = 1 - np.exp(-2 * np.pi * cutoff * dt)
    y, tau = forces[0] + bias, commands[0].copy()  # settled at the first (noiseless) reading
    line = [y.copy()] * delay
    period = _period(s, dt)
    for k, (f, c) in enumerate(zip(forces, commands)):
        seen, _, _, applied, memory = period(memory, jnp.asarray(f), jnp.zeros(2), jnp.zeros(2), jnp.asarray(c), k)
        y = y + alpha * (f + bias - y)
        line.append(y.copy())
        expected = line.pop(0)
        tau = tau + np.clip(c - tau, -rate * dt, rate * dt)
        np.testing.assert_allclose(np.asarray(seen), expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(applied), tau, rtol=1e-12, atol=1e-12)
    noisy = sensors.sensors(force_noise=2.0, velocity_noise=0.1, torque_noise=0.3, seed=7)
    memory = _start(noisy)  # no filter, delay or limit: each period's outputs are its draws alone
    f, _, v, t, _ = jax.vmap(_period(noisy, dt), (None, None, None, None, None, 0))(
        memory, jnp.zeros(3), jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), jnp.arange(2000))
    draws = np.concatenate([np.asarray(f) / 2.0, np.asarray(v) / 0.1, np.asarray(t) / 0.3], axis=1)
    # unit normal, independent across axes, channels and periods
    assert abs(draws.mean()) < 0.05 and abs(draws.std() - 1) < 0.05
    correlation = np.corrcoef(draws.T)
    assert np.max(np.abs(correlation - np.eye(7))) < 0.1
    assert abs(np.corrcoef(draws[:-1, 0], draws[1:, 0])[0, 1]) < 0.1


def test_second_order_low_pass_at_its_own_rate_against_scipy():
    """A second-order Butterworth at 30 Hz in a sensor sampling at 250 Hz under a 1 kHz controller:
    scipy.signal.lfilter of butter(2, 30, fs=250) on the readings the sensor takes (every 4th
    period), held in between, from the filter's settled state at the first reading."""
    signal = pytest.importorskip("scipy.signal")
    dt, rate, cutoff = 1e-3, 250.0, 30.0
    s = sensors.sensors(force_cutoff=cutoff, force_order=2, force_rate=rate)
    rng = np.random.default_rng(1)
    forces = np.cumsum(rng.normal(size=(200, 3)), axis=0)
    memory = _start(s, forces[0])
    period = _period(s, dt)
    seen = []
    for k, f in enumerate(forces):
        out, _, _, _, memory = period(memory, jnp.asarray(f), jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), k)
        seen.append(np.asarray(out))
    b, a = signal.butter(2, cutoff, fs=rate)
    taken = forces[::4]
    zi = signal.lfilter_zi(b, a)[:, None] * taken[0]
    expected = signal.lfilter(b, a, taken, axis=0, zi=zi)[0]
    np.testing.assert_allclose(np.asarray(seen), np.repeat(expected, 4, axis=0), rtol=1e-10, atol=1e-10)
    with pytest.raises(df.InputError, match=r"force_cutoff=130.0 Hz is invalid: .* Nyquist frequency, 125 Hz"):
        sensors.check(s.replace(force_cutoff=jnp.asarray(130.0)), 1e-3)


def test_velocity_from_filtered_encoder_differences_and_the_drives_against_numpy():
    """Encoders at 1e-4 rad, differences through a 50 Hz low-pass; the command through the rate
    limit, the drives' 0.05 N m resolution and their 80 Hz bandwidth: step by step in NumPy."""
    dt, quantum, cutoff, rate, resolution, bandwidth = 1e-3, 1e-4, 50.0, 500.0, 0.05, 80.0
    s = sensors.sensors(position_quantum=quantum, velocity_cutoff=cutoff, torque_rate=rate, torque_quantum=resolution,
                        torque_bandwidth=bandwidth)
    t = np.arange(300) * dt
    q = np.stack([0.3 * np.sin(2 * np.pi * 2 * t), 0.1 * t ** 2], 1)
    dq0 = np.array([0.3 * 2 * np.pi * 2, 0.0])
    commands = np.stack([5 * np.sin(2 * np.pi * 10 * t), np.where(t > 0.1, 3.0, 0.0)], 1)
    memory = _start(s, q0=q[0], dq0=dq0, tau0=commands[0])
    Q = lambda x, step: np.round(x / step) * step
    a_v, a_t = 1 - np.exp(-2 * np.pi * cutoff * dt), 1 - np.exp(-2 * np.pi * bandwidth * dt)
    last, v, commanded, lagged = Q(q[0] - dq0 * dt, quantum), dq0.copy(), commands[0].copy(), commands[0].copy()
    period = _period(s, dt)
    for k in range(len(t)):
        _, q_m, dq_m, tau, memory = period(memory, jnp.zeros(3), jnp.asarray(q[k]), jnp.zeros(2), jnp.asarray(commands[k]), k)
        now = Q(q[k], quantum)
        v = v + a_v * ((now - last) / dt - v)
        last = now
        commanded = commanded + np.clip(commands[k] - commanded, -rate * dt, rate * dt)
        lagged = lagged + a_t * (Q(commanded, resolution) - lagged)
        np.testing.assert_allclose(np.asarray(q_m), now, rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.asarray(dq_m), v, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(tau), lagged, rtol=1e-10, atol=1e-12)
    # the estimate follows the true velocity with the filter's lag: within 10 % of its amplitude
    true = 0.3 * 2 * np.pi * 2 * np.cos(2 * np.pi * 2 * t[-1])
    assert abs(v[0] - true) < 0.1 * 0.3 * 2 * np.pi * 2


@pytest.mark.slow
def test_quantisation_and_its_straight_through_derivative():
    s = sensors.sensors(velocity_quantum=0.01)
    memory = _start(s)
    v = lambda dq: sensors.read(s, memory, jnp.zeros(3), jnp.zeros(2), dq, 1e-3, 0)[2]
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
    assert back.sensors.control_jitter is None and back.sensors.force_order == 1
    real = noisy.replace(sensors=sensors.sensors(force_cutoff=100.0, force_order=2, force_rate=500.0, position_quantum=1e-5,
                                                 velocity_cutoff=80.0, torque_quantum=0.01, torque_bandwidth=300.0,
                                                 torque_noise=0.05, control_jitter=2e-4, seed=9))
    again = df.scenario(str(real.to_file(tmp_path / "real.toml"))).sensors
    for field in dataclasses.fields(again):
        np.testing.assert_array_equal(np.asarray(getattr(again, field.name)), np.asarray(getattr(real.sensors, field.name)),
                                      err_msg=field.name)
    with pytest.raises(df.InputError, match=r"force_order=3"):
        sensors.sensors(force_order=3)
    with pytest.raises(df.InputError, match=r"torque_bandwidth=-5.0 is invalid: must be >= 0"):
        df.simulate(df.with_params(real, torque_bandwidth=-5.0))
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


CARTESIAN_JITTER = """
[robot]
urdf = "cartesian.urdf"
q0 = [0.1, -0.05]
gravity = [0.0, 0.0, -9.81]  # across both joints: they move in the horizontal plane

[surface]
type = "table"
clearance = 0.5
k_e = 20000.0

[controller]
law = "joint_pd"
control = "sampled"

[controller.gains]
kp = [400.0, 300.0]
kd = [20.0, 15.0]

[reference]
home = [0.0, 0.0]

[horizon]
duration = 0.2
dt = 0.002

[sensors]
control_jitter = {jitter}
seed = 5
"""


@pytest.mark.slow
def test_control_jitter_against_the_exact_piecewise_constant_motion(tmp_path):
    """The seed's Cartesian arm (two horizontal prismatic joints, M = diag(m1 + m2, m1), no gravity
    along them) under joint PD with each command δ_k late: every period is the previous command for
    δ_k, then the new one, and under constant torque the motion is exact (q += v h + a h²/2), so
    the rollout must agree with that closed form to round-off; jitter 0 is the ideal loop."""
    from planar_urdf import planar_urdf
    (tmp_path / "cartesian.urdf").write_text(planar_urdf("cartesian", m1=1.5, m2=0.5))
    (tmp_path / "jitter.toml").write_text(CARTESIAN_JITTER.format(jitter=1.5e-3))
    (tmp_path / "none.toml").write_text(CARTESIAN_JITTER.format(jitter=0.0))
    scn = df.scenario(str(tmp_path / "jitter.toml"))
    traj = df.simulate(scn)
    q = np.stack([np.asarray(traj["q1"]), np.asarray(traj["q2"])], 1)
    dt, kp, kd, mass = 0.002, np.array([400.0, 300.0]), np.array([20.0, 15.0]), np.array([2.0, 1.5])
    x, v, before = np.array([0.1, -0.05]), np.zeros(2), None
    expected = [x.copy()]
    for k in range(scn.steps):
        tau = -kp * x - kd * v
        before = tau if before is None else before
        late = float(sensors.lateness(scn.sensors, k, dt))
        assert 0.0 <= late <= 1.5e-3
        for torque, h in ((before, late), (tau, dt - late)):
            a = torque / mass
            x, v = x + v * h + a * h * h / 2, v + a * h
        before = tau
        expected.append(x.copy())
    np.testing.assert_allclose(q, np.asarray(expected), rtol=0, atol=1e-12)
    lates = np.array([float(sensors.lateness(scn.sensors, k, dt)) for k in range(400)])
    assert abs(lates.mean() - 0.75e-3) < 0.1e-3 and lates.min() < 0.1e-3 and lates.max() > 1.4e-3  # uniform on [0, J]
    ideal = df.simulate(df.scenario(str(tmp_path / "none.toml")).replace(sensors=None))
    none = df.simulate(df.scenario(str(tmp_path / "none.toml")))
    for k in ("q1", "q2", "dq1", "dq2"):
        np.testing.assert_allclose(np.asarray(none[k]), np.asarray(ideal[k]), rtol=0, atol=1e-12)
        assert not np.allclose(np.asarray(traj[k]), np.asarray(ideal[k]), atol=1e-6)
    with pytest.raises(df.InputError, match=r"control_jitter=0.003 s is invalid: must be <= dt"):
        df.simulate(df.with_params(scn, control_jitter=3e-3))
    assert "control_jitter" not in df.parameter_names(df.scenario(str(tmp_path / "none.toml")).replace(
        sensors=sensors.sensors()))
