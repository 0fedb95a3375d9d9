"""B-spline references (tuned approach shapes): gradients with respect to their coefficients, the
knot-step check, and the smooth peak term. (The splines against SciPy:
tests/reference/scipy/test_reference_knots_scipy.py.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shaped_reference import COEFFS, shaped_scenario

import diffforce as df
from diffforce.analysis import losses
from diffforce.errors import InputError
from diffforce.simulation.parameters import with_knots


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


@pytest.mark.slow
@pytest.mark.parametrize("sharpness", [2.0, 20.0])
def test_smooth_peak_bounds_the_true_peak(sharpness):
    traj = df.simulate(df.scenario("stiffness_slanted").replace(steps=2000))
    smooth = float(df.rollout(df.scenario("stiffness_slanted").replace(steps=2000), losses.smooth_peak("force", sharpness)))
    true = float(np.max(traj["f_n"]))
    # exact bounds: the log-mean-exp lies between the mean and the max, and within log(T/w)/β of it
    assert np.mean(traj["f_n"]) < smooth < true
    assert true - smooth < np.log(2.0 / 1e-3) / sharpness
