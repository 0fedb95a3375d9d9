"""Spatial serial arms: rigid-body dynamics of a fixed-base chain of n joints in 3-D (docs/spec.md §12).

A `SpatialArm` is a pytree of arrays (every physical parameter traced: link masses, centres of mass
and inertias, the payload, the tool, joint armature and friction, gravity) plus static joint kinds
and names.

A joint i moves link i relative to link i-1 (link -1 is the fixed base): the child frame is the
parent frame times the fixed placement (R_i, p_i) times the joint's motion about (or along) its
unit axis a_i, expressed in the child frame.

- `forward_kinematics`: the world pose of every link frame and of the tool frame;
- `rnea`: inverse dynamics τ = M(q) q̈ + C(q, q̇) q̇ + G(q) (the recursive Newton-Euler algorithm,
  its passes as `lax.scan`s over the links);
- `mass_matrix`: M(q) from the composite-rigid-body algorithm in the world frame, plus the armature;
- `bias`, `gravity`: C(q, q̇) q̇ + G(q) and G(q);
- `forward_dynamics`: q̈ from τ, by a Cholesky solve of M;
- `tool_jacobian`, `tool_jdot_qdot`: the tool point's geometric Jacobian (linear rows first, world
  axes) and J̇ q̇, by forward-mode autodiff of its velocity.

The graph does not grow with n where it need not: written joint by joint, RNEA and CRBA unrolled
into a Panda impedance rollout of 26k HLO lines whose reverse-mode gradient took 6 minutes to
compile. As scans over the links (RNEA) and sums over subtrees (CRBA) they compile 3-5x faster,
run as fast or faster, and stay fast under vmap and forward-mode autodiff (docs/spec.md §12.2).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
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
        stribeck: (n,) the static friction's excess over the Coulomb level [N m or N]: the Stribeck
            term stribeck·exp(-(q̇/stribeck_speed)²)·tanh(q̇/slip_speed) (0: none).
        stribeck_speed: the velocity over which that excess decays [rad/s].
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
    stribeck: Array
    stribeck_speed: Array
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

    can_be_singular = True  # the tool Jacobian loses rank (stretched out, wrist aligned)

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
                # 0 only where the joint has armature (consistent_bodies)
                ("mass", "kg", "kg", NON_NEGATIVE, "mass of the link moved by joint {i} ({link})"),
                ("armature", "kg m²", "kg", NON_NEGATIVE, "rotor inertia reflected to joint {i} ({joint})"),
                ("damping", "N m s/rad", "N s/m", NON_NEGATIVE, "viscous friction of joint {i} ({joint})"),
                ("friction", "N m", "N", NON_NEGATIVE, "Coulomb friction of joint {i} ({joint})"),
                ("stribeck", "N m", "N", NON_NEGATIVE, "static friction's excess over Coulomb of joint {i} ({joint})")):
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
                Field("stribeck_speed", ("stribeck_speed",), "rad/s", "velocity over which the static friction's "
                      "excess decays (the Stribeck speed)", POSITIVE),
                Field("g", ("gravity", 2), "m/s²", "gravitational acceleration along world z (-9.81: down)"))



# Arrays of 3-vectors (..., 3) and 3×3 matrices (..., 3, 3); every product is written as
# elementwise multiplies and sums, which XLA on CPU fuses into a rollout's step (each small dot or
# LAPACK call would be a kernel of its own).

# The physical-consistency rule's tolerance on an inertia's principal moments, relative to its
# trace, plus a floor [kg m²]: URDFs round their inertias (a thin rod's ixx = iyy + izz is off in the
# last digit; a point mass's zero comes out as ±1e-20).
INERTIA_RTOL, INERTIA_ATOL = 1e-6, 1e-12
CONSISTENCY = ("symmetric, its principal moments >= 0 and each at most the sum of the other two "
               "(the triangle inequalities)")


def consistent_inertia(inertia):
    """Whether each rotational inertia (..., 3, 3) about a centre of mass is a real body's:
    symmetric, its principal moments obeying the triangle inequalities J_k <= J_i + J_j (which
    makes it positive semidefinite too), to INERTIA_RTOL. NumPy or JAX arrays (traced: `valid`).

    The triangle inequalities are Σ = tr(I)/2·1 - I (the body's second moment of mass, Σ = ∫ρ r rᵀ)
    positive semidefinite, tested by its principal minors: no eigen-solver, which deadlocked in
    shard_map (sweep rows)."""
    xp = np if isinstance(inertia, np.ndarray) else jnp
    I = xp.asarray(inertia)
    trace = I[..., 0, 0] + I[..., 1, 1] + I[..., 2, 2]
    tol = INERTIA_RTOL * xp.abs(trace) + INERTIA_ATOL
    sym = 0.5 * (I + xp.swapaxes(I, -1, -2))
    symmetric = xp.all(xp.abs(I - sym) <= tol[..., None, None], axis=(-2, -1))
    S = (0.5 * trace + tol)[..., None, None] * xp.eye(3) - sym
    d = [S[..., k, k] for k in range(3)]
    minors2 = [S[..., i, i] * S[..., j, j] - S[..., i, j] ** 2 for i, j in ((0, 1), (0, 2), (1, 2))]
    det = (S[..., 0, 0] * minors2[2] - S[..., 0, 1] * (S[..., 0, 1] * S[..., 2, 2] - S[..., 0, 2] * S[..., 1, 2])
           + S[..., 0, 2] * (S[..., 0, 1] * S[..., 1, 2] - S[..., 0, 2] * S[..., 1, 1]))
    ok = symmetric & (det >= 0)
    for m in (*d, *minors2):
        ok = ok & (m >= 0)
    return ok


def consistent_bodies(arm: SpatialArm):
    """(n,) whether each link is a physical body: mass > 0 (0 where its joint has armature, which
    then gives the joint its inertia, and then no rotational inertia either) and a consistent
    inertia (`consistent_inertia`); and the payload's mass >= 0. Leading axes allowed."""
    xp = np if isinstance(arm.mass, np.ndarray) else jnp
    inertia_ok = consistent_inertia(arm.inertia)
    massless = (arm.mass == 0) & (arm.armature > 0) & xp.all(arm.inertia == 0, axis=(-2, -1))
    return (arm.mass > 0) | massless, inertia_ok, arm.payload_mass >= 0


def _mv(R, a):
    return jnp.sum(R * a[..., None, :], axis=-1)


def _mtv(R, a):
    return jnp.sum(R * a[..., :, None], axis=-2)


def _mm(A, B):
    return jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _cross(a, b):
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _rotations(axis, angle):
    """Rotations by `angle` (n,) about the unit axes (n, 3) (Rodrigues): (n, 3, 3)."""
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    c, s = jnp.cos(angle), jnp.sin(angle)
    t = 1.0 - c
    return jnp.stack([jnp.stack([c + x * x * t, x * y * t - z * s, x * z * t + y * s], -1),
                      jnp.stack([y * x * t + z * s, c + y * y * t, y * z * t - x * s], -1),
                      jnp.stack([z * x * t - y * s, z * y * t + x * s, c + z * z * t], -1)], -2)


def _prismatic(arm: SpatialArm) -> Array:
    return jnp.asarray(arm.prismatic, bool)


def joint_transforms(arm: SpatialArm, q) -> tuple[Array, Array]:
    """(R (n, 3, 3), p (n, 3)): link i's frame in link i-1's frame for each joint, at q (n,)."""
    slides = _prismatic(arm)
    R_f = arm.placement_rotation
    R = _mm(R_f, _rotations(arm.axis, jnp.where(slides, 0.0, q)))
    p = arm.placement_translation + _mv(R_f, arm.axis * jnp.where(slides, q, 0.0)[:, None])
    return R, p


def forward_kinematics(arm: SpatialArm, q) -> tuple[tuple[Array, Array], tuple[Array, Array]]:
    """((R (n, 3, 3), p (n, 3)) world poses of the link frames, (R, p) of the tool frame) at q (n,).

    The chain's product is the one sequential part (n small products)."""
    R_rel, p_rel = joint_transforms(arm, q)
    R, p = arm.base_rotation, arm.base_translation
    Rs, ps = [], []
    for i in range(arm.dof):
        p = p + _mv(R, p_rel[i])
        R = _mm(R, R_rel[i])
        Rs.append(R)
        ps.append(p)
    R_tool = _mm(R, arm.tool_rotation)
    tool = (R_tool, p + _mv(R, arm.tool_translation) + arm.tool_length * R_tool[:, 2])
    return (jnp.stack(Rs), jnp.stack(ps)), tool


def tool_pose(arm: SpatialArm, q) -> tuple[Array, Array]:
    """World rotation (3, 3) and position (3,) [m] of the tool frame."""
    return forward_kinematics(arm, q)[1]


def _shift(mass, d):
    """The inertia of a point mass at offset d (..., 3) about the origin: m (|d|² I - d dᵀ)."""
    eye = jnp.eye(3, dtype=d.dtype)
    return mass[..., None, None] * (_dot(d, d)[..., None, None] * eye - d[..., :, None] * d[..., None, :])


def bodies(arm: SpatialArm) -> tuple[Array, Array, Array]:
    """(mass (n,), centre of mass (n, 3) in each link's frame, rotational inertia about it (n, 3, 3)),
    the payload folded into the last link."""
    m, c, Ic = arm.mass[-1], arm.com[-1], arm.inertia[-1]
    m_p = arm.payload_mass
    c_p = arm.tool_translation + _mv(arm.tool_rotation, arm.payload_com)  # in the last link's frame
    total = m + m_p
    c_new = (m * c + m_p * c_p) / jnp.where(total > 0, total, 1.0)  # 0/0: a massless last link
    I_new = Ic + _shift(m, c - c_new) + _shift(m_p, c_p - c_new)
    last = lambda x, value: jnp.concatenate([x[:-1], value[None]])  # not .at[].set: a scatter, slow in derivatives
    return last(arm.mass, total), last(arm.com, c_new), last(arm.inertia, I_new)


def _columns(arm: SpatialArm, axes, origins, points):
    """Geometric Jacobian columns of `points` (k, 3) as if every joint moved each of them: (k, n, 3)
    linear and angular, with `axes`, `origins` (n, 3) the joints' world axes and origins."""
    slides = _prismatic(arm)[None, :, None]
    linear = jnp.where(slides, axes[None], _cross(axes[None], points[:, None] - origins[None]))
    angular = jnp.where(slides, 0.0, axes[None])
    return linear, angular


def _motion_axes(arm: SpatialArm):
    """Each joint's motion subspace S_i (angular, linear) (n, 3) in its link's frame."""
    slides = _prismatic(arm)[:, None]
    return jnp.where(slides, 0.0, arm.axis), jnp.where(slides, arm.axis, 0.0)


def rnea(arm: SpatialArm, q, dq, ddq, gravity: bool = True) -> Array:
    """Joint forces τ (n,) [N m or N] for accelerations ddq at (q, dq): M q̈ + C q̇ + G, without the
    armature and the joint friction (see `inverse_dynamics`).

    The recursive Newton-Euler algorithm with 3-vectors in each link's frame, its two passes as
    `lax.scan`s over the links: the graph is one link's work whatever n. Each joint's transform is
    made inside the outward pass from its q_i: made before it as (n, 3, 3) arrays, a vmapped scan
    transposes them to put the links first, every call (a 64-lane Panda rollout ran 1.6x slower)."""
    s_w, s_v = _motion_axes(arm)
    m, c, Ic = bodies(arm)
    zero = jnp.zeros(3, q.dtype)
    g = _mtv(arm.base_rotation, arm.gravity) if gravity else zero

    def outward(carry, link):  # velocities and accelerations from the base to the tool
        w, v, dw, dv = carry
        R_f, p_f, axis, slides, qi, qd, qdd, s_w, s_v, m, c, Ic = link
        R = _mm(R_f, _rotations(axis, jnp.where(slides, 0.0, qi)))  # this link's frame in its parent's
        p = p_f + _mv(R_f, axis * jnp.where(slides, qi, 0.0))
        w, v = _mtv(R, w), _mtv(R, v + _cross(w, p))  # the parent's motion at this link's frame
        dw, dv = _mtv(R, dw), _mtv(R, dv + _cross(dw, p))
        jw, jv = qd * s_w, qd * s_v
        w, v = w + jw, v + jv
        dw = dw + qdd * s_w + _cross(w, jw)  # a_i = X a_(i-1) + S q̈ + v_i ×m (S q̇)
        dv = dv + qdd * s_v + _cross(w, jv) + _cross(v, jw)
        # the force the link needs, I a + v ×* I v, at its frame's origin: momentum h = m (v + w × c),
        # L = Ic w + c × h, and their rates for the acceleration
        h = m * (v + _cross(w, c))
        L = _mv(Ic, w) + _cross(c, h)
        dh = m * (dv + _cross(dw, c))
        dL = _mv(Ic, dw) + _cross(c, dh)
        return (w, v, dw, dv), (R, p, dL + _cross(w, L) + _cross(v, h), dh + _cross(w, h))

    # gravity as an upward acceleration of the base
    links = (arm.placement_rotation, arm.placement_translation, arm.axis, _prismatic(arm), q, dq, ddq, s_w, s_v, m, c, Ic)
    _, (R, p, n, f) = jax.lax.scan(outward, (zero, zero, zero, -g), links)

    def inward(carry, link):  # forces from the tool to the base
        n_child, f_child = carry
        R, p, s_w, s_v, n, f = link
        n, f = n + n_child, f + f_child
        f_parent = _mv(R, f)
        return (_mv(R, n) + _cross(p, f_parent), f_parent), jnp.sum(s_w * n) + jnp.sum(s_v * f)

    _, tau = jax.lax.scan(inward, (zero, zero), (R, p, s_w, s_v, n, f), reverse=True)
    return tau


def mass_matrix(arm: SpatialArm, q, kinematics=None) -> Array:
    """M(q) (n, n) [kg m² or kg] plus the armature: the composite-rigid-body algorithm in the world
    frame, where a subtree's composite inertia is a sum over its links (no recursion):
    M_ij = S_jᵀ I^c_i S_i for j ≤ i, S the joints' motion axes at the world origin. `kinematics`:
    forward_kinematics(arm, q) when the caller has it (XLA does not merge the two)."""
    n = arm.dof
    (R, p), _ = forward_kinematics(arm, q) if kinematics is None else kinematics
    m, c, Ic = bodies(arm)
    c = p + _mv(R, c)
    inertia = _mm(_mm(R, Ic), jnp.swapaxes(R, -1, -2)) + _shift(m, c)  # about the world origin
    # each subtree's mass, Σ m c and inertia, summed from the tool inwards (n adds, not an n × n mask:
    # 10 % faster batched)
    subtree = [(m[-1], m[-1] * c[-1], inertia[-1])]
    for k in range(n - 2, -1, -1):
        outer = subtree[-1]
        subtree.append((outer[0] + m[k], outer[1] + m[k] * c[k], outer[2] + inertia[k]))
    mass, moment, rotational = (jnp.stack(part[::-1]) for part in zip(*subtree))
    axis = _mv(R, arm.axis)
    slides = _prismatic(arm)[:, None]
    s_w, s_v = jnp.where(slides, 0.0, axis), jnp.where(slides, axis, _cross(p, axis))
    n_f = _mv(rotational, s_w) + _cross(moment, s_v)  # I^c_i S_i: the composite's force for unit q̇_i
    f_f = mass[:, None] * s_v - _cross(moment, s_w)
    M = jnp.sum(s_w[None] * n_f[:, None] + s_v[None] * f_f[:, None], axis=-1)  # [i, j] = S_j · I^c_i S_i
    M = jnp.where(jnp.tril(jnp.ones((n, n), bool)), M, M.T)
    return M + arm.armature[:, None] * jnp.eye(n, dtype=M.dtype)


def bias(arm: SpatialArm, q, dq) -> Array:
    """C(q, q̇) q̇ + G(q) (n,): Coriolis, centrifugal and gravity forces."""
    return rnea(arm, q, dq, jnp.zeros_like(q))


def gravity(arm: SpatialArm, q) -> Array:
    """G(q) (n,)."""
    return rnea(arm, q, jnp.zeros_like(q), jnp.zeros_like(q))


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


def cholesky(A: Array, floor=None):
    """The Cholesky factor of a symmetric positive definite A (n, n), as rows of scalars, without
    LAPACK (it fuses into a rollout's step); `solve` uses it for any number of right-hand sides.
    Scalars, unrolled: 6x faster per step than n rank-one updates of whole arrays, and the graph
    stays small (n³/6 multiplies)."""
    return _cholesky([[A[i, j] for j in range(A.shape[0])] for i in range(A.shape[0])], floor)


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
    factor = cholesky(A, floor=mean * jnp.finfo(A.dtype).eps ** 2)
    root_det = 1.0
    for i in range(k):
        root_det = root_det * factor[i][i]
    # a tool that no joint moves (J = 0: a chain whose tool lies on its one axis) is singular, not 0/0
    return jnp.where(mean > 0, root_det / jnp.where(mean > 0, mean, 1.0) ** (k / 2), 0.0)


def joint_friction(arm: SpatialArm, dq) -> Array:
    """Viscous plus smoothed Coulomb joint friction (n,), opposing the motion, with the Stribeck
    excess of static friction at low speed."""
    level = arm.friction + arm.stribeck * jnp.exp(-jnp.square(dq / arm.stribeck_speed))
    return arm.damping * dq + level * jnp.tanh(dq / arm.slip_speed)


def inverse_dynamics(arm: SpatialArm, q, dq, ddq) -> Array:
    """τ = (M + armature) q̈ + C q̇ + G + joint friction."""
    return rnea(arm, q, dq, ddq) + arm.armature * ddq + joint_friction(arm, dq)


def forward_dynamics(arm: SpatialArm, q, dq, tau, kinematics=None) -> Array:
    """q̈ (n,) from the joint forces τ: (M + armature) q̈ = τ - C q̇ - G - joint friction.
    `kinematics`: forward_kinematics(arm, q) when the caller has it.

    Its derivatives are those of the inverse dynamics ID(arm, q, q̇, q̈) = τ at the q̈ found
    (Carpentier & Mansard 2018): dq̈ = M⁻¹ (dτ - ∂ID/∂(arm, q, q̇) d(arm, q, q̇)), one RNEA's
    derivative and a solve with M's factor instead of differentiating CRBA, the Cholesky
    factorisation and both solves; reverse mode transposes that rule."""
    return _forward_dynamics(arm, q, dq, tau, forward_kinematics(arm, q) if kinematics is None else kinematics)


def _accelerations(arm, q, dq, tau, kinematics):
    factor = cholesky(mass_matrix(arm, q, kinematics))
    return factor, solve(factor, tau - bias(arm, q, dq) - joint_friction(arm, dq))


@jax.custom_jvp
def _forward_dynamics(arm, q, dq, tau, kinematics):
    return _accelerations(arm, q, dq, tau, kinematics)[1]


@_forward_dynamics.defjvp
def _forward_dynamics_jvp(primals, tangents):
    arm, q, dq, tau, kinematics = primals
    d_arm, d_q, d_dq, d_tau, _ = tangents  # the kinematics' tangent follows from (arm, q)
    factor, ddq = _accelerations(arm, q, dq, tau, kinematics)
    _, d_id = jax.jvp(lambda a, x, v: inverse_dynamics(a, x, v, ddq), (arm, q, dq), (d_arm, d_q, d_dq))
    return ddq, solve(factor, d_tau - d_id)


def tool_jacobian(arm: SpatialArm, q, kinematics=None) -> Array:
    """(6, n) geometric Jacobian of the tool point: linear velocity rows, then angular, world axes.
    `kinematics`: forward_kinematics(arm, q) when the caller has it."""
    (R, p), (_, p_tool) = forward_kinematics(arm, q) if kinematics is None else kinematics
    linear, angular = _columns(arm, _mv(R, arm.axis), p, p_tool[None])
    return jnp.concatenate([linear[0].T, angular[0].T])


def tool_jdot_qdot(arm: SpatialArm, q, dq) -> Array:
    """J̇ q̇ (6,): the tool point's classical acceleration at q̈ = 0, linear then angular."""
    return jax.jvp(lambda x: tool_jacobian(arm, x) @ dq, (q,), (dq,))[1]


def kinetic_energy(arm: SpatialArm, q, dq) -> Array:
    """½ q̇ᵀ M q̇ [J] (armature included)."""
    return 0.5 * dq @ mass_matrix(arm, q) @ dq


def potential_energy(arm: SpatialArm, q) -> Array:
    """-Σ m_i g·c_i [J], the centres of mass in the world."""
    (R, p), _ = forward_kinematics(arm, q)
    m, c, _ = bodies(arm)
    return -jnp.sum(m * _dot(arm.gravity, p + _mv(R, c)))
