"""The sampled loop's stability boundary against an independent zero-order-hold discretisation of
the plant in contact (SciPy's expm, the boundary by SciPy's brentq), docs/spec.md §11. (The rest of
the stability checks: tests/unit/analysis/test_stability.py.)"""
import numpy as np
import pytest

import diffforce as df
from diffforce.analysis import stability


def _zoh_radius(k_e, kp=10.0, kv=330.0, dt=1e-3, delay=4, masses=(1.0, 1.0), angle=np.pi / 4, rk4=False):
    """Spectral radius of stiffness control of the Cartesian arm on a plane, sampled with a zero-order
    hold and `delay` periods of delay, from the exact discretisation (SciPy's expm) of the linear
    plant in contact, or (rk4=True) from one RK4 step of it in closed form: an independent model of
    what stability.sampled_matrix linearises."""
    from scipy.linalg import expm
    m1, m2 = masses
    M_inv = np.diag([1 / m1, 1 / (m1 + m2)])
    n = np.array([np.sin(angle), -np.cos(angle)])
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-M_inv @ (k_e * np.outer(n, n)), np.zeros((2, 2))]])
    B = np.vstack([np.zeros((2, 2)), M_inv])
    if rk4:  # x' = A x + B u with u held: one RK4 step is a truncated series of each
        hA = dt * A
        Phi = np.eye(4) + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
        Gamma = dt * (np.eye(4) + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
    else:
        big = expm(np.block([[A, B], [np.zeros((2, 6))]]) * dt)  # Van Loan: exp of [[A, B], [0, 0]] dt
        Phi, Gamma = big[:4, :4], big[:4, 4:]
    K = np.hstack([kp * np.eye(2), kv * np.eye(2)])  # τ = -K x + constants (J orthonormal)
    size = 4 + 2 * delay
    Z = np.zeros((size, size))
    Z[:4, :4] = Phi
    Z[:4, 4:6] = Gamma  # the oldest torque in the line is applied
    for i in range(delay - 1):
        Z[4 + 2 * i:6 + 2 * i, 6 + 2 * i:8 + 2 * i] = np.eye(2)
    Z[size - 2:, :4] = -K  # the newest: what the controller asks for now
    return np.max(np.abs(np.linalg.eigvals(Z)))


@pytest.mark.slow
def test_the_sampled_boundary_is_solved_exactly_and_does_not_move_with_the_grid():
    """docs/spec.md §11: the crossing of the spectral radius, found by a root solve, agrees with an
    independent ZOH discretisation (brentq on its spectral radius) and is the same for any grid."""
    from scipy.optimize import brentq
    exact = brentq(lambda k: _zoh_radius(k) - 1.0, 5e3, 2e4, xtol=1e-9, rtol=1e-14)
    rk4 = brentq(lambda k: _zoh_radius(k, rk4=True) - 1.0, 5e3, 2e4, xtol=1e-9, rtol=1e-14)
    scn = df.with_params(df.scenario("stiffness_slanted", control="sampled", delay=4), kv=330.0)
    found = []
    for n in (9, 60, 200):
        curve = stability.stability_curve(scn, np.geomspace(1e3, 3e4, n))
        (b,) = curve.boundaries
        assert b.lost and b.tolerance <= 1e-8
        found.append(b.value)
    np.testing.assert_allclose(found, found[0], rtol=1e-9)
    np.testing.assert_allclose(found[0], rk4, rtol=1e-9)  # the same period map, written independently
    # and RK4's period map against the exact exponential: they differ at O((ω dt)^4) in the radius
    np.testing.assert_allclose(found[0], exact, rtol=2e-5)
    assert abs(found[0] - 1.1684e4) < 1.0

