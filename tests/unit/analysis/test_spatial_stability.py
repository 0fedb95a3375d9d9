"""Linearisations of spatial loops (docs/spec.md §12.6): the seed's arms written as URDF give the
planar code's closed-form poles and stability boundary; the impedance wipe's PI force loop is
linearised at the fixed point in contact that its rollout runs into. (A file of their own: each
compiles the fixed point and the period map's Jacobian of a robot, minutes on 2 cores, and pytest
-n 2 --dist loadfile runs a file on one worker.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planar_urdf import as_spatial, planar_urdf

import diffforce as df
from diffforce.analysis import stability
from diffforce.physics import urdf
from diffforce.simulation import spatial_system

pytest.importorskip("cmeel")  # example-robot-data's runtime (the Panda)


@pytest.mark.slow
@pytest.mark.parametrize("kind, name, order, control, delay", [("cartesian", "stiffness_slanted", [1, 0], "sampled", 1),
                                                               ("revolute", "revolute_stiffness_slanted", [0, 1], "continuous", 0)])
def test_spatial_poles_are_the_planar_closed_forms(kind, name, order, control, delay):
    """The spatial loop is linearised through its one-period map at a Newton fixed point of the
    whole carried state; the planar code linearises the same loop at its equilibrium of q̈(q, 0) = 0,
    from its own equations of motion (checked against python-control in test_stability.py). The
    seed's arms written as URDF, under Table 9.2.1 in 6-D, sampled with one period of delay and
    continuous: the same poles, and the same stiffness where stability is lost."""
    planar = df.scenario(name, duration=1.0, control=control, delay=delay)
    ours = as_spatial(planar, urdf.load(planar_urdf(kind), gravity=(0.0, -9.81, 0.0)), [1, 0] if kind == "cartesian" else order)
    expected = np.sort_complex(np.asarray(stability.poles(planar)))
    got = np.sort_complex(np.asarray(jax.jit(stability.poles)(ours)))
    np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-8)
    if control == "sampled":  # where it loses stability along k_e, solved exactly by both
        k_e = np.geomspace(1e3, 1e6, 7)
        boundary = lambda s: [b.value for b in stability.stability_curve(s, k_e, step_size=False).boundaries]
        exact = boundary(planar)
        np.testing.assert_allclose(boundary(ours), exact, rtol=1e-8)
        # and with each round's Newton started at the fixed point of its bracket's nearer end
        # (continuation), instead of at the end of each plant's own approach
        m, rests = stability.measure_at(ours, k_e)
        assert rests.shape == (k_e.size, stability.rest_size(jax.vmap(lambda v: df.vary(ours, {"k_e": v}))(jnp.asarray(k_e))))
        continued = stability.boundaries(ours, "fixed", "k_e", k_e, jax.tree.map(np.asarray, m), True, rests)
        np.testing.assert_allclose([b.value for b in continued], exact, rtol=1e-8)
        # and by a loop whose delay line is longer, its delay a traced lag (stiffness_limits' one
        # program for every delay): the older entries never act
        longer = ours.replace(delay=delay + 2)
        m, rests = stability.measure_at(longer, k_e, lag=delay)
        lagged = stability.boundaries(longer, "fixed", "k_e", k_e, jax.tree.map(np.asarray, m), True, rests, delay)
        np.testing.assert_allclose([b.value for b in lagged], exact, rtol=1e-8)


@pytest.mark.slow
@pytest.mark.parametrize("delay, k_e", [(0, None), (1, 2.2e4)])
def test_a_pi_force_loop_is_linearised_in_contact_where_it_holds_the_asked_force(delay, k_e):
    """The impedance wipe's PI force loop integrates only in contact, so it also rests hovering
    above the table with its integral frozen. Its linearisation must be at the fixed point the
    rollout runs into: in contact, where the integral makes f_n equal the held f_d exactly. With
    one period of delay at 2.2e4 N/m, where Newton on the delayed map found no fixed point: the
    point is one of the delayed loop's own period map, its delay line full of its command."""
    scn = df.scenario("panda_wipe_impedance", duration=1.5, delay=delay)
    scn = scn if k_e is None else df.vary(scn, {"k_e": k_e}, model="fixed")
    n = scn.q0.shape[0]

    @jax.jit  # one program: each of these compiles the fixed point of a robot's loop again
    def at_rest(scn):
        held = stability.held(scn)
        x, found = stability.spatial_fixed_point(held, scn)
        contact = spatial_system.measure(held, x[:n], x[n:2 * n])
        return x, found, stability.period_map(held)[1](x), contact.normal_force, held.reference.force(0.0), \
            stability.poles(scn)
    x, found, mapped, f_n, f_d, poles = at_rest(scn)
    assert bool(found)
    np.testing.assert_allclose(np.asarray(mapped), np.asarray(x), rtol=0, atol=1e-10 * (1 + float(jnp.max(jnp.abs(x)))))
    np.testing.assert_allclose(float(f_n), float(f_d), rtol=1e-9)
    assert float(np.max(np.abs(np.asarray(poles)))) < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("case", ["cartesian", "panda_wipe_impedance"])
def test_the_spectral_radius_slopes_are_its_central_differences(case):
    """∂ρ/∂(k_e, gains) at a boundary's stiffness limit (forward mode through the margin, the fixed
    point's derivative by the implicit function theorem) against central differences of the margin
    re-solved at θ ± h: the seed's Cartesian arm as URDF under stiffness control with one period of
    delay, and the Panda's impedance wipe, whose PI force loop carries an integral in the fixed
    point, with one period of delay."""
    if case == "cartesian":
        planar = df.scenario("stiffness_slanted", duration=1.0, control="sampled", delay=1)
        scn = as_spatial(planar, urdf.load(planar_urdf("cartesian"), gravity=(0.0, -9.81, 0.0)), [1, 0])
        gains = tuple(f.name for f in scn.gains.fields())[:2]
    else:
        scn = df.scenario("panda_wipe_impedance", duration=1.5, delay=1)
        gains = ("k_n", "kf_i")
    theta = np.array([float(df.get_param(scn, "k_e"))] + [float(df.get_param(scn, g)) for g in gains])
    slopes = np.asarray(stability._margin_slopes(scn, jnp.asarray(theta), None, gains, "fixed"))

    @jax.jit
    def radius(theta):
        s = df.with_params(df.vary(scn, {"k_e": theta[0]}, model="fixed"), **dict(zip(gains, theta[1:])))
        return stability.margin(s).value
    rho = float(radius(jnp.asarray(theta)))
    assert np.isfinite(rho) and np.all(np.isfinite(slopes))
    h = 1e-5 * np.abs(theta)
    fd = [(float(radius(jnp.asarray(theta + e))) - float(radius(jnp.asarray(theta - e)))) / (2 * e[i])
          for i, e in enumerate(np.diag(h))]
    np.testing.assert_allclose(slopes, fd, rtol=1e-4, atol=1e-6 * np.max(np.abs(fd)))
