"""Surfaces and their task coordinates x = h(q) = (u, v): u along the normal, v along the tangent.

Each surface is a NamedTuple of arrays, so a batch of surfaces of one kind (stacked fields) goes
through one `jax.vmap`. J = dh/dq and J̇q̇ come from automatic differentiation of `h`.
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from diffforce.fields import POSITIVE, Field
from diffforce.physics.vec import Vec2

# Newton iterations that invert v along the ellipse, from the small-angle guess. The valid region
# ends where dv/dphi vanishes (|phi| = 35.26° for the seed's axes, Ellipse); measured there, 8
# steps reach 2e-15 rad up to |phi| = 34° and 8e-6 rad at 35°, where the slope is nearly zero.
_NEWTON_STEPS = 8


class Plane(NamedTuple):
    """A straight surface (Ex. 9.2-1 and the wall of Fig. 9.3.1).

    Arguments:
        tangent: unit tangent (cos a, sin a), a the inclination of the surface line from the q1
            axis; the normal is (sin a, -cos a). a = 45° is the seed's slanted plane, 90° the wall.
            Stored as cos and sin, so no trigonometry runs inside the time step.
        offset: u_e, normal coordinate of the surface [m] (3/sqrt(2) slanted, 3 for the wall).
    """

    tangent: Vec2
    offset: Array

    def fields(self) -> tuple[Field, ...]:
        return (Field("angle_deg", ("tangent",), "deg", "inclination of the plane from the q1 axis (90: a wall)",
                      to_stored=tangent_at, from_stored=lambda t: jnp.rad2deg(jnp.arctan2(t[1], t[0]))),
                Field("offset", ("offset",), "m", "normal coordinate u_e of the plane"))

    @property
    def angle(self) -> Array:
        """Inclination of the surface line from the q1 axis [rad]."""
        return jnp.arctan2(self.tangent[1], self.tangent[0])

    def h(self, q: Vec2) -> Vec2:
        """Task coordinates (u, v) [m] of joint positions q = (q1, q2) [m]."""
        c, s = self.tangent
        return Vec2(s * q[0] - c * q[1], c * q[0] + s * q[1])

    def depth(self, q: Array) -> Array:
        """Signed penetration depth d = u - u_e [m], positive inside the environment."""
        return self.h(q)[0] - self.offset

    def normal_coordinate_at(self, v: Array) -> Array:
        """u of the surface point whose tangent coordinate is v [m]."""
        return jnp.zeros_like(v) + self.offset

    def valid(self, q: Array) -> Array:
        """Whether the task coordinates are valid at q: everywhere for a plane."""
        return jnp.ones((), bool)


def plane(angle_deg=45.0, offset=3 / 2**0.5) -> Plane:
    """A plane from its inclination in degrees; the seed's slanted plane by default."""
    return Plane(tangent_at(angle_deg), jnp.asarray(offset, dtype=float))


def tangent_at(angle_deg) -> Vec2:
    """Unit tangent (cos a, sin a) of a plane inclined by angle_deg [deg]."""
    a = jnp.deg2rad(jnp.asarray(angle_deg, dtype=float))
    return Vec2(jnp.cos(a), jnp.sin(a))


def wall(q_e=3.0) -> Plane:
    """The perpendicular wall q1 = q_e of Sec. 9.3 (h(q) = q)."""
    return plane(90.0, q_e)


class Ellipse(NamedTuple):
    """The ellipse q1²/a² + q2²/b² = 1 (Ex. 9.2-2, a = 2, b = 1), robot inside pressing outward.

    u = n·q and v = t·q with n the outward unit normal of the level set through q and t = n rotated
    by +90°; for a = 2, b = 1 this is the seed's eq. (10). Valid only for q1 > 0 and where v is
    monotone along the ellipse (|phi| < 35.26° for the seed's axes).

    Arguments:
        a: semi-axis along q1 [m].
        b: semi-axis along q2 [m], different from a (for a circle v vanishes identically).
    """

    a: Array
    b: Array

    def fields(self) -> tuple[Field, ...]:
        return (Field("a", ("a",), "m", "semi-axis of the ellipse along q1", POSITIVE),
                Field("b", ("b",), "m", "semi-axis of the ellipse along q2 (different from a)", POSITIVE))

    def _normal(self, q: Array) -> Array:
        # Unnormalised outward normal (q1/a², q2/b²) of the level set through q.
        return Vec2(q[0] / self.a**2, q[1] / self.b**2)

    def h(self, q: Array) -> Array:
        """task coordinates (u, v) [m] of joint positions q = (q1, q2) [m]."""
        n = self._normal(q)
        # |n| vanishes only at the ellipse's centre, far outside the valid region: sqrt is safe.
        scale = jnp.sqrt(n[0] ** 2 + n[1] ** 2)
        nx, ny = n[0] / scale, n[1] / scale
        return Vec2(nx * q[0] + ny * q[1], -ny * q[0] + nx * q[1])

    def depth(self, q: Array) -> Array:
        """Signed normal distance to the ellipse [m], to first order phi/|grad phi|; + outside."""
        phi = (q[0] / self.a) ** 2 + (q[1] / self.b) ** 2 - 1.0
        grad_norm = 2.0 * jnp.sqrt((q[0] / self.a**2) ** 2 + (q[1] / self.b**2) ** 2)
        return phi / grad_norm

    def point(self, phi: Array) -> Array:
        """Point (a cos phi, b sin phi) of the ellipse [m], phi [rad]."""
        return Vec2(self.a * jnp.cos(phi), self.b * jnp.sin(phi))

    def _v_along(self, phi: Array) -> Array:
        return self.h(self.point(phi))[1]

    def angle_at(self, v: Array) -> Array:
        """Parameter phi [rad] of the ellipse point whose tangent coordinate is v [m] (Newton)."""
        def newton(phi):
            value, slope = jax.jvp(self._v_along, (phi,), (jnp.ones_like(phi),))
            return phi - (value - v) / slope

        phi = jax.lax.stop_gradient(v / (self.b - self.a**2 / self.b))  # small-angle slope at phi = 0
        for _ in range(_NEWTON_STEPS - 1):
            phi = jax.lax.stop_gradient(newton(phi))
        # Only the last step is differentiated: at the converged root it carries the exact
        # implicit-function derivative, and autodiff does not unroll the whole iteration.
        return newton(phi)

    def normal_coordinate_at(self, v: Array) -> Array:
        """u of the ellipse point whose tangent coordinate is v [m]."""
        return self.h(self.point(self.angle_at(v)))[0]

    def valid(self, q: Array) -> Array:
        """Whether q1 > 0 and v is monotone along the ellipse at the angle of q."""
        phi = jnp.arctan2(q[1] / self.b, jnp.maximum(q[0], 0.0) / self.a)
        slope = jax.grad(self._v_along)(phi)
        slope0 = self.b - self.a**2 / self.b
        return (q[0] > 0) & (slope * slope0 > 0)


def ellipse(a=2.0, b=1.0) -> Ellipse:
    """The seed's ellipse q1²/4 + q2² = 1 by default."""
    return Ellipse(jnp.asarray(a, dtype=float), jnp.asarray(b, dtype=float))


Surface = Plane | Ellipse


def jacobian(surface: Surface, q: Vec2) -> Vec2:
    """Task Jacobian J = dh/dq by forward-mode autodiff of h, as rows: J[i][j] = dh_i/dq_j."""
    return jax.jacfwd(surface.h)(q)


def velocity(surface: Surface, q: Vec2, dq: Vec2) -> tuple[Vec2, Vec2]:
    """Task coordinates x [m] and velocities ẋ = J q̇ [m/s]."""
    return jax.jvp(surface.h, (q,), (dq,))


def jdot_qdot(surface: Surface, q: Vec2, dq: Vec2) -> Vec2:
    """J̇(q) q̇ [m/s²]: the second directional derivative of h along q̇."""
    return jax.jvp(lambda p: velocity(surface, p, dq)[1], (q,), (dq,))[1]


def transpose_apply(surface: Surface, q: Vec2, w: Vec2) -> Vec2:
    """Jᵀ(q) w: maps a task-space force w [N] to joint forces [N] (reverse mode)."""
    return jax.vjp(surface.h, q)[1](w)[0]
