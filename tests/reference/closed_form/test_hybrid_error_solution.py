"""Hybrid control with an exact model against the closed-form error solution of docs/spec.md §4."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df

TOL = 1e-6


def error_solution(kp, kv, t):
    """e(t) with ë + kv ė + kp e = 0, e(0) = 0, ė(0) = 1."""
    disc = kv**2 / 4 - kp
    if disc > 1e-12:
        r1, r2 = -kv / 2 + np.sqrt(disc), -kv / 2 - np.sqrt(disc)
        return (np.exp(r1 * t) - np.exp(r2 * t)) / (r1 - r2)
    if disc < -1e-12:
        w = np.sqrt(-disc)
        return np.exp(-kv / 2 * t) * np.sin(w * t) / w
    return t * np.exp(-kv / 2 * t)


# (kTp, kTv, kNp, kNv): the seed's, an underdamped position loop with an overdamped force loop,
# and an underdamped force loop
GAIN_SETS = [(10.0, 10.0, 10.0, 10.0), (25.0, 4.0, 6.0, 7.0), (9.0, 6.0, 30.0, 5.0)]


def over_gain_sets(name):
    """Trajectories of the named scenario for each of GAIN_SETS, in one vmapped rollout."""
    base = df.scenario(name)
    batch = jax.vmap(lambda g: df.with_params(base, kTp=g[0], kTv=g[1], kNp=g[2], kNv=g[3]))(jnp.array(GAIN_SETS))
    return jax.jit(jax.vmap(df.rollout))(batch)


def test_spec_closed_form_for_the_seed_gains():
    t = np.linspace(0, 10, 11)
    r1, r2 = -5 + np.sqrt(15), -5 - np.sqrt(15)
    np.testing.assert_allclose(error_solution(10, 10, t), (np.exp(r1 * t) - np.exp(r2 * t)) / (r1 - r2))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hybrid_slanted", "hybrid_wall"])
def test_hybrid_matches_closed_form(name):
    traj = over_gain_sets(name)
    t = np.asarray(traj["t"][0])
    for i, (kTp, kTv, kNp, kNv) in enumerate(GAIN_SETS):
        v_expected = np.sin(t) - error_solution(kTp, kTv, t)
        f_expected = 1 - np.exp(-t) - error_solution(kNp, kNv, t)
        assert np.max(np.abs(np.asarray(traj["v"][i]) - v_expected)) <= TOL
        assert np.max(np.abs(np.asarray(traj["f_n"][i]) - f_expected)) <= TOL


# The revolute arm (docs/spec.md §10): v_d = v0 + A sin t, so the position error starts with ė(0) = A.
@pytest.mark.slow
@pytest.mark.parametrize("name,v0,amplitude", [("revolute_hybrid_slanted", 1.0, 0.5), ("revolute_hybrid_wall", 0.3, 1.0)])
def test_hybrid_decouples_the_revolute_arm_as_the_closed_form_says(name, v0, amplitude):
    traj = over_gain_sets(name)
    t = np.asarray(traj["t"][0])
    for i, (kTp, kTv, kNp, kNv) in enumerate(GAIN_SETS):
        v_expected = v0 + amplitude * (np.sin(t) - error_solution(kTp, kTv, t))
        f_expected = 1 - np.exp(-t) - error_solution(kNp, kNv, t)
        assert np.max(np.abs(np.asarray(traj["v"][i]) - v_expected)) <= TOL
        assert np.max(np.abs(np.asarray(traj["f_n"][i]) - f_expected)) <= TOL
        assert np.min(np.asarray(traj["manipulability"][i])) > 0.5  # far from singular all along
