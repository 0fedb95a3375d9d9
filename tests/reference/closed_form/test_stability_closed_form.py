"""Closed-loop poles against the characteristic polynomials of docs/spec.md §11: stiffness control on
the slanted plane, and hybrid control with an exact model, whose poles are those of its two error
loops on the Cartesian and on the revolute arm. (The rest of the stability checks:
tests/unit/analysis/test_stability.py.)"""
import numpy as np
import pytest

import diffforce as df
from diffforce.analysis import stability


def characteristic_roots(kp, kv, k_e, m1=1.0, m2=1.0):
    """Roots of det(s² M + s Jᵀ K_v J + Jᵀ (K_p + K_e) J) on the 45° plane, K_e = diag(k_e, 0)."""
    J = np.array([[1.0, -1.0], [1.0, 1.0]]) / np.sqrt(2)
    M = np.diag([m1, m1 + m2])
    C = J.T @ (kv * np.eye(2)) @ J
    K = J.T @ (kp * np.eye(2) + np.diag([k_e, 0.0])) @ J
    entry = lambda i, j: np.array([M[i, j], C[i, j], K[i, j]])  # polynomial coefficients in s
    det = np.polysub(np.polymul(entry(0, 0), entry(1, 1)), np.polymul(entry(0, 1), entry(1, 0)))
    return np.roots(det)


@pytest.mark.slow
@pytest.mark.parametrize("kp,kv,k_e", [(10.0, 10.0, 1000.0), (50.0, 4.0, 3000.0), (3.0, 30.0, 300.0)])
def test_stiffness_poles_are_the_roots_of_the_characteristic_polynomial(kp, kv, k_e):
    scn = df.with_params(df.scenario("stiffness_slanted"), kp=kp, kv=kv, k_e=k_e)
    got = np.sort_complex(np.asarray(stability.poles(scn)))
    np.testing.assert_allclose(got, np.sort_complex(characteristic_roots(kp, kv, k_e)), rtol=1e-10, atol=1e-10)


@pytest.mark.slow
def test_hybrid_poles_with_an_exact_model_are_those_of_the_two_error_loops():
    gains = dict(kTp=20.0, kTv=7.0, kNp=40.0, kNv=15.0)
    scn = df.with_params(df.scenario("hybrid_slanted"), **gains)
    expected = np.concatenate([np.roots([1, gains["kTv"], gains["kTp"]]), np.roots([1, gains["kNv"], gains["kNp"]])])
    np.testing.assert_allclose(np.sort_complex(np.asarray(stability.poles(scn))), np.sort_complex(expected), rtol=1e-10)


@pytest.mark.slow
@pytest.mark.parametrize("gains", [(10.0, 10.0, 10.0, 10.0), (25.0, 4.0, 6.0, 7.0)])
def test_hybrid_control_decouples_the_revolute_arm_so_its_poles_are_the_gains_roots(gains):
    scn = df.with_params(df.scenario("revolute_hybrid_wall"), **dict(zip(("kTp", "kTv", "kNp", "kNv"), gains)))
    kTp, kTv, kNp, kNv = gains
    expected = np.sort_complex(np.concatenate([np.roots([1, kTv, kTp]), np.roots([1, kNv, kNp])]))
    np.testing.assert_allclose(np.sort_complex(np.asarray(stability.poles(scn))), expected, atol=1e-8)
