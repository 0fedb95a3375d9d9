"""Surfaces in 3-D and the contact at a spatial arm's tool tip (docs/spec.md §12.2).

A surface is the boundary of a material the tool presses into: a half-space (a table, a wall, any
plane by a point and its outward unit normal), a solid sphere or a solid cylinder. `depth(x)` is how
far a point is inside the material (positive inside), `normal(x)` the outward unit normal there.
The contact force is the planar code's spring (physics/contact.py) along the normal: one-sided,
damping only in contact and never pulling, with an optional Coulomb friction μ f_n against the
tangential slip, smoothed over the contact's slip speed. The arm feels the force at its tool tip
through the transpose of the tool point's Jacobian.
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from diffforce.fields import POSITIVE, Field
from diffforce.physics import contact as contact_lib
from diffforce.physics.contact import Contact


class HalfSpace(NamedTuple):
    """The material below the plane n·x = offset: the unit `normal` n points out of it (toward the
    robot) and `offset` [m] places it along n (a table's height for n = +z)."""

    normal: Array
    offset: Array

    def depth(self, x) -> Array:
        return self.offset - _dot(self.normal, x)

    def outward(self, x) -> Array:
        return self.normal

    def section(self, across, around, half_width=1.0) -> Array:
        """(SECTION_POINTS, 2) points (a, z) of the surface's trace in the vertical plane through
        the world origin spanned by the horizontal unit vector `across` and z (a: along `across`),
        around the plane's point `around` (a, z): its line, or NaN where the plane misses it."""
        n_a, n_z = _dot(self.normal, across), self.normal[2]
        s = jnp.linspace(-half_width, half_width, SECTION_POINTS)
        flat = jnp.abs(n_z) >= jnp.abs(n_a)  # a table: z as a function of a; a wall: a as a function of z
        safe = lambda d: jnp.where(jnp.abs(d) > 1e-12, d, 1.0)
        a, z = around[0] + s, around[1] + s
        points = jnp.where(flat, jnp.stack([a, (self.offset - a * n_a) / safe(n_z)], axis=1),
                           jnp.stack([(self.offset - z * n_z) / safe(n_a), z], axis=1))
        return jnp.where(jnp.hypot(n_a, n_z) > 1e-12, points, jnp.nan)  # a plane parallel to the drawing's

    def fields(self) -> tuple[Field, ...]:
        return (Field("offset", ("offset",), "m", "position of the plane along its outward normal n (n·x = offset on it; "
                      "a table's height)"),)


class Sphere(NamedTuple):
    """A solid ball of `radius` [m] about `center`."""

    center: Array
    radius: Array

    def depth(self, x) -> Array:
        return self.radius - _norm(x - self.center)

    def outward(self, x) -> Array:
        d = x - self.center
        return d / _norm(d)

    def section(self, across, around, half_width=1.0) -> Array:
        """The circle the vertical plane of `across` cuts from the sphere (`HalfSpace.section`)."""
        c = jnp.stack([_dot(self.center, across), self.center[2]])
        off_plane = _dot(self.center, jnp.cross(across, jnp.array([0.0, 0.0, 1.0])))
        rho2 = self.radius**2 - off_plane**2
        theta = jnp.linspace(0.0, 2 * jnp.pi, SECTION_POINTS)
        circle = c + jnp.sqrt(jnp.maximum(rho2, 0.0)) * jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=1)
        return jnp.where(rho2 > 0, circle, jnp.nan)

    def fields(self) -> tuple[Field, ...]:
        return (*(Field(f"center_{c}", ("center", k), "m", f"centre of the sphere, world {c}") for k, c in enumerate("xyz")),
                Field("radius", ("radius",), "m", "radius of the sphere", POSITIVE))


class Cylinder(NamedTuple):
    """A solid cylinder of `radius` [m] about the infinite line through `point` along unit `axis`."""

    point: Array
    axis: Array
    radius: Array

    def _radial(self, x):
        d = x - self.point
        return d - _dot(d, self.axis) * self.axis

    def depth(self, x) -> Array:
        return self.radius - _norm(self._radial(x))

    def outward(self, x) -> Array:
        r = self._radial(x)
        return r / _norm(r)

    def section(self, across, around, half_width=1.0) -> Array:
        """The cylinder's trace in the vertical plane of `across` (`HalfSpace.section`): an ellipse,
        or two lines where the axis lies in the plane. In the plane's coordinates w = (a, z) the
        squared radial distance is wᵀMw - 2b·w + c with M = I - vvᵀ (v: the axis in the plane)."""
        plane = jnp.stack([across, jnp.array([0.0, 0.0, 1.0])])  # (2, 3): the plane's axes
        v, p, pu = plane @ self.axis, plane @ self.point, _dot(self.point, self.axis)
        M = jnp.eye(2) - jnp.outer(v, v)
        b = p - pu * v
        c = _dot(self.point, self.point) - pu**2 - self.radius**2
        theta = jnp.linspace(0.0, 2 * jnp.pi, SECTION_POINTS)
        d = jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=1)
        det = 1.0 - _dot(v, v)
        slanted = det > 1e-9  # the axis crosses the plane: an ellipse about w0, where the quadratic is least
        w0 = jnp.linalg.solve(jnp.where(slanted, M, jnp.eye(2)), b)
        q0 = c - _dot(b, w0)
        ellipse = w0 + jnp.sqrt(jnp.maximum(-q0, 0.0) / jnp.einsum("ki,ij,kj->k", d, M, d))[:, None] * d
        ellipse = jnp.where(q0 < 0, ellipse, jnp.nan)
        # the axis in the plane: (n·w)² - 2β(n·w) + c = 0 with n ⟂ v, two lines n·w = β ± √(β² - c)
        n = jnp.stack([-v[1], v[0]]) / jnp.maximum(_norm(v), 1e-12)
        beta = _dot(b, n)
        tau = _dot(v, around) + jnp.linspace(-half_width, half_width, SECTION_POINTS // 2)
        lines = [jnp.outer(tau, v) + (beta + sign * jnp.sqrt(jnp.maximum(beta**2 - c, 0.0))) * n for sign in (-1, 1)]
        lines = jnp.concatenate([lines[0], jnp.full((SECTION_POINTS - 2 * len(tau), 2), jnp.nan), lines[1]])
        lines = jnp.where(beta**2 > c, lines, jnp.nan)
        return jnp.where(slanted, ellipse, lines)

    def fields(self) -> tuple[Field, ...]:
        return (*(Field(f"axis_point_{c}", ("point", k), "m", f"a point on the cylinder's axis, world {c}")
                  for k, c in enumerate("xyz")),
                Field("radius", ("radius",), "m", "radius of the cylinder", POSITIVE))


Solid = HalfSpace | Sphere | Cylinder
SECTION_POINTS = 121  # the points of a solid's drawn section (`section`)


def table(height=0.0) -> HalfSpace:
    """A horizontal table top at z = height [m], the material below it."""
    return HalfSpace(jnp.array([0.0, 0.0, 1.0]), jnp.asarray(height, float))


def plane(point, normal) -> HalfSpace:
    """Any plane by a point on it and its outward normal (normalised here)."""
    n = jnp.asarray(normal, float)
    n = n / jnp.linalg.norm(n)
    return HalfSpace(n, n @ jnp.asarray(point, float))


# Dot products and norms as elementwise sums: each `@` of small vectors is a kernel of its own on
# CPU, outside the fused step (physics/spatial.py).
def _dot(a, b):
    return jnp.sum(a * b)


def _norm(a):
    return jnp.sqrt(jnp.sum(a * a))


class TipContact(NamedTuple):
    """The contact at the tool tip: the force on the arm (3,) [N, world], the normal force f_n [N],
    the penetration d [m] and the tangential slip velocity (3,) [m/s]."""

    force: Array
    normal_force: Array
    depth: Array
    slip: Array


def tip_contact(solid: Solid, env: Contact, x, dx, tip_radius=0.0) -> TipContact:
    """The contact of a spherical tip of `tip_radius` centred at x (velocity dx) with the solid."""
    d, d_dot = jax.jvp(solid.depth, (x,), (dx,))
    d = d + tip_radius
    push = env.k_e * d if env.damping is None else env.k_e * d + env.damping * d_dot
    f_n = contact_lib.one_sided(d, push)
    n = solid.outward(x)
    slip = dx - _dot(n, dx) * n
    force = f_n * n
    if env.friction is not None:
        speed = jnp.sqrt(_dot(slip, slip) + env.slip_speed**2)  # |slip|, smoothed below slip_speed
        force = force - env.friction * f_n * slip / speed
    return TipContact(force, f_n, d, slip)
