"""Spatial serial arms: rigid-body dynamics of a fixed-base chain of n joints in 3-D (docs/spec.md §12).

A `SpatialArm` is a pytree of arrays (every physical parameter traced: link masses, centres of mass
and inertias, the payload, the tool, joint armature and friction, gravity) plus static joint kinds
and names. The algorithms are Featherstone's, written with 3-vectors in each link's own frame:

- `forward_kinematics`: the world pose of every joint frame and of the tool frame;
- `rnea`: inverse dynamics τ = M(q) q̈ + C(q, q̇) q̇ + G(q) (the recursive Newton-Euler algorithm);
- `mass_matrix`: M(q) from the composite-rigid-body algorithm, plus the armature;
- `bias`, `gravity`: C(q, q̇) q̇ + G(q) and G(q);
- `forward_dynamics`: q̈ from τ, by a Cholesky solve of M;
- `tool_jacobian`, `tool_jdot_qdot`: the tool point's geometric Jacobian (linear rows first, world
  axes) and J̇ q̇, by forward-mode autodiff of its velocity.

Spatial motion vectors are (ω, v) and force vectors (n, f), both at the link frame's origin in its
own axes. A joint i moves link i relative to link i-1 (link -1 is the fixed base): the child frame
is the parent frame times the fixed placement (R_i, p_i) times the joint's motion about (or along)
its unit axis a_i, expressed in the child frame.
"""
import dataclasses

import jax
import jax.numpy as jnp
from jax import Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SpatialArm:
    """A fixed-base serial chain of n joints, each with the link it moves.

    Arguments (arrays; n joints):
        placement_rotation: (n, 3, 3) rotation of joint i's frame in link i-1's frame (link -1: the base).
        placement_translation: (n, 3) origin of joint i's frame in link i-1's frame [m].
        axis: (n, 3) unit joint axis in joint i's frame.
        mass: (n,) mass of link i, fixed children lumped in [kg].
        com: (n, 3) its centre of mass in link i's frame [m].
        inertia: (n, 3, 3) its rotational inertia about the centre of mass, link i's axes [kg m²].
        armature: (n,) rotor inertia reflected to each joint [kg m² or kg], added to M's diagonal.
        damping: (n,) viscous joint friction [N m s/rad or N s/m].
        friction: (n,) Coulomb joint friction [N m or N], smoothed by tanh(q̇/slip_speed).
        slip_speed: velocity scale of that smoothing [rad/s].
        tool_rotation, tool_translation: (3, 3), (3,) the tool frame in the last link's frame; the
            tool point (the contact point) is its origin.
        base_rotation, base_translation: (3, 3), (3,) the base in the world frame.
        gravity: (3,) gravitational acceleration in the world frame [m/s²].
        lower, upper, velocity_limit, effort_limit: (n,) joint limits from the URDF.
    Static:
        prismatic: (n,) whether each joint slides (else it turns).
        names: (n,) joint names; links: (n,) names of the links they move; name: the robot's.
    """

    placement_rotation: Array
    placement_translation: Array
    axis: Array
    mass: Array
    com: Array
    inertia: Array
    armature: Array
    damping: Array
    friction: Array
    slip_speed: Array
    tool_rotation: Array
    tool_translation: Array
    base_rotation: Array
    base_translation: Array
    gravity: Array
    lower: Array
    upper: Array
    velocity_limit: Array
    effort_limit: Array
    prismatic: tuple = dataclasses.field(metadata=dict(static=True))
    names: tuple = dataclasses.field(metadata=dict(static=True))
    links: tuple = dataclasses.field(metadata=dict(static=True))
    name: str = dataclasses.field(default="arm", metadata=dict(static=True))

    @property
    def dof(self) -> int:
        return len(self.prismatic)

    def replace(self, **changes) -> "SpatialArm":
        return dataclasses.replace(self, **changes)


def _skew_rotation(axis, angle):
    """Rotation by `angle` about the unit `axis` (Rodrigues)."""
    x, y, z = axis[0], axis[1], axis[2]
    c, s = jnp.cos(angle), jnp.sin(angle)
    t = 1.0 - c
    return jnp.stack([
        jnp.stack([c + x * x * t, x * y * t - z * s, x * z * t + y * s]),
        jnp.stack([y * x * t + z * s, c + y * y * t, y * z * t - x * s]),
        jnp.stack([z * x * t - y * s, z * y * t + x * s, c + z * z * t]),
    ])


def joint_transforms(arm: SpatialArm, q) -> list[tuple[Array, Array]]:
    """(R, p) of link i's frame in link i-1's frame for each joint, at joint positions q (n,)."""
    out = []
    for i in range(arm.dof):
        R_f, p_f, a = arm.placement_rotation[i], arm.placement_translation[i], arm.axis[i]
        if arm.prismatic[i]:
            out.append((R_f, p_f + R_f @ (a * q[i])))
        else:
            out.append((R_f @ _skew_rotation(a, q[i]), p_f))
    return out


def forward_kinematics(arm: SpatialArm, q) -> tuple[list[tuple[Array, Array]], tuple[Array, Array]]:
    """(world pose (R, p) of every link frame, world pose of the tool frame) at q (n,)."""
    R, p = arm.base_rotation, arm.base_translation
    poses = []
    for R_i, p_i in joint_transforms(arm, q):
        p = p + R @ p_i
        R = R @ R_i
        poses.append((R, p))
    tool = (R @ arm.tool_rotation, p + R @ arm.tool_translation)
    return poses, tool


def tool_pose(arm: SpatialArm, q) -> tuple[Array, Array]:
    """World rotation (3, 3) and position (3,) [m] of the tool frame."""
    return forward_kinematics(arm, q)[1]


def _motion(arm: SpatialArm, i: int):
    """Joint i's motion subspace S_i as (angular, linear) 3-vectors in its link's frame."""
    a, zero = arm.axis[i], jnp.zeros(3, arm.axis.dtype)
    return (zero, a) if arm.prismatic[i] else (a, zero)


def _to_child(R, p, w, v):
    """Motion (w, v) of the parent's frame, expressed at the child's frame (R, p in the parent)."""
    w_c = R.T @ w
    return w_c, R.T @ (v + jnp.cross(w, p))


def _to_parent(R, p, n, f):
    """Force (n, f) at the child's frame (R, p in the parent), expressed at the parent's frame."""
    f_p = R @ f
    return R @ n + jnp.cross(p, f_p), f_p


def _body_force(arm: SpatialArm, i: int, w, v, dw, dv):
    """I_i a_i + v_i ×* I_i v_i: the force link i needs for its spatial velocity (w, v) and
    acceleration (dw, dv), at its frame's origin."""
    m, c, Ic = arm.mass[i], arm.com[i], arm.inertia[i]
    # momentum at the origin: h = m (v + w × c), L = Ic w + c × h
    h = m * (v + jnp.cross(w, c))
    L = Ic @ w + jnp.cross(c, h)
    # rate of change of momentum for acceleration (dw, dv), plus the velocity-product terms
    dh = m * (dv + jnp.cross(dw, c))
    dL = Ic @ dw + jnp.cross(c, dh)
    return dL + jnp.cross(w, L) + jnp.cross(v, h), dh + jnp.cross(w, h)


def rnea(arm: SpatialArm, q, dq, ddq, gravity: bool = True) -> Array:
    """Joint forces τ (n,) [N m or N] for accelerations ddq at (q, dq): M q̈ + C q̇ + G, without the
    armature and the joint friction (see `inverse_dynamics`)."""
    dtype = q.dtype
    g_base = arm.base_rotation.T @ arm.gravity if gravity else jnp.zeros(3, dtype)
    w, v = jnp.zeros(3, dtype), jnp.zeros(3, dtype)
    dw, dv = jnp.zeros(3, dtype), -g_base  # gravity as an upward acceleration of the base
    transforms = joint_transforms(arm, q)
    forces = []
    for i, (R, p) in enumerate(transforms):
        s_w, s_v = _motion(arm, i)
        w, v = _to_child(R, p, w, v)
        dw, dv = _to_child(R, p, dw, dv)
        jw, jv = s_w * dq[i], s_v * dq[i]
        w, v = w + jw, v + jv
        # a_i = X a_{i-1} + S q̈ + v_i ×m (S q̇)
        dw = dw + s_w * ddq[i] + jnp.cross(w, jw)
        dv = dv + s_v * ddq[i] + jnp.cross(w, jv) + jnp.cross(v, jw)
        forces.append(_body_force(arm, i, w, v, dw, dv))
    tau = [None] * arm.dof
    n_c = f_c = None
    for i in reversed(range(arm.dof)):
        n_i, f_i = forces[i]
        if n_c is not None:
            n_i, f_i = n_i + n_c, f_i + f_c
        s_w, s_v = _motion(arm, i)
        tau[i] = s_w @ n_i + s_v @ f_i
        n_c, f_c = _to_parent(*transforms[i], n_i, f_i)
    return jnp.stack(tau)


def mass_matrix(arm: SpatialArm, q) -> Array:
    """M(q) (n, n) [kg m² or kg]: the composite-rigid-body algorithm, plus the armature."""
    n = arm.dof
    transforms = joint_transforms(arm, q)
    # composite inertia of the subtree of each link, at its frame: (mass, first moment m c, rotational
    # inertia about the frame's origin)
    comp = []
    for i in range(n):
        m, c, Ic = arm.mass[i], arm.com[i], arm.inertia[i]
        comp.append([m, m * c, Ic + m * (jnp.dot(c, c) * jnp.eye(3, dtype=q.dtype) - jnp.outer(c, c))])
    for i in reversed(range(1, n)):  # add each subtree into its parent's frame
        R, p = transforms[i]
        m, mc, J = comp[i]
        mc_p = R @ mc
        J_rot = R @ J @ R.T
        # parallel axis for a body whose first moment about the child origin is mc_p, shifted by p
        shift = m * (jnp.dot(p, p) * jnp.eye(3, dtype=q.dtype) - jnp.outer(p, p))
        cross = 2 * jnp.dot(p, mc_p) * jnp.eye(3, dtype=q.dtype) - jnp.outer(p, mc_p) - jnp.outer(mc_p, p)
        comp[i - 1][0] = comp[i - 1][0] + m
        comp[i - 1][1] = comp[i - 1][1] + m * p + mc_p
        comp[i - 1][2] = comp[i - 1][2] + J_rot + shift + cross
    rows = [[None] * n for _ in range(n)]
    for i in range(n):
        m, mc, J = comp[i]
        s_w, s_v = _motion(arm, i)
        # force of the composite body for unit motion S_i: F = I^c S_i
        n_f = J @ s_w + jnp.cross(mc, s_v)
        f_f = m * s_v - jnp.cross(mc, s_w)
        j = i
        while True:
            t_w, t_v = _motion(arm, j)
            rows[i][j] = rows[j][i] = t_w @ n_f + t_v @ f_f
            if j == 0:
                break
            n_f, f_f = _to_parent(*transforms[j], n_f, f_f)
            j -= 1
    return jnp.stack([jnp.stack(r) for r in rows]) + jnp.diag(arm.armature)


def bias(arm: SpatialArm, q, dq) -> Array:
    """C(q, q̇) q̇ + G(q) (n,): Coriolis, centrifugal and gravity forces."""
    return rnea(arm, q, dq, jnp.zeros_like(q))


def gravity(arm: SpatialArm, q) -> Array:
    """G(q) (n,)."""
    return rnea(arm, q, jnp.zeros_like(q), jnp.zeros_like(q))


def joint_friction(arm: SpatialArm, dq) -> Array:
    """Viscous plus smoothed Coulomb joint friction (n,), opposing the motion."""
    return arm.damping * dq + arm.friction * jnp.tanh(dq / arm.slip_speed)


def inverse_dynamics(arm: SpatialArm, q, dq, ddq) -> Array:
    """τ = (M + armature) q̈ + C q̇ + G + joint friction."""
    return rnea(arm, q, dq, ddq) + arm.armature * ddq + joint_friction(arm, dq)


def forward_dynamics(arm: SpatialArm, q, dq, tau) -> Array:
    """q̈ (n,) from the joint forces τ: (M + armature) q̈ = τ - C q̇ - G - joint friction."""
    M = mass_matrix(arm, q)
    rhs = tau - bias(arm, q, dq) - joint_friction(arm, dq)
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(M), rhs)


def tool_jacobian(arm: SpatialArm, q) -> Array:
    """(6, n) geometric Jacobian of the tool point: linear velocity rows, then angular, world axes."""
    poses, (_, p_tool) = forward_kinematics(arm, q)
    cols = []
    for i, (R, p) in enumerate(poses):
        axis = R @ arm.axis[i]  # joint i's axis in the world (the joint frame's axes are link i's)
        if arm.prismatic[i]:
            cols.append(jnp.concatenate([axis, jnp.zeros(3, q.dtype)]))
        else:
            cols.append(jnp.concatenate([jnp.cross(axis, p_tool - p), axis]))
    return jnp.stack(cols, axis=1)


def tool_jdot_qdot(arm: SpatialArm, q, dq) -> Array:
    """J̇ q̇ (6,): the tool point's classical acceleration at q̈ = 0, linear then angular."""
    return jax.jvp(lambda x: tool_jacobian(arm, x) @ dq, (q,), (dq,))[1]


def kinetic_energy(arm: SpatialArm, q, dq) -> Array:
    """½ q̇ᵀ M q̇ [J] (armature included)."""
    return 0.5 * dq @ mass_matrix(arm, q) @ dq


def potential_energy(arm: SpatialArm, q) -> Array:
    """-Σ m_i g·c_i [J], the centres of mass in the world."""
    poses, _ = forward_kinematics(arm, q)
    return -sum(arm.mass[i] * (arm.gravity @ (p + R @ arm.com[i])) for i, (R, p) in enumerate(poses))
