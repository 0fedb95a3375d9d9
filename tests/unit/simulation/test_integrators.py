"""Integrators, sub-steps and the sampled controller's delay line, against theory and an independent model."""
import jax
import numpy as np
import oracle as ref
import pytest

import diffforce as df
from diffforce.physics.vec import Vec2
from diffforce.simulation.planar_system import controlled

R1, R2 = -5 + np.sqrt(15), -5 - np.sqrt(15)


def exact_v(t):
    """docs/spec.md §4: hybrid control with gains 10 and an exact model, v(t) = sin t - e(t)."""
    return np.sin(t) - (np.exp(R1 * t) - np.exp(R2 * t)) / (R1 - R2)


@pytest.mark.slow
@pytest.mark.parametrize("integrator,order", [("rk4", 4), ("semi_implicit_euler", 1)])
def test_each_integrator_converges_at_its_order(integrator, order):
    # diffrax's test_ode_order: the slope of log-error against log-step. The wall with a two-sided
    # spring keeps the closed loop smooth (no contact kink), so the theory's order applies.
    dts = np.array([0.016, 0.008, 0.004, 0.002]) if integrator == "rk4" else np.array([0.002, 0.001, 0.0005, 0.00025])
    errors = []
    for dt in dts:
        scn = df.scenario("hybrid_wall", integrator=integrator, spring="two_sided")
        scn = scn.replace(dt=np.float64(dt), steps=int(round(2.0 / dt)))
        traj = df.simulate(scn)
        errors.append(np.max(np.abs(np.asarray(traj["v"]) - exact_v(np.asarray(traj["t"])))))
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert abs(slope - order) < 0.3, (slope, errors)


@pytest.mark.slow
def test_substeps_equal_a_finer_period():
    coarse = df.scenario("stiffness_slanted", substeps=4).replace(steps=500)
    fine = df.scenario("stiffness_slanted").replace(dt=np.float64(0.00025), steps=2000)
    a, b = df.simulate(coarse), df.simulate(fine)
    for k in ("q1", "q2", "dq1", "dq2"):
        np.testing.assert_allclose(np.asarray(a[k]), np.asarray(b[k])[::4], rtol=1e-11, atol=1e-12, err_msg=k)


@pytest.mark.slow
@pytest.mark.parametrize("delay", [1, 3])
def test_the_delay_line_applies_the_torque_of_d_periods_earlier(delay):
    scn = df.scenario("hybrid_slanted", control="sampled", delay=delay).replace(steps=300)
    traj = df.simulate(scn)
    q, dq = Vec2(traj["q1"], traj["q2"]), Vec2(traj["dq1"], traj["dq2"])
    computed = jax.vmap(lambda t, q, dq: controlled(scn, t, q, dq)[0])(traj["t"], q, dq)
    computed = np.stack([np.asarray(computed[0]), np.asarray(computed[1])], axis=1)
    applied = np.stack([np.asarray(traj["tau1"]), np.asarray(traj["tau2"])], axis=1)
    # to rounding (the torque recomputed outside the loop); neighbouring periods differ by ~1e-2 N
    np.testing.assert_allclose(applied[delay:], computed[:-delay], rtol=1e-11, atol=1e-10)
    np.testing.assert_allclose(applied[:delay], np.repeat(computed[:1], delay, axis=0), rtol=1e-11, atol=1e-10)  # the initial fill
    assert np.min(np.abs(np.diff(computed[:, 1]))[:50]) > 1e-6


@pytest.mark.slow
def test_delayed_sampled_control_matches_an_independent_model():
    delay, steps, dt = 2, 1500, 1e-3
    scn = df.with_params(df.scenario("hybrid_slanted", control="sampled", delay=delay).replace(steps=steps),
                         k_e=2000.0, k_e_model=1000.0)
    traj = df.simulate(scn)
    system = ref.System("plane", "hybrid", [10.0] * 4, ref.sine(1.0), ref.rise, k_e=2000.0, k_e_model=1000.0)
    y = np.concatenate([np.asarray(scn.q0), np.zeros(2)])
    line = None
    us = []
    for k in range(steps + 1):
        t = k * dt
        tau = system.torque(t, y[:2], y[2:], system.force(y[:2], y[2:]))
        line = [tau] * delay if line is None else line  # filled with the first torque
        applied, line = line[0], line[1:] + [tau]
        us.append(system.h(y[:2]))
        field = lambda yy: np.concatenate([yy[2:], (applied - system.G - system.J(yy[:2]).T @ system.force(yy[:2], yy[2:]))
                                           / system.M])
        k1 = field(y); k2 = field(y + dt / 2 * k1); k3 = field(y + dt / 2 * k2); k4 = field(y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    us = np.array(us)
    np.testing.assert_allclose(np.asarray(traj["u"]), us[:, 0], atol=1e-10)
    np.testing.assert_allclose(np.asarray(traj["v"]), us[:, 1], atol=1e-10)
