"""B-spline references (tuned approach shapes) against SciPy: the spline and its derivatives against
SciPy's B-spline basis, a shaped force reference's rollout against solve_ivp. (Their gradients and
the terms built on them: tests/unit/control/test_reference_knots.py.)"""
import jax
import jax.numpy as jnp
import numpy as np
import oracle as ref
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import BSpline
from shaped_reference import COEFFS, STEP, shaped_scenario

import diffforce as df
from diffforce.control.signals import signal


def scipy_spline(t, derivative=0):
    """Σ c_i B((t - i·h)/h) from SciPy's B-spline basis elements (knots (i-2)h .. (i+2)h)."""
    total = np.zeros_like(t)
    for i, c in enumerate(COEFFS):
        element = BSpline.basis_element(np.arange(i - 2, i + 3) * STEP, extrapolate=False)
        total += c * np.nan_to_num((element.derivative(derivative) if derivative else element)(t))
    return total


def test_spline_and_its_derivatives_equal_scipy():
    s = signal(offset=2.0, knots=COEFFS, knot_step=STEP)
    t = np.linspace(0, 1.4, 141)
    y, dy, ddy = (np.asarray(a) for a in jax.vmap(s.derivatives)(jnp.asarray(t)))
    np.testing.assert_allclose(y - 2.0, scipy_spline(t), atol=1e-14)
    np.testing.assert_allclose(dy, scipy_spline(t, 1), atol=1e-12)
    np.testing.assert_allclose(ddy, scipy_spline(t, 2), atol=1e-10)
    assert np.all(y[t >= (len(COEFFS) + 1) * STEP] == 2.0)  # zero from (n + 1)·h on


@pytest.mark.slow
def test_a_shaped_force_reference_matches_solve_ivp():
    # The rollout hands each step a window of the coefficients; SciPy's model evaluates the whole spline.
    traj = df.simulate(shaped_scenario())
    f_d = lambda t: (2.0 + scipy_spline(np.array([t]))[0], scipy_spline(np.array([t]), 1)[0], 0.0)
    system = ref.System("plane", "stiffness", [10.0, 10.0], ref.constant(3.0), f_d)
    t = np.asarray(traj["t"])
    y0 = np.concatenate([np.asarray(shaped_scenario().q0), np.zeros(2)])
    sol = solve_ivp(system.rhs, (0, t[-1]), y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t)
    u_v = np.array([system.h(q) for q in sol.y[:2].T])
    np.testing.assert_allclose(np.asarray(traj["f_d"]), [f_d(x)[0] for x in t], atol=1e-13)
    assert np.max(np.abs(np.asarray(traj["u"]) - u_v[:, 0])) < 1e-6
    assert np.max(np.abs(np.asarray(traj["v"]) - u_v[:, 1])) < 1e-6
