"""J and J̇q̇ from autodiff against the seed's closed forms (Ex. 9.2-1 eq. (5), Ex. 9.2-2 eq. (11))."""
import numpy as np
import pytest
from oracle import ellipse_h, ellipse_J, ellipse_Jdot

import diffforce as df
from diffforce.physics import surfaces
from diffforce.physics.vec import Vec2

TOL = 1e-12
rng = np.random.default_rng(0)


def as_matrix(J):
    return np.array([[float(J[0][0]), float(J[0][1])], [float(J[1][0]), float(J[1][1])]])


def ellipse_points(n):
    phi = rng.uniform(-np.deg2rad(30), np.deg2rad(30), n)
    scale = rng.uniform(0.9, 1.1, n)  # on, inside and outside the surface
    return np.stack([2 * np.cos(phi) * scale, np.sin(phi) * scale], 1)


def test_slanted_plane_jacobian_is_eq_5():
    expected = np.array([[1, -1], [1, 1]]) / np.sqrt(2)
    for q in rng.uniform(-5, 5, (10, 2)):
        np.testing.assert_allclose(as_matrix(surfaces.jacobian(df.plane(45.0), Vec2.of(q))), expected, atol=TOL)
        dq = rng.normal(size=2)
        np.testing.assert_allclose(surfaces.jdot_qdot(df.plane(45.0), Vec2.of(q), Vec2.of(dq)), 0.0, atol=TOL)


def test_wall_is_identity():
    np.testing.assert_allclose(as_matrix(surfaces.jacobian(df.wall(), Vec2(1.0, 2.0))), np.eye(2), atol=TOL)


@pytest.mark.parametrize("q", ellipse_points(12))
def test_ellipse_map_and_jacobian_are_eqs_10_11(q):
    e = df.ellipse(2.0, 1.0)
    np.testing.assert_allclose(np.array(e.h(Vec2.of(q))), ellipse_h(q), atol=TOL)
    np.testing.assert_allclose(as_matrix(surfaces.jacobian(e, Vec2.of(q))), ellipse_J(q), atol=TOL)


@pytest.mark.parametrize("q", ellipse_points(8))
def test_ellipse_jdot_qdot_is_derivative_of_eq_11(q):
    dq = rng.normal(size=2)
    expected = ellipse_Jdot(q, dq) @ dq
    got = np.array(surfaces.jdot_qdot(df.ellipse(2.0, 1.0), Vec2.of(q), Vec2.of(dq)))
    np.testing.assert_allclose(got, expected, rtol=1e-11, atol=TOL)


def test_general_plane_normal_and_offset():
    p = df.plane(30.0, 1.5)
    q = Vec2(1.5 * np.sin(np.pi / 6) + 0.7 * np.cos(np.pi / 6), -1.5 * np.cos(np.pi / 6) + 0.7 * np.sin(np.pi / 6))
    np.testing.assert_allclose(np.array(p.h(q)), [1.5, 0.7], atol=TOL)


def test_ellipse_inverse_tangent_coordinate():
    e = df.ellipse(2.0, 1.0)
    for phi in np.deg2rad([-30, -10, 0, 15, 30]):
        v = e.h(e.point(phi))[1]
        np.testing.assert_allclose(float(e.angle_at(v)), phi, atol=1e-12)


def test_ellipse_valid_region_matches_monotone_tangent_coordinate():
    e = df.ellipse(2.0, 1.0)
    # v along p = (2 cos phi, sin phi) is monotone for |phi| < 35.26° (docs/spec.md §1.2)
    assert bool(e.valid(e.point(np.deg2rad(35.0))))
    assert not bool(e.valid(e.point(np.deg2rad(35.6))))
    assert not bool(e.valid(Vec2(-1.0, 0.0)))
