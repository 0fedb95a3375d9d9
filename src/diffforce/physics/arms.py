"""The seed's Cartesian two-link arm (Ex. 9.2-1): two prismatic joints, q = (q1, q2) [m]."""
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from diffforce.physics.vec import Vec2


class Arm(NamedTuple):
    """Masses, gravity and joint friction of the arm.

    Arguments:
        m1: mass of link 1 [kg].
        m2: mass of link 2 [kg]; joint 2 carries both links.
        g: gravitational acceleration acting on joint 2 [m/s^2].
        viscous: viscous joint friction coefficient [N s/m], same for both joints; None: absent.
        coulomb: Coulomb joint friction force [N], same for both joints; None: absent.
        slip_speed: velocity scale of the tanh that smooths the Coulomb term [m/s].
    """

    m1: Array
    m2: Array
    g: Array
    viscous: Array
    coulomb: Array
    slip_speed: Array


def optional(value):
    """An array, or None for a term that is absent, so that it costs nothing in the compiled step.

    Absent terms are part of the pytree's structure: adding one recompiles, changing its value
    does not. (Transcendental terms such as tanh split XLA's fused time step: worth skipping.)
    """
    return None if value is None else jnp.asarray(value, dtype=float)


def arm(m1=1.0, m2=1.0, g=9.81, viscous=None, coulomb=None, slip_speed=1e-3) -> Arm:
    """The seed's arm by default: m1 = m2 = 1 kg, no friction."""
    return Arm(*(jnp.asarray(v, dtype=float) for v in (m1, m2, g)), optional(viscous), optional(coulomb),
               jnp.asarray(slip_speed, dtype=float))


def mass_diagonal(arm: Arm) -> Vec2:
    """Diagonal of M = diag(m1, m1 + m2) [kg] (Ex. 9.2-1, eq. (1))."""
    return Vec2(arm.m1, arm.m1 + arm.m2)


def gravity(arm: Arm) -> Vec2:
    """Gravity torque G = (0, (m1 + m2) g) [N]."""
    return Vec2(jnp.zeros_like(arm.g), (arm.m1 + arm.m2) * arm.g)


def friction(arm: Arm, dq: Vec2) -> Vec2:
    """Joint friction F(dq) [N]: viscous plus tanh-smoothed Coulomb, differentiable at dq = 0."""
    total = Vec2(jnp.zeros_like(dq[0]), jnp.zeros_like(dq[1]))
    if arm.viscous is not None:
        total = total + arm.viscous * dq
    if arm.coulomb is not None:
        total = total + Vec2(*(arm.coulomb * jnp.tanh(w / arm.slip_speed) for w in dq))
    return total
