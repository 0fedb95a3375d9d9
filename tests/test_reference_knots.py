"""B-spline references (tuned approach shapes) against SciPy, and the tuning terms built on them."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.interpolate import BSpline

import diffforce as df
from diffforce.analysis import losses
from diffforce.control.signals import signal
from diffforce.simulation.parameters import with_knots
from diffforce.errors import InputError
import oracle as ref

COEFFS = np.array([0.5, -1.0, 2.0, 0.3, -0.7, 1.1])
STEP = 0.15  # [s]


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


def shaped_scenario(spring="one_sided"):
    scn = with_knots(df.scenario("stiffness_slanted", spring=spring).replace(steps=1500), "force", len(COEFFS), STEP)
    return df.with_params(scn, **{f"f_d_knot_{i}": c for i, c in enumerate(COEFFS)})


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


@pytest.mark.slow
def test_gradients_with_respect_to_the_coefficients_match_central_differences():
    base = shaped_scenario("two_sided").replace(steps=600)
    terms = [losses.tracking("force", 0.5), losses.tracking("position", 0.5)]

    def loss(c):
        scn = df.with_params(base, **{f"f_d_knot_{i}": c[i] for i in range(len(COEFFS))})
        return df.rollout(scn, losses.time_average(terms, 0.6))

    c = jnp.asarray(COEFFS)
    grad_rev, grad_fwd = jax.grad(loss)(c), jax.jacfwd(loss)(c)
    h = 1e-3  # the loss is smooth in c: truncation ~h², while rounding noise of 600 steps swamps h = 1e-6
    fd = np.array([(loss(c.at[i].add(h)) - loss(c.at[i].add(-h))) / (2 * h) for i in range(len(COEFFS))])
    np.testing.assert_allclose(grad_rev, fd, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(grad_fwd, grad_rev, rtol=1e-10)


def test_knots_closer_than_the_control_period_are_refused():
    scn = with_knots(df.scenario("stiffness_slanted"), "force", 4, 0.0005)
    with pytest.raises(InputError, match="knot_step"):
        df.check(scn)


@pytest.mark.parametrize("sharpness", [2.0, 20.0])
def test_smooth_peak_bounds_the_true_peak(sharpness):
    traj = df.simulate(df.scenario("stiffness_slanted").replace(steps=2000))
    smooth = float(df.rollout(df.scenario("stiffness_slanted").replace(steps=2000), losses.smooth_peak("force", sharpness)))
    true = float(np.max(traj["f_n"]))
    # exact bounds: the log-mean-exp lies between the mean and the max, and within log(T/w)/β of it
    assert np.mean(traj["f_n"]) < smooth < true
    assert true - smooth < np.log(2.0 / 1e-3) / sharpness
