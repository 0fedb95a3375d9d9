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

from diffforce.fields import NON_NEGATIVE, POSITIVE, Field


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
        tool_rotation, tool_translation: (3, 3), (3,) the tool mount in the last link's frame (the
            flange and any fixed tool transform).
        tool_length: a probe of this length [m] along the mount's z axis; its end is the tool point,
            the centre of the spherical tip of `tip_radius` [m] that touches surfaces.
        payload_mass, payload_com: a point mass [kg] held at payload_com (3,) [m] in the mount's frame.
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
    tool_length: Array
    tip_radius: Array
    payload_mass: Array
    payload_com: Array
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

    def fields(self) -> tuple[Field, ...]:
        """The parameters studies vary (docs/spec.md §12.4): per joint i (1-based) the mass of the
        link it moves, its armature and friction; the payload, the tool and gravity."""
        per_joint = []
        for key, unit_r, unit_p, rule, text in (
                ("mass", "kg", "kg", POSITIVE, "mass of the link moved by joint {i} ({link})"),
                ("armature", "kg m²", "kg", NON_NEGATIVE, "rotor inertia reflected to joint {i} ({joint})"),
                ("damping", "N m s/rad", "N s/m", NON_NEGATIVE, "viscous friction of joint {i} ({joint})"),
                ("friction", "N m", "N", NON_NEGATIVE, "Coulomb friction of joint {i} ({joint})")):
            per_joint += [Field(f"{key}_{i + 1}", (key, i), unit_p if self.prismatic[i] else unit_r,
                                text.format(i=i + 1, link=self.links[i], joint=self.names[i]), rule)
                          for i in range(self.dof)]
        return (*per_joint,
                Field("payload", ("payload_mass",), "kg", "point mass held by the tool", NON_NEGATIVE),
                *(Field(f"payload_{c}", ("payload_com", k), "m", f"payload position along the tool mount's {c} axis")
                  for k, c in enumerate("xyz")),
                Field("tool_length", ("tool_length",), "m", "probe length along the tool mount's z axis", NON_NEGATIVE),
                Field("tip_radius", ("tip_radius",), "m", "radius of the probe's spherical tip", NON_NEGATIVE),
                Field("joint_slip_speed", ("slip_speed",), "rad/s", "velocity scale of the tanh smoothing joint friction",
                      POSITIVE),
                Field("g", ("gravity", 2), "m/s²", "gravitational acceleration along world z (-9.81: down)"))


# 3-vectors and 3×3 matrices as arrays, but every product written as elementwise multiplies and
# sums: XLA on CPU fuses those into the one kernel of a rollout's step, while each 3×3 matmul
# (a dot) or LAPACK call would be a kernel of its own (measured 13× slower per step).

def _v(x):
    return x


def _m(x):
    return x


def _add(a, b):
    return a + b


def _sub(a, b):
    return a - b


def _scale(s, a):
    return s * a


def _dot(a, b):
    return jnp.sum(a * b)


def _cross(a, b):
    return jnp.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _mv(R, a):
    return jnp.sum(R * a[None, :], axis=1)


def _mtv(R, a):
    return jnp.sum(R * a[:, None], axis=0)


def _mm(A, B):
    return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)


def _rotation(axis, angle):
    """Rotation by `angle` about the unit `axis` (Rodrigues), as rows of scalars."""
    x, y, z = axis[0], axis[1], axis[2]
    c, s = jnp.cos(angle), jnp.sin(angle)
    t = 1.0 - c
    return jnp.stack([jnp.stack([c + x * x * t, x * y * t - z * s, x * z * t + y * s]),
                      jnp.stack([y * x * t + z * s, c + y * y * t, y * z * t - x * s]),
                      jnp.stack([z * x * t - y * s, z * y * t + x * s, c + z * z * t])])


def _transforms(arm: SpatialArm, q) -> list:
    """(R, p) of link i's frame in link i-1's frame for each joint, as tuples of scalars."""
    out = []
    for i in range(arm.dof):
        R_f, p_f, a = _m(arm.placement_rotation[i]), _v(arm.placement_translation[i]), _v(arm.axis[i])
        if arm.prismatic[i]:
            out.append((R_f, _add(p_f, _mv(R_f, _scale(q[i], a)))))
        else:
            out.append((_mm(R_f, _rotation(a, q[i])), p_f))
    return out


def joint_transforms(arm: SpatialArm, q) -> list[tuple[Array, Array]]:
    """(R, p) of link i's frame in link i-1's frame for each joint, at joint positions q (n,)."""
    return _transforms(arm, q)


def _poses(arm: SpatialArm, q):
    R, p = _m(arm.base_rotation), _v(arm.base_translation)
    poses = []
    for R_i, p_i in _transforms(arm, q):
        p = _add(p, _mv(R, p_i))
        R = _mm(R, R_i)
        poses.append((R, p))
    R_tool = _mm(R, _m(arm.tool_rotation))
    tool = (R_tool, _add(p, _add(_mv(R, _v(arm.tool_translation)), _scale(arm.tool_length, R_tool[:, 2]))))
    return poses, tool


def forward_kinematics(arm: SpatialArm, q) -> tuple[list[tuple[Array, Array]], tuple[Array, Array]]:
    """(world pose (R, p) of every link frame, world pose of the tool frame) at q (n,)."""
    return _poses(arm, q)


def tool_pose(arm: SpatialArm, q) -> tuple[Array, Array]:
    """World rotation (3, 3) and position (3,) [m] of the tool frame."""
    return forward_kinematics(arm, q)[1]


def _motion(arm: SpatialArm, i: int, zero):
    """Joint i's motion subspace S_i as (angular, linear) 3-vectors in its link's frame."""
    a, z = arm.axis[i], jnp.zeros(3, arm.axis.dtype)
    return (z, a) if arm.prismatic[i] else (a, z)


def _to_child(R, p, w, v):
    """Motion (w, v) of the parent's frame, expressed at the child's frame (R, p in the parent)."""
    return _mtv(R, w), _mtv(R, _add(v, _cross(w, p)))


def _to_parent(R, p, n, f):
    """Force (n, f) at the child's frame (R, p in the parent), expressed at the parent's frame."""
    f_p = _mv(R, f)
    return _add(_mv(R, n), _cross(p, f_p)), f_p


def _body(arm: SpatialArm, i: int):
    """Mass, centre of mass and rotational inertia about it of link i, the payload folded into the last."""
    m, c, Ic = arm.mass[i], arm.com[i], arm.inertia[i]
    if i < arm.dof - 1:
        return m, c, Ic
    m_p = arm.payload_mass
    c_p = arm.tool_translation + _mv(arm.tool_rotation, arm.payload_com)  # in the last link's frame
    total = m + m_p
    c_new = (m * c + m_p * c_p) / total
    shift = lambda mass, d: mass * (_dot(d, d) * jnp.eye(3, dtype=d.dtype) - d[:, None] * d[None, :])
    return total, c_new, Ic + shift(m, c - c_new) + shift(m_p, c_p - c_new)


def _body_force(arm: SpatialArm, i: int, w, v, dw, dv):
    """I_i a_i + v_i ×* I_i v_i: the force link i needs for its spatial velocity (w, v) and
    acceleration (dw, dv), at its frame's origin."""
    m, c, Ic = _body(arm, i)
    # momentum at the origin: h = m (v + w × c), L = Ic w + c × h
    h = _scale(m, _add(v, _cross(w, c)))
    L = _add(_mv(Ic, w), _cross(c, h))
    # rate of change of momentum for acceleration (dw, dv), plus the velocity-product terms
    dh = _scale(m, _add(dv, _cross(dw, c)))
    dL = _add(_mv(Ic, dw), _cross(c, dh))
    return _add(_add(dL, _cross(w, L)), _cross(v, h)), _add(dh, _cross(w, h))


def _rnea(arm: SpatialArm, q, dq, ddq, gravity: bool):
    zero = jnp.zeros((), arm.mass.dtype)
    z = jnp.zeros(3, arm.mass.dtype)
    g_base = _mtv(arm.base_rotation, arm.gravity) if gravity else z
    w, v, dw, dv = z, z, z, _scale(-1.0, g_base)  # gravity as an upward acceleration of the base
    transforms = _transforms(arm, q)
    forces = []
    for i, (R, p) in enumerate(transforms):
        s_w, s_v = _motion(arm, i, zero)
        w, v = _to_child(R, p, w, v)
        dw, dv = _to_child(R, p, dw, dv)
        jw, jv = _scale(dq[i], s_w), _scale(dq[i], s_v)
        w, v = _add(w, jw), _add(v, jv)
        # a_i = X a_{i-1} + S q̈ + v_i ×m (S q̇)
        dw = _add(_add(dw, _scale(ddq[i], s_w)), _cross(w, jw))
        dv = _add(_add(_add(dv, _scale(ddq[i], s_v)), _cross(w, jv)), _cross(v, jw))
        forces.append(_body_force(arm, i, w, v, dw, dv))
    tau = [None] * arm.dof
    carried = None
    for i in reversed(range(arm.dof)):
        n_i, f_i = forces[i]
        if carried is not None:
            n_i, f_i = _add(n_i, carried[0]), _add(f_i, carried[1])
        s_w, s_v = _motion(arm, i, zero)
        tau[i] = _dot(s_w, n_i) + _dot(s_v, f_i)
        carried = _to_parent(*transforms[i], n_i, f_i)
    return tau


def rnea(arm: SpatialArm, q, dq, ddq, gravity: bool = True) -> Array:
    """Joint forces τ (n,) [N m or N] for accelerations ddq at (q, dq): M q̈ + C q̇ + G, without the
    armature and the joint friction (see `inverse_dynamics`)."""
    return jnp.stack(_rnea(arm, q, dq, ddq, gravity))


def _mass_rows(arm: SpatialArm, q):
    """M(q) plus the armature, as rows of scalars (the composite-rigid-body algorithm)."""
    n = arm.dof
    zero = jnp.zeros((), arm.mass.dtype)
    transforms = _transforms(arm, q)
    # composite inertia of the subtree of each link at its frame: (mass, first moment m c,
    # rotational inertia about the frame's origin)
    comp = []
    for i in range(n):
        m, c, Ic = _body(arm, i)
        eye = jnp.eye(3, dtype=arm.mass.dtype)
        J = Ic + m * (_dot(c, c) * eye - c[:, None] * c[None, :])
        comp.append([m, _scale(m, c), J])
    for i in reversed(range(1, n)):  # add each subtree into its parent's frame
        R, p = transforms[i]
        m, mc, J = comp[i]
        mc_p = _mv(R, mc)
        J_rot = _mm(_mm(R, J), R.T)
        eye = jnp.eye(3, dtype=arm.mass.dtype)
        # parallel axis for a body whose first moment about the child origin is mc_p, shifted by p
        J_p = (J_rot + m * (_dot(p, p) * eye - p[:, None] * p[None, :])
               + 2 * _dot(p, mc_p) * eye - p[:, None] * mc_p[None, :] - mc_p[:, None] * p[None, :])
        parent = comp[i - 1]
        parent[0] = parent[0] + m
        parent[1] = parent[1] + m * p + mc_p
        parent[2] = parent[2] + J_p
    rows = [[None] * n for _ in range(n)]
    for i in range(n):
        m, mc, J = comp[i]
        s_w, s_v = _motion(arm, i, zero)
        # force of the composite body for unit motion S_i: F = I^c S_i
        n_f = _add(_mv(J, s_w), _cross(mc, s_v))
        f_f = _sub(_scale(m, s_v), _cross(mc, s_w))
        j = i
        while True:
            t_w, t_v = _motion(arm, j, zero)
            rows[i][j] = rows[j][i] = _dot(t_w, n_f) + _dot(t_v, f_f)
            if j == 0:
                break
            n_f, f_f = _to_parent(*transforms[j], n_f, f_f)
            j -= 1
    for i in range(n):
        rows[i][i] = rows[i][i] + arm.armature[i]
    return rows


def mass_matrix(arm: SpatialArm, q) -> Array:
    """M(q) (n, n) [kg m² or kg]: the composite-rigid-body algorithm, plus the armature."""
    return jnp.stack([jnp.stack(r) for r in _mass_rows(arm, q)])


def _cholesky(A, floor=None):
    """Lower Cholesky factor of a symmetric positive definite A (rows of scalars), unrolled; with a
    floor, pivots below it are raised to it (a positive semi-definite A gives a finite factor)."""
    n = len(A)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = A[j][j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = jnp.sqrt(d if floor is None else jnp.maximum(d, floor))
        inv = 1.0 / L[j][j]
        for i in range(j + 1, n):
            L[i][j] = (A[i][j] - sum(L[i][k] * L[j][k] for k in range(j))) * inv
    return L


def _cholesky_solve(L, b):
    n = len(b)
    y = []
    for i in range(n):
        y.append((b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return x


def _solve_spd(A, b):
    """x with A x = b for a symmetric positive definite A (rows of scalars): Cholesky, unrolled."""
    return _cholesky_solve(_cholesky(A), b)


def cholesky(A: Array):
    """The Cholesky factor of a symmetric positive definite A (n, n), as rows of scalars, without
    LAPACK (it fuses into a rollout's step); `solve` uses it for any number of right-hand sides."""
    return _cholesky([[A[i, j] for j in range(A.shape[0])] for i in range(A.shape[0])])


def solve(L, B: Array) -> Array:
    """A⁻¹ B from A's factor L = cholesky(A), for B (n,) or (n, k)."""
    return jnp.stack(_cholesky_solve(L, [B[i] for i in range(B.shape[0])]))  # rows of B: scalars or vectors


def solve_spd(A: Array, B: Array) -> Array:
    """A⁻¹ B for a symmetric positive definite A (n, n) and B (n,) or (n, k)."""
    return solve(cholesky(A), B)


def manipulability(arm: SpatialArm, q) -> Array:
    """How far the tool is from a singular configuration, scale-free in [0, 1]: √det(A)/(tr(A)/6)³
    for A = J̃ J̃ᵀ, J̃ the tool Jacobian with its angular rows scaled by the length L that gives them
    the linear rows' mean square (L = √(tr J_v J_vᵀ / tr J_ω J_ωᵀ), so no unit is favoured). 1 when
    every direction moves alike, about σ_min/σ_typical near a singularity: the planar arms' |det J|
    analogue (Panda and UR5 at their ready poses: 0.22 and 0.18; the UR5's wrist singularity 1e-4).
    Arms of fewer than 6 joints use their translational rows only (and fewer than 3, the n × n
    Gram matrix J_vᵀ J_v of the directions they can move in)."""
    J = tool_jacobian(arm, q)
    if arm.dof < 6:
        J = J[:3] if arm.dof >= 3 else J[:3].T
    else:
        L = jnp.sqrt(jnp.sum(J[:3] ** 2) / jnp.sum(J[3:] ** 2))
        J = jnp.concatenate([J[:3], L * J[3:]])
    k = J.shape[0]
    A = jnp.sum(J[:, None, :] * J[None, :, :], axis=2)
    mean = jnp.trace(A) / k
    L = _cholesky([[A[i, j] for j in range(k)] for i in range(k)], floor=mean * jnp.finfo(A.dtype).eps ** 2)
    root_det = 1.0
    for i in range(k):
        root_det = root_det * L[i][i]
    return root_det / mean ** (k / 2)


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
    h = _rnea(arm, q, dq, jnp.zeros_like(q), True)
    friction = joint_friction(arm, dq)
    rhs = [tau[i] - h[i] - friction[i] for i in range(arm.dof)]
    return jnp.stack(_solve_spd(_mass_rows(arm, q), rhs))


def tool_jacobian(arm: SpatialArm, q) -> Array:
    """(6, n) geometric Jacobian of the tool point: linear velocity rows, then angular, world axes."""
    poses, (_, p_tool) = _poses(arm, q)
    cols = []
    for i, (R, p) in enumerate(poses):
        axis = _mv(R, _v(arm.axis[i]))  # joint i's axis in the world (the joint frame's axes are link i's)
        zeros = jnp.zeros(3, arm.mass.dtype)
        cols.append(jnp.concatenate([axis, zeros] if arm.prismatic[i] else [_cross(axis, p_tool - p), axis]))
    return jnp.stack(cols, axis=1)


def tool_jdot_qdot(arm: SpatialArm, q, dq) -> Array:
    """J̇ q̇ (6,): the tool point's classical acceleration at q̈ = 0, linear then angular."""
    return jax.jvp(lambda x: tool_jacobian(arm, x) @ dq, (q,), (dq,))[1]


def kinetic_energy(arm: SpatialArm, q, dq) -> Array:
    """½ q̇ᵀ M q̇ [J] (armature included)."""
    return 0.5 * dq @ mass_matrix(arm, q) @ dq


def potential_energy(arm: SpatialArm, q) -> Array:
    """-Σ m_i g·c_i [J], the centres of mass in the world."""
    poses, _ = _poses(arm, q)
    bodies = [_body(arm, i) for i in range(arm.dof)]
    return -sum(m * _dot(_v(arm.gravity), _add(p, _mv(R, c))) for (m, c, _), (R, p) in zip(bodies, poses))
