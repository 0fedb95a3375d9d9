"""Arms from their kinematics and energies (docs/spec.md §1.1, §10).

An arm is a chain of point masses in a vertical plane: `points(q)` places each mass, `tip(q)` is the
end effector p(q), gravity acts along -y. Its kinetic energy T = ½ Σ m_i |ṙ_i|² and potential
energy V = g Σ m_i y_i define the Lagrangian; the equations of motion

    M(q) q̈ + V_m(q, q̇) q̇ + G(q) + F(q̇) + J_p(q)ᵀ f_p = τ

take M = ∂²T/∂q̇², V_m q̇ = (∂²T/∂q̇∂q) q̇ - ∂T/∂q and G = ∂V/∂q from automatic differentiation, for
any arm: closed forms are for the tests. (Inside rollouts M and V_m q̇ are evaluated in the form
Lagrange's equations take for point masses, Σ m_b J_bᵀ J_b and Σ m_b J_bᵀ J̇_b q̇, with J_b and J̇_b q̇
by forward-mode autodiff of the kinematics: tested equal to the Hessian form, and 2-3× faster.) Two kinds are built in:

- `CartesianArm`, the seed's arm (Ex. 9.2-1): two prismatic joints, q = (q1, q2) [m], p(q) = q.
  Joint 2 carries both masses, so M = diag(m1, m1 + m2) and G = (0, (m1 + m2) g): constant M and
  V_m = 0, which rollouts exploit (M⁻¹ once per rollout, no Coriolis terms).
- `RevoluteArm`, a planar chain of revolute joints with point masses at the link ends, q [rad]:
  any number of links (its fields are tuples); rollouts and controllers need two.

Joint positions and velocities are pairs of scalars (`Vec2`), or tuples of scalars for longer
chains; matrices are tuples of rows.
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from diffforce.errors import InputError
from diffforce.fields import NON_NEGATIVE, POSITIVE, Field
from diffforce.physics.vec import Vec2


def optional(value):
    """An array, or None for a term that is absent, so that it costs nothing in the compiled step.

    Absent terms are part of the pytree's structure: adding one recompiles, changing its value
    does not. (Transcendental terms such as tanh split XLA's fused time step: worth skipping.)
    """
    return None if value is None else jnp.asarray(value, dtype=float)


class CartesianArm(NamedTuple):
    """The seed's Cartesian arm: joint 1 moves m1 along x; joint 2 moves both masses along y.

    Arguments:
        masses: (m1, m2) [kg]: m1 at the end effector (q1, q2), m2 on the vertical slide at (0, q2).
        g: gravitational acceleration [m/s²], along -y.
        viscous: viscous joint friction coefficient [N s/m], same for both joints; None: absent.
        coulomb: Coulomb joint friction force [N], same for both joints; None: absent.
        slip_speed: velocity scale of the tanh that smooths the Coulomb term [m/s].
    """

    masses: tuple
    g: Array
    viscous: Array
    coulomb: Array
    slip_speed: Array

    def fields(self) -> tuple[Field, ...]:
        return _joint_fields(self, "m", "N")

    constant_mass = True  # p(q) is affine in q: M does not depend on q and V_m = 0
    diagonal_mass = True  # orthogonal prismatic joints: M is diagonal
    can_be_singular = False  # J_p = I

    def points(self, q):
        return ((q[0], q[1]), (jnp.zeros_like(q[0]), q[1]))

    def tip(self, q):
        return Vec2(q[0], q[1])


class RevoluteArm(NamedTuple):
    """A planar chain of revolute joints, angles q_i [rad] relative to the previous link (q1 from
    the x axis), with a point mass at the end of each link.

    Arguments:
        masses: (m1, ..., mn) [kg] at the link ends.
        lengths: (a1, ..., an) [m].
        g, viscous [N m s/rad], coulomb [N m], slip_speed [rad/s]: as for the Cartesian arm.
    """

    masses: tuple
    lengths: tuple
    g: Array
    viscous: Array
    coulomb: Array
    slip_speed: Array

    def fields(self) -> tuple[Field, ...]:
        masses = _joint_fields(self, "rad", "N m")
        lengths = tuple(Field(f"a{i + 1}", ("lengths", i), "m", f"length of link {i + 1}", POSITIVE) for i in range(len(self.lengths)))
        return masses[:len(self.masses)] + lengths + masses[len(self.masses):]

    constant_mass = False
    diagonal_mass = False
    can_be_singular = True  # stretched out or folded: J_p loses rank

    def points(self, q):
        out, x, y, angle = [], 0.0, 0.0, 0.0
        for qi, a in zip(q, self.lengths):
            angle = angle + qi
            x, y = x + a * jnp.cos(angle), y + a * jnp.sin(angle)
            out.append((x, y))
        return tuple(out)

    def tip(self, q):
        return Vec2(*self.points(q)[-1])


Arm = CartesianArm | RevoluteArm


def _joint_fields(arm: Arm, joint: str, effort: str) -> tuple[Field, ...]:
    """Masses, g and the joint friction of an arm whose joints move in `joint` units under `effort`."""
    masses = tuple(Field(f"m{i + 1}", ("masses", i), "kg", f"point mass {i + 1}", POSITIVE) for i in range(len(arm.masses)))
    return masses + (
        Field("g", ("g",), "m/s²", "gravitational acceleration, along -y"),
        Field("viscous", ("viscous",), f"{effort} s/{joint}", "viscous joint friction coefficient", NON_NEGATIVE),
        Field("coulomb", ("coulomb",), effort, "Coulomb joint friction", NON_NEGATIVE),
        Field("joint_slip_speed", ("slip_speed",), f"{joint}/s", "velocity scale of the tanh smoothing the Coulomb term",
              POSITIVE))


def _scalars(values):
    return tuple(jnp.asarray(v, dtype=float) for v in values)


def arm(m1=1.0, m2=1.0, g=9.81, viscous=None, coulomb=None, slip_speed=1e-3) -> CartesianArm:
    """The seed's Cartesian arm by default: m1 = m2 = 1 kg, no friction."""
    return CartesianArm(_scalars((m1, m2)), jnp.asarray(g, dtype=float), optional(viscous), optional(coulomb),
                        jnp.asarray(slip_speed, dtype=float))


def revolute_arm(masses=(1.0, 1.0), lengths=(1.0, 1.0), g=9.81, viscous=None, coulomb=None, slip_speed=1e-3) -> RevoluteArm:
    """A planar revolute chain; by default the two-link arm of docs/spec.md §10 (1 kg, 1 m links)."""
    if len(masses) != len(lengths) or not masses:
        raise InputError(f"masses={masses!r} and lengths={lengths!r} must have one entry per link")
    return RevoluteArm(_scalars(masses), _scalars(lengths), jnp.asarray(g, dtype=float), optional(viscous),
                       optional(coulomb), jnp.asarray(slip_speed, dtype=float))


# ---------------------------------------------------------------------------------------------
# The Lagrangian and what follows from it

def kinetic_energy(arm: Arm, q, dq) -> Array:
    """T = ½ Σ m_i |ṙ_i|² [J]."""
    _, velocities = jax.jvp(arm.points, (q,), (dq,))
    return 0.5 * sum(m * (vx**2 + vy**2) for m, (vx, vy) in zip(arm.masses, velocities))


def potential_energy(arm: Arm, q) -> Array:
    """V = g Σ m_i y_i [J]."""
    return arm.g * sum(m * y for m, (_, y) in zip(arm.masses, arm.points(q)))


def energy(arm: Arm, q, dq) -> Array:
    """T + V [J]: conserved by the unforced, frictionless arm."""
    return kinetic_energy(arm, q, dq) + potential_energy(arm, q)


def _unit(q, i):
    if isinstance(q, jax.Array):  # joint positions as one (n,) array
        return jnp.zeros_like(q).at[i].set(1.0)
    leaves, tree = jax.tree.flatten(q)
    return jax.tree.unflatten(tree, [jnp.ones_like(x) if j == i else jnp.zeros_like(x) for j, x in enumerate(leaves)])


def point_jacobians(arm: Arm, q):
    """cols[i][b] = ∂r_b/∂q_i, the velocity of point mass b per unit velocity of joint i."""
    return [jax.jvp(arm.points, (q,), (_unit(q, i),))[1] for i in range(len(q))]


def _like(q, values):
    """values (one per joint) in the container q comes in: a Vec2, a tuple or an (n,) array."""
    if isinstance(q, jax.Array):
        return jnp.stack(values)
    return jax.tree.unflatten(jax.tree.structure(q), list(values))


def mass_matrix(arm: Arm, q):
    """M(q) = ∂²T/∂q̇² as rows. For point masses Lagrange's equations give M = Σ m_b J_bᵀ J_b with
    J_b = ∂r_b/∂q from forward-mode autodiff of the kinematics: the same matrix as the Hessian of
    T (`lagrangian_mass_matrix`, tested equal), at a fraction of the cost inside a rollout."""
    cols = point_jacobians(arm, q)
    n = len(q)
    entry = lambda j, k: sum(m * (cols[j][b][0] * cols[k][b][0] + cols[j][b][1] * cols[k][b][1]) for b, m in enumerate(arm.masses))
    return _like(q, [_like(q, [entry(j, k) for k in range(n)]) for j in range(n)])


def coriolis(arm: Arm, q, dq):
    """V_m(q, q̇) q̇ = (∂²T/∂q̇∂q) q̇ - ∂T/∂q, Coriolis and centripetal joint forces: for point masses
    Σ m_b J_bᵀ (J̇_b q̇), J̇_b q̇ the second derivative of r_b along q̇ (forward mode, tested equal to
    `lagrangian_coriolis`); zero for a constant M."""
    if arm.constant_mass:
        return jax.tree.map(jnp.zeros_like, q)
    velocity = lambda q_: jax.jvp(arm.points, (q_,), (dq,))[1]
    accel = jax.jvp(velocity, (q,), (dq,))[1]
    cols = point_jacobians(arm, q)
    return _like(q, [sum(m * (cols[j][b][0] * accel[b][0] + cols[j][b][1] * accel[b][1]) for b, m in enumerate(arm.masses))
                     for j in range(len(q))])


def lagrangian_mass_matrix(arm: Arm, q):
    """M(q) as the Hessian of the kinetic energy in q̇ (T is quadratic in q̇: exact at q̇ = 0)."""
    zero = jax.tree.map(jnp.zeros_like, q)
    return jax.hessian(kinetic_energy, argnums=2)(arm, q, zero)


def lagrangian_coriolis(arm: Arm, q, dq):
    """V_m q̇ = d/dt(∂T/∂q̇)|_{q̈=0} - ∂T/∂q, straight from the Lagrangian."""
    momentum = lambda q_: jax.grad(kinetic_energy, argnums=2)(arm, q_, dq)
    _, d_momentum = jax.jvp(momentum, (q,), (dq,))
    dT_dq = jax.grad(kinetic_energy, argnums=1)(arm, q, dq)
    return jax.tree.map(lambda a, b: a - b, d_momentum, dT_dq)


def coriolis_matrix(arm: Arm, q, dq):
    """C(q, q̇) with C q̇ = V_m q̇ from the Christoffel symbols of M, so that Ṁ - 2C is skew."""
    dM = jax.jacfwd(lambda q_: lagrangian_mass_matrix(arm, q_))(q)  # dM[k][j][i] = ∂M_kj/∂q_i
    n = len(q)
    return tuple(tuple(sum(0.5 * (dM[k][j][i] + dM[k][i][j] - dM[i][j][k]) * dq[i] for i in range(n))
                       for j in range(n)) for k in range(n))


def gravity(arm: Arm, q):
    """G(q) = ∂V/∂q [N or N m], in forward mode (cheaper for a few joints, and it sums the masses
    before multiplying by g, as (m1 + m2) g is written)."""
    return jax.jacfwd(potential_energy, argnums=1)(arm, q)


def friction(arm: Arm, dq) -> Vec2:
    """Joint friction F(q̇): viscous plus tanh-smoothed Coulomb, differentiable at q̇ = 0."""
    total = Vec2(jnp.zeros_like(dq[0]), jnp.zeros_like(dq[1]))
    if arm.viscous is not None:
        total = total + arm.viscous * dq
    if arm.coulomb is not None:
        total = total + Vec2(*(arm.coulomb * jnp.tanh(w / arm.slip_speed) for w in dq))
    return total


def tip_jacobian(arm: Arm, q):
    """J_p = ∂p/∂q as rows."""
    return jax.jacfwd(arm.tip)(q)


def manipulability(arm: Arm, q) -> Array:
    """|det J_p| divided by its largest value, a1·a2 for a revolute pair: 1 far from singular
    configurations, 0 at them (stretched out or folded); 1 for the Cartesian arm."""
    if not arm.can_be_singular:
        return jnp.ones_like(q[0])
    J = tip_jacobian(arm, q)
    return jnp.abs(J[0][0] * J[1][1] - J[0][1] * J[1][0]) / (arm.lengths[0] * arm.lengths[1])


def inverse_kinematics(arm: RevoluteArm, p, elbow: int = 1) -> Array:
    """(q1, q2) [rad] of a revolute two-link arm whose tip is at p = (x, y) [m]; elbow = ±1 picks
    the sign of q2."""
    x, y = p
    a1, a2 = arm.lengths
    c2 = (x**2 + y**2 - a1**2 - a2**2) / (2 * a1 * a2)
    q2 = elbow * jnp.arccos(jnp.clip(c2, -1.0, 1.0))
    q1 = jnp.arctan2(y, x) - jnp.arctan2(a2 * jnp.sin(q2), a1 + a2 * jnp.cos(q2))
    return jnp.stack([q1, q2])
