"""The controllers' memory under sampled control, as docs/spec.md §12.4 states it: updated from the
sample at t_k before the torque held over the period is computed from it."""
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("cmeel")  # example-robot-data's runtime: the robots' URDFs

import diffforce as df  # noqa: E402
from diffforce.control import laws, operational  # noqa: E402
from diffforce.physics import solids, spatial  # noqa: E402


def touching(normal_force):
    return solids.TipContact(jnp.array([0.0, 0.0, normal_force]), jnp.asarray(normal_force), jnp.asarray(1e-3), jnp.zeros(3))


def test_the_force_integral_includes_the_current_samples_error():
    df.configure()
    scn = df.scenario("panda_press_table")
    t, dt = 0.4, float(scn.dt)
    f_d = float(scn.reference.force(jnp.asarray(t)))
    state = laws.initial_state(scn.gains, scn.model, scn.reference, scn.q0, scn.dq0)
    assert float(state) == 0.0
    for f_n, before in ((3.0, 0.0), (12.5, 0.7)):  # I_k = I_(k-1) + (f_d(t_k) - f_n(t_k)) dt in contact
        after = laws.update_state(scn.gains, scn.model, scn.reference, t, scn.q0, scn.dq0, touching(f_n),
                                         jnp.asarray(before), dt)
        np.testing.assert_allclose(float(after), before + (f_d - f_n) * dt, rtol=1e-14)
    # off the surface a negative integral only returns towards zero, a positive one is frozen
    free = solids.TipContact(jnp.zeros(3), jnp.asarray(0.0), jnp.asarray(0.0), jnp.zeros(3))
    assert float(laws.update_state(scn.gains, scn.model, scn.reference, t, scn.q0, scn.dq0, free,
                                          jnp.asarray(-1.0), dt)) == pytest.approx(-1.0 + f_d * dt)
    assert float(laws.update_state(scn.gains, scn.model, scn.reference, t, scn.q0, scn.dq0, free,
                                          jnp.asarray(0.5), dt)) == 0.5


def test_the_admittance_starts_at_the_arms_pose_and_steps_its_ik_from_the_previous_reference():
    df.configure()
    scn = df.scenario("ur5_push_wall")
    g, model, ref, dt = scn.gains, scn.model, scn.reference, float(scn.dt)
    state = laws.initial_state(g, model, ref, scn.q0, scn.dq0)
    assert float(state.h_c) == pytest.approx(float(operational.tool_state(model, ref, scn.q0, scn.dq0).h), abs=1e-15)
    assert float(state.dh_c) == 0.0 and np.array_equal(state.q_c, scn.q0) and not np.any(state.dq_c)
    q_measured = scn.q0 + 0.05  # away from q_c: the IK step must not start from it
    t, f_n = 0.2, 7.0
    new = laws.update_state(g, model, ref, t, q_measured, scn.dq0, touching(f_n), state, dt)
    # semi-implicit Euler of m_a ḧ + d_a ḣ + k_a (h - h_d) = f_n - f_d with the force and references at t
    h_d, f_d = float(ref.height(t)), float(ref.force(t))
    ddh = (f_n - f_d - float(g.d_a) * 0.0 - float(g.k_a) * (float(state.h_c) - h_d)) / float(g.m_a)
    np.testing.assert_allclose(float(new.dh_c), dt * ddh, rtol=1e-12)
    np.testing.assert_allclose(float(new.h_c), float(state.h_c) + dt * dt * ddh, rtol=1e-12)
    # one damped least-squares step from q_c: q_c + Jᵀ (J Jᵀ + λ² I)⁻¹ e, written here with NumPy
    target = np.asarray(operational.task_point(model, ref, ref.position(t + dt), ref.lateral(t + dt), new.h_c))
    R, x = (np.asarray(a) for a in spatial.tool_pose(model.arm, state.q_c))
    J = np.asarray(spatial.tool_jacobian(model.arm, state.q_c))
    e = np.concatenate([target - x, np.asarray(operational.orientation_error(ref.rotation, jnp.asarray(R)))])
    step = J.T @ np.linalg.solve(J @ J.T + operational.IK_DAMPING**2 * np.eye(6), e)
    np.testing.assert_allclose(np.asarray(new.q_c), np.asarray(state.q_c) + step, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(np.asarray(new.dq_c), step / dt, rtol=1e-10, atol=1e-10)
