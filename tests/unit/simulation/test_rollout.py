"""Steady state, the seed's sign erratum, contact laws, batching, recompilation and precision."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce.simulation import rollout as rollouts


@pytest.mark.slow
def test_stiffness_steady_state_force_and_position():
    scn = df.scenario("stiffness_slanted")
    traj = df.simulate(scn)
    kp, ke = 10.0, 1000.0
    expected = kp * ke / (kp + ke) * (2.0 / kp)  # k_p k_e/(k_p + k_e)·(u_d - u_e) = 1.980198 N
    np.testing.assert_allclose(float(traj["f_n"][-1]), expected, rtol=1e-4)
    np.testing.assert_allclose(float(traj["v"][-1]), 3.0, atol=1e-4)


def test_flight_phase_and_impact_of_one_sided_contact():
    traj = df.simulate(df.scenario("stiffness_slanted"))
    t, f = np.asarray(traj["t"]), np.asarray(traj["f_n"])
    in_flight = (t > 0.002) & (t < 0.47)
    assert np.all(f[in_flight] == 0.0)  # the 20 N tangential pull lifts the end effector off
    k = np.argmax(f)
    assert abs(t[k] - 0.540) < 2e-3 and abs(f[k] - 7.33) < 0.01  # docs/spec.md §1.3


@pytest.mark.slow
def test_two_sided_spring_pulls():
    traj = df.simulate(df.scenario("stiffness_slanted", spring="two_sided"))
    k = np.argmin(np.asarray(traj["f_n"]))
    assert abs(float(traj["f_n"][k]) + 4.57) < 0.01 and abs(float(traj["t"][k]) - 0.092) < 2e-3


@pytest.mark.slow
def test_printed_damping_sign_is_unstable_and_table_sign_is_stable():
    # Ex. 9.2-3 eq. (3) prints -K_v d/dt x̃ = +K_v ẋ: the same law with kv -> -kv.
    scn = df.scenario("stiffness_slanted").replace(steps=3000)
    printed = rollouts.rollout(df.with_params(scn, kv=-10.0))  # unchecked on purpose
    table = df.simulate(scn)
    growth = np.abs(np.asarray(printed["v"]) - 3.0)
    assert not np.all(np.isfinite(growth)) or growth[-1] > 1e3 * growth[0]
    assert abs(float(table["v"][-1]) - 3.0) < 0.1 and np.all(np.diff(np.asarray(table["v"])) <= 1e-9)  # converging


def assert_vmap_equals_loop(base, key, values, channel):
    batched = jax.jit(jax.vmap(lambda x: df.rollout(df.with_params(base, **{key: x}))))(jnp.array(values))
    for i, x in enumerate(values):
        single = df.simulate(df.with_params(base, **{key: x}))
        np.testing.assert_allclose(batched[channel][i], single[channel], rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_vmap_over_gains_equals_loop():
    assert_vmap_equals_loop(df.scenario("stiffness_slanted").replace(steps=500), "kp", [5.0, 10.0, 40.0], "f_n")


@pytest.mark.slow
def test_vmap_over_surfaces_equals_loop():
    # planes turned by up to 1° about the origin: the start (5 m along the 45° plane) stays within 9 cm of each
    assert_vmap_equals_loop(df.scenario("stiffness_slanted").replace(steps=500), "angle_deg", [44.0, 45.0, 46.0], "v")
    e_base = df.scenario("stiffness_ellipse").replace(steps=300)
    axes = jnp.array([[2.0, 1.0], [2.2, 1.1]])
    batched = jax.jit(jax.vmap(lambda ab: df.rollout(df.with_params(e_base, a=ab[0], b=ab[1]))))(axes)
    for i, (a, b) in enumerate(axes):
        single = df.simulate(df.with_params(e_base, a=float(a), b=float(b)))
        np.testing.assert_allclose(batched["f_n"][i], single["f_n"], rtol=1e-10, atol=1e-12)


def test_new_gain_values_do_not_recompile():
    traces = []

    @jax.jit
    def final_force(scn):
        traces.append(1)
        return df.rollout(scn)["f_n"][-1]

    base = df.scenario("stiffness_slanted").replace(steps=100)
    for kp in (5.0, 10.0, 20.0):
        final_force(df.with_params(base, kp=kp, k_e=800.0 + kp))
    assert len(traces) == 1


@pytest.mark.slow
def test_float32_within_float32_accuracy():
    scn = df.scenario("hybrid_slanted").replace(steps=2000)
    f64 = df.simulate(scn)
    f32 = df.simulate(scn.astype(jnp.float32))
    assert f32["v"].dtype == jnp.float32
    # float32 resolves positions near 2 m to ~2.4e-7 m; over 2000 steps that grows to ~1e-6 m, and
    # f_n = k_e (u - u_e) multiplies it by k_e = 1000 N/m.
    position_tol = 1e-5
    assert np.max(np.abs(np.asarray(f32["v"]) - np.asarray(f64["v"]))) < position_tol
    assert np.max(np.abs(np.asarray(f32["f_n"]) - np.asarray(f64["f_n"]))) < 1000.0 * position_tol


@pytest.mark.slow
def test_sampled_control_and_delay_run_and_differ():
    scn = df.scenario("hybrid_slanted").replace(steps=2000)
    cont = df.simulate(scn)
    zoh = df.simulate(scn.replace(control="sampled"))
    delayed = df.simulate(scn.replace(control="sampled", delay=2))
    # A zero-order hold at 1 ms perturbs the exact-model solution by O(dt); a 2 ms delay more.
    e_zoh = np.max(np.abs(np.asarray(zoh["f_n"]) - np.asarray(cont["f_n"])))
    e_del = np.max(np.abs(np.asarray(delayed["f_n"]) - np.asarray(cont["f_n"])))
    assert 0 < e_zoh < e_del < 0.5


@pytest.mark.slow
def test_semi_implicit_euler_converges_to_rk4():
    scn = df.scenario("hybrid_wall").replace(steps=1000)
    rk4 = df.simulate(scn)
    errors = []
    for sub in (1, 4):
        euler = df.simulate(scn.replace(integrator="semi_implicit_euler", substeps=sub))
        errors.append(np.max(np.abs(np.asarray(euler["v"]) - np.asarray(rk4["v"]))))
    assert errors[1] < errors[0] / 3  # first order: 4x smaller steps, ~4x smaller error
