"""The environment as a spring on the +u side of the surface (Ex. 9.2-3, eq. (1))."""
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from diffforce.errors import InputError
from diffforce.fields import NON_NEGATIVE, POSITIVE, Field
from diffforce.modes import SPRING_LAWS  # noqa: F401 (re-exported)
from diffforce.physics.arms import optional
from diffforce.physics.surfaces import Surface
from diffforce.physics.vec import Vec2


class Contact(NamedTuple):
    """Spring environment.

    Arguments:
        k_e: environment stiffness [N/m].
        damping: contact damping b_e [N s/m], acting in contact only; None: absent.
        friction: Coulomb friction coefficient mu [-] of the tangential force mu f_n; None: absent.
        slip_speed: velocity scale of the tanh that smooths the friction sign [m/s].
    """

    k_e: Array
    damping: Array
    friction: Array
    slip_speed: Array

    def fields(self) -> tuple[Field, ...]:
        return (Field("k_e", ("k_e",), "N/m", "environment stiffness", POSITIVE),
                Field("b_e", ("damping",), "N s/m", "contact damping (in contact only)", NON_NEGATIVE),
                Field("mu", ("friction",), "", "Coulomb friction coefficient of the surface", NON_NEGATIVE),
                Field("slip_speed", ("slip_speed",), "m/s", "velocity scale of the tanh smoothing the surface friction's sign",
                      POSITIVE))


def environment(k_e=1000.0, damping=None, friction=None, slip_speed=1e-3) -> Contact:
    """The seed's frictionless, undamped spring with k_e = 1000 N/m by default."""
    return Contact(jnp.asarray(k_e, dtype=float), optional(damping), optional(friction), jnp.asarray(slip_speed, dtype=float))


def one_sided(d, push):
    """The spring's push where the depth d > 0, else 0; NaN where d is (a diverged state has no
    contact force, and must not read as a plausible 0 N). Where-selects instead of a product with a
    step function keep the gradient finite and exact on both sides of contact onset; the max forbids
    damping from pulling."""
    return jnp.where(d > 0, jnp.maximum(push, 0.0), jnp.where(jnp.isnan(d), jnp.nan, 0.0))


def contact_force(env: Contact, surface: Surface, q: Vec2, dq: Vec2, spring: str) -> Vec2:
    """Force f = (f_n, f_t) [N] the robot exerts on the environment, in task coordinates.

    spring: "one_sided" (a surface pushes, never pulls) or "two_sided" (the seed's eq. (1) taken
    literally, f_n = k_e d for either sign of d).
    """
    d, d_dot = jax.jvp(surface.depth, (q,), (dq,))
    push = env.k_e * d if env.damping is None else env.k_e * d + env.damping * d_dot
    if spring == "one_sided":
        f_n = one_sided(d, push)
    elif spring == "two_sided":
        f_n = push
    else:
        raise InputError(f"spring={spring!r} is not one of {SPRING_LAWS}")
    if env.friction is None:
        return Vec2(f_n, jnp.zeros_like(f_n))
    tangent_speed = jax.jvp(lambda p: surface.h(p)[1], (q,), (dq,))[1]
    # The robot drags the environment along its motion; it feels the opposite (Coulomb) force.
    f_t = env.friction * f_n * jnp.tanh(tangent_speed / env.slip_speed)
    return Vec2(f_n, f_t)
