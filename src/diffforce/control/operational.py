"""Force controllers of spatial arms (docs/spec.md §12.4): joint PD with gravity compensation,
stiffness control (Table 9.2.1 in 6-D), Cartesian impedance with a force loop, hybrid force/motion
in the operational space (Khatib; Table 9.3.1 generalised) and admittance around a joint servo.

Every law is pure JAX for any number of joints and uses only the controller's `Model` (its arm,
surface and contact); the gains' type selects it. The task frame E is the reference's: rows t1, t2
(tangents) and n (the surface normal, out of the material, toward the robot). Coordinates of the
tool point x in it: c1 = t1·(x - o), c2 = t2·(x - o) and the height h = -(depth_model(x) + r_tip),
the tip's clearance above the model's surface (negative: pressed in).

Orientation error (§12.3): e_o = 2 sign(w) v of the quaternion (w, v) of R_d Rᵀ, the rotation
vector of R_d Rᵀ to third order, in world axes.

Laws with memory (a force integral, the admittance's virtual mass, the servo's joint reference)
carry a state that the rollout updates once per control period, as a controller on the robot does.
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control.signals import Signal
from diffforce.fields import NON_NEGATIVE, POSITIVE, Field
from diffforce.physics import spatial
from diffforce.physics.solids import TipContact


class SpatialReference(NamedTuple):
    """What a spatial controller is asked to do.

    position, lateral: the tool point along t1 and t2 from `origin` [m]; height: the tip's desired
    clearance above the surface [m] (the approach; laws that regulate force along n use `force`
    there); force: the desired normal force f_d [N] the tool presses with; origin (3,) [m]; frame
    (3, 3): rows t1, t2, n; rotation (3, 3): the desired tool orientation; posture (n,): the joint
    rest pose for the null space (and the set point of joint PD).
    """

    position: Signal
    lateral: Signal
    height: Signal
    force: Signal
    origin: Array
    frame: Array
    rotation: Array
    posture: Array


def _per_axis(name, path, unit, help, rule, axes="t1 t2 n"):
    return tuple(Field(f"{name}_{a}", (*path, k), unit, f"{help}, along {a}", rule) for k, a in enumerate(axes.split()))


class JointPDGains(NamedTuple):
    """τ = K_q (q_r - q) - D_q q̇ + G(q): the least a torque-controlled arm needs to hold a pose."""

    kp: Array  # (n,) [N m/rad]
    kd: Array  # (n,) [N m s/rad]

    def fields(self) -> tuple[Field, ...]:
        n = self.kp.shape[-1]
        return (*(Field(f"kp_q{i + 1}", ("kp", i), "N m/rad", f"joint {i + 1} stiffness", NON_NEGATIVE) for i in range(n)),
                *(Field(f"kd_q{i + 1}", ("kd", i), "N m s/rad", f"joint {i + 1} damping", NON_NEGATIVE) for i in range(n)))


class SpatialStiffnessGains(NamedTuple):
    """Table 9.2.1 in 6-D: τ = Jᵀ(K_p x̃ - K_v ẋ) + G, K diagonal in the task frame; the normal set
    point is f_d/kp_n into the surface (the planar u_d = u_e + f_d/kp)."""

    kp_t: Array  # (3,) [N/m]
    kv_t: Array  # (3,) [N s/m]
    kp_r: Array  # [N m/rad]
    kv_r: Array  # [N m s/rad]

    def fields(self) -> tuple[Field, ...]:
        return (*_per_axis("kp", ("kp_t",), "N/m", "translational stiffness", POSITIVE),
                *_per_axis("kv", ("kv_t",), "N s/m", "translational damping", NON_NEGATIVE),
                Field("kp_r", ("kp_r",), "N m/rad", "rotational stiffness", NON_NEGATIVE),
                Field("kv_r", ("kv_r",), "N m s/rad", "rotational damping", NON_NEGATIVE))


# The force integral's contact gate (_integral_update): 0 opens it at the first sample that sees
# contact, a switch; f_gate > 0 opens it linearly over the first f_gate newtons, so the command is
# continuous in the measured force and the loss has no jump where a sample first touches.
NO_GATE = np.float64(0.0)
GATE_FIELD = Field("f_gate", ("f_gate",), "N", "the force integral's contact gate: it opens linearly over the first f_gate "
                   "newtons of contact (0: at the first sample in contact, a switch)", NON_NEGATIVE)


class ImpedanceGains(NamedTuple):
    """Cartesian impedance: τ = Jᵀ(K ξ - D ẋ - n f_ff) + C q̇ + G + N τ_null.

    K = diag(k_t per task axis, k_r): ξ the position error (c_d - c, h_d - h) and e_o. D_i = 2 ζ
    √(K_i m_i), m_i = 1/(e_iᵀ J M⁻¹ Jᵀ e_i) the arm's inertia along task axis i at the current
    state, so ζ is the damping ratio of each axis. Force loop along n: f_ff = f_d + kf_p (f_d - f_n)
    + kf_i ∫(f_d - f_n) dt, the integral running in contact; off it, it only returns towards zero
    from below (no wind-up on the approach, and a bounce cannot strand the tool above the surface).
    τ_null = k_null (q_r - q) - d_null q̇, projected by N = I - Jᵀ J^#ᵀ with the dynamically
    consistent J^# = M⁻¹ Jᵀ Λ (empty for a 6-joint arm away from singularities).
    """

    k_t: Array  # (3,) [N/m]
    k_r: Array  # (3,) [N m/rad]
    zeta_t: Array
    zeta_r: Array
    k_null: Array  # [N m/rad]
    d_null: Array  # [N m s/rad]
    kf_p: Array  # [-]
    kf_i: Array  # [1/s]
    f_gate: Array = NO_GATE  # [N] the force over which the integral's contact gate opens (_integral_update)

    def fields(self) -> tuple[Field, ...]:
        return (*_per_axis("k", ("k_t",), "N/m", "translational stiffness", NON_NEGATIVE),
                *_per_axis("k_r", ("k_r",), "N m/rad", "rotational stiffness", NON_NEGATIVE),
                Field("zeta_t", ("zeta_t",), "", "damping ratio of the translational axes", NON_NEGATIVE),
                Field("zeta_r", ("zeta_r",), "", "damping ratio of the rotational axes", NON_NEGATIVE),
                Field("k_null", ("k_null",), "N m/rad", "null-space stiffness toward the posture", NON_NEGATIVE),
                Field("d_null", ("d_null",), "N m s/rad", "null-space damping", NON_NEGATIVE),
                Field("kf_p", ("kf_p",), "", "force loop, proportional", NON_NEGATIVE),
                Field("kf_i", ("kf_i",), "1/s", "force loop, integral", NON_NEGATIVE), GATE_FIELD)


class ShapedImpedanceGains(NamedTuple):
    """Cartesian impedance with inertia shaping: the tool answers as a mass Λ_d = diag(m_t, m_r) on
    each task axis, whatever the arm's own Λ(q). With the measured contact wrench F (the tip's force
    at the tool point) and an exact model, every task axis i obeys, decoupled,
    Λ_d,i ẍ_i = K_i ξ_i - D_i ẋ_i (- f_ff along n) + F_i, by
    τ = Jᵀ (Λ (Eᵀ Λ_d⁻¹ (w + E F) - J̇ q̇) - F) + C q̇ + G + N τ_null,
    w = K ξ - D ẋ - n f_ff the impedance's wrench of `ImpedanceGains` in the task frame E, with
    D_i = 2 ζ √(K_i Λ_d,i): ζ is then each axis's damping ratio exactly. The measured force is fed
    back with the gain Λ Λ_d⁻¹, the known price of shaping (it shows in the stability margin).
    """

    k_t: Array  # (3,) [N/m]
    k_r: Array  # (3,) [N m/rad]
    zeta_t: Array
    zeta_r: Array
    k_null: Array  # [N m/rad]
    d_null: Array  # [N m s/rad]
    kf_p: Array  # [-]
    kf_i: Array  # [1/s]
    m_t: Array  # (3,) [kg]
    m_r: Array  # (3,) [kg m²]
    f_gate: Array = NO_GATE  # [N] (_integral_update)

    def fields(self) -> tuple[Field, ...]:
        return (*ImpedanceGains.fields(self),
                *_per_axis("m", ("m_t",), "kg", "shaped translational inertia", POSITIVE),
                *_per_axis("m_r", ("m_r",), "kg m²", "shaped rotational inertia", POSITIVE))


class OperationalHybridGains(NamedTuple):
    """Operational-space hybrid force/motion (Khatib; Table 9.3.1 generalised):
    τ = Jᵀ Λ (a* - J̇ q̇) + C q̇ + G - J_vᵀ f + N τ_null, which makes J q̈ + J̇ q̇ = a* for an exact model.

    a* holds the tangent position loops (kTp, kTv), the orientation loop (kRp, kRv) and along n the
    seed's force loop: the depth accelerates as (f̈_d + kNv (ḟ_d - k_e ḋ) + kNp f̃ + kNi ∫f̃)/k_e,
    with the model's k_e (ḟ_n manufactured as k_e ḋ, eq. (9.3.16)); the integral runs as the impedance's does
    (in contact; off it, only back towards zero from below).
    """

    kTp: Array  # [1/s²]
    kTv: Array  # [1/s]
    kRp: Array  # [1/s²]
    kRv: Array  # [1/s]
    kNp: Array  # [1/s²]
    kNi: Array  # [1/s³]
    kNv: Array  # [1/s]
    k_null: Array  # [N m/rad]
    d_null: Array  # [N m s/rad]
    f_gate: Array = NO_GATE  # [N] (_integral_update)

    def fields(self) -> tuple[Field, ...]:
        rows = (("kTp", "1/s²", "tangent position loop, proportional"), ("kTv", "1/s", "tangent position loop, derivative"),
                ("kRp", "1/s²", "orientation loop, proportional"), ("kRv", "1/s", "orientation loop, derivative"),
                ("kNp", "1/s²", "normal force loop, proportional"), ("kNi", "1/s³", "normal force loop, integral"),
                ("kNv", "1/s", "normal force loop, derivative"),
                ("k_null", "N m/rad", "null-space stiffness toward the posture"), ("d_null", "N m s/rad", "null-space damping"))
        return (*(Field(name, (name,), unit, text, NON_NEGATIVE) for name, unit, text in rows), GATE_FIELD)


class AdmittanceGains(NamedTuple):
    """Admittance for position-controlled arms: m_a ḧ_c + d_a ḣ_c + k_a (h_c - h_d) = f_n - f_d along
    n drives the commanded height h_c; the commanded tool pose (the tangent reference, h_c, R_d) goes
    to a joint reference q_c by one damped least-squares step of differential IK per period, tracked
    by the inner joint servo τ = M (w_i² (q_c - q) + 2 w_i (q̇_c - q̇)) + C q̇ + G of bandwidth w_i."""

    m_a: Array  # [kg]
    d_a: Array  # [N s/m]
    k_a: Array  # [N/m]
    w_i: Array  # [rad/s]

    def fields(self) -> tuple[Field, ...]:
        return (Field("m_a", ("m_a",), "kg", "admittance's virtual mass", POSITIVE),
                Field("d_a", ("d_a",), "N s/m", "admittance's virtual damping", NON_NEGATIVE),
                Field("k_a", ("k_a",), "N/m", "admittance's virtual stiffness toward the height reference", NON_NEGATIVE),
                Field("w_i", ("w_i",), "rad/s", "bandwidth of the inner joint position servo", POSITIVE))


# Damped least squares of the admittance's IK: λ [m] keeps its step bounded near singularities.
IK_DAMPING = 1e-3


# ----------------------------------------------------------------------------------------------
# Geometry in the task frame

def orientation_error(R_d: Array, R: Array) -> Array:
    """e_o (3,): 2 sign(w) v of the quaternion (w, v) of R_d Rᵀ (world axes), the rotation vector to
    third order; w ≥ 0 by construction (the shorter rotation)."""
    E = jnp.sum(R_d[:, None, :] * R[None, :, :], axis=2)  # R_d Rᵀ, elementwise (fuses)
    w = 0.5 * jnp.sqrt(jnp.maximum(1.0 + E[0, 0] + E[1, 1] + E[2, 2], 1e-12))
    vee = jnp.stack([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    return vee * (0.5 / w)  # 2 v with v = vee/(4w)


def _mv(A, x):
    return jnp.sum(A * x[None, :], axis=1)


def _mtv(A, x):
    return jnp.sum(A * x[:, None], axis=0)


class ToolState(NamedTuple):
    """The tool in the task frame at (q, q̇), from the model's kinematics."""

    J: Array  # (6, n) world
    x: Array  # (3,) tool point
    R: Array  # (3, 3) tool rotation
    dx: Array  # (3,)
    omega: Array  # (3,)
    c: Array  # (2,) tangent coordinates c1, c2 [m]
    dc: Array  # (2,)
    h: Array  # height above the model's surface [m]
    dh: Array


def tool_state(model, ref: SpatialReference, q, dq) -> ToolState:
    arm = model.arm
    J = spatial.tool_jacobian(arm, q)
    R, x = spatial.tool_pose(arm, q)
    v = _mv(J, dq)
    dx, omega = v[:3], v[3:]
    d, dd = jax.jvp(model.surface.depth, (x,), (dx,))
    rel = x - ref.origin
    c = jnp.stack([jnp.sum(ref.frame[0] * rel), jnp.sum(ref.frame[1] * rel)])
    dc = jnp.stack([jnp.sum(ref.frame[0] * dx), jnp.sum(ref.frame[1] * dx)])
    return ToolState(J, x, R, dx, omega, c, dc, -(d + arm.tip_radius), -dd)


def task_point(model, ref: SpatialReference, c1, c2, h) -> Array:
    """The tool point with tangent coordinates (c1, c2) and height h above the model's surface (exact
    for a plane along n; curved surfaces: the height is measured at the origin)."""
    n = ref.frame[2]
    h_origin = -(model.surface.depth(ref.origin) + model.arm.tip_radius)
    return ref.origin + c1 * ref.frame[0] + c2 * ref.frame[1] + (h - h_origin) * n


def _desired(ref: SpatialReference, t):
    return tuple(sig.derivatives(t) for sig in (ref.position, ref.lateral, ref.height, ref.force))


class TaskInertia(NamedTuple):
    """Λ⁻¹ = J M⁻¹ Jᵀ (6, 6) of the model's arm, with the Cholesky factors of M and of Λ⁻¹ (each
    factorised once per evaluation: every solve of a law reuses them)."""

    inverse: Array
    mass_factor: list
    factor: list


def task_inertia(model, q, J) -> TaskInertia:
    M_factor = spatial.cholesky(spatial.mass_matrix(model.arm, q))
    MiJt = spatial.solve(M_factor, J.T)
    Linv = jnp.sum(J[:, :, None] * MiJt[None, :, :], axis=1)
    return TaskInertia(Linv, M_factor, spatial.cholesky(Linv))


def _null_torque(q, dq, J, inertia: TaskInertia, posture, k_null, d_null):
    """(I - Jᵀ Λ J M⁻¹) (k_null (q_r - q) - d_null q̇): a posture torque that leaves the tool alone."""
    tau0 = k_null * (posture - q) - d_null * dq
    z = _mv(J, spatial.solve(inertia.mass_factor, tau0))
    return tau0 - _mtv(J, spatial.solve(inertia.factor, z))


def _compensation(model, q, dq):
    return spatial.bias(model.arm, q, dq) + spatial.joint_friction(model.arm, dq)


def _world(frame, task_vector):
    return _mtv(frame, task_vector)  # Eᵀ v: task axes to world


def _task(frame, world_vector):
    return _mv(frame, world_vector)


# ----------------------------------------------------------------------------------------------
# The laws: torque(gains, model, ref, t, q, dq, contact, state) -> (τ, desired values)

def _joint_pd(g: JointPDGains, model, ref, t, q, dq, contact, state):
    tau = g.kp * (ref.posture - q) - g.kd * dq + spatial.gravity(model.arm, q)
    return tau, {}


def _stiffness(g: SpatialStiffnessGains, model, ref, t, q, dq, contact, state):
    s = tool_state(model, ref, q, dq)
    (c1, *_), (c2, *_), _, (f_d, *_) = _desired(ref, t)
    E = ref.frame
    # K_p x̃ with the normal set point f_d/kp_n inside the surface, written without a division
    w_task = jnp.stack([g.kp_t[0] * (c1 - s.c[0]), g.kp_t[1] * (c2 - s.c[1]), -g.kp_t[2] * s.h - f_d])
    w_task = w_task - g.kv_t * jnp.stack([s.dc[0], s.dc[1], s.dh])
    moment = g.kp_r * orientation_error(ref.rotation, s.R) - g.kv_r * s.omega
    tau = _mtv(s.J, jnp.concatenate([_world(E, w_task), moment])) + spatial.gravity(model.arm, q)
    return tau, {"c1_d": c1, "c2_d": c2, "f_d": f_d}


def _impedance(g: ImpedanceGains | ShapedImpedanceGains, model, ref, t, q, dq, contact, state):
    s = tool_state(model, ref, q, dq)
    (c1, *_), (c2, *_), (h_d, *_), (f_d, *_) = _desired(ref, t)
    E = ref.frame
    inertia = task_inertia(model, q, s.J)
    E6 = jnp.zeros((6, 6), E.dtype).at[:3, :3].set(E).at[3:, 3:].set(E)
    shaped = isinstance(g, ShapedImpedanceGains)
    if shaped:
        mass = jnp.concatenate([g.m_t, g.m_r])
    else:  # the arm's own inertia along each task axis e_i: 1/(e_iᵀ Λ⁻¹ e_i)
        mass = 1.0 / jnp.sum(E6 * jnp.sum(E6[:, None, :] * inertia.inverse[None, :, :], axis=2), axis=1)
    K = jnp.concatenate([g.k_t, g.k_r])
    zeta = jnp.concatenate([jnp.broadcast_to(g.zeta_t, (3,)), jnp.broadcast_to(g.zeta_r, (3,))])
    D = 2.0 * zeta * jnp.sqrt(K * mass)
    f_ff = f_d + g.kf_p * (f_d - contact.normal_force) + g.kf_i * state
    err = jnp.concatenate([jnp.stack([c1 - s.c[0], c2 - s.c[1], h_d - s.h]), _task(E, orientation_error(ref.rotation, s.R))])
    vel = jnp.concatenate([jnp.stack([s.dc[0], s.dc[1], s.dh]), _task(E, s.omega)])
    w_task = (K * err - D * vel).at[2].add(-f_ff)  # the force loop presses along -n
    if shaped:  # the acceleration the shaped inertia would have, made by the arm's own Λ
        F = jnp.concatenate([contact.force, jnp.zeros(3, contact.force.dtype)])
        a_task = (w_task + jnp.concatenate([_task(E, F[:3]), jnp.zeros(3, F.dtype)])) / mass
        a = jnp.concatenate([_world(E, a_task[:3]), _world(E, a_task[3:])])
        wrench = spatial.solve(inertia.factor, a - spatial.tool_jdot_qdot(model.arm, q, dq)) - F
    else:
        wrench = jnp.concatenate([_world(E, w_task[:3]), _world(E, w_task[3:])])
    tau = (_mtv(s.J, wrench) + _compensation(model, q, dq)
           + _null_torque(q, dq, s.J, inertia, ref.posture, g.k_null, g.d_null))
    return tau, {"c1_d": c1, "c2_d": c2, "h_d": h_d, "f_d": f_d}


def _hybrid(g: OperationalHybridGains, model, ref, t, q, dq, contact, state):
    s = tool_state(model, ref, q, dq)
    (c1, dc1, ddc1), (c2, dc2, ddc2), _, (f_d, df_d, ddf_d) = _desired(ref, t)
    E = ref.frame
    a1 = ddc1 + g.kTv * (dc1 - s.dc[0]) + g.kTp * (c1 - s.c[0])
    a2 = ddc2 + g.kTv * (dc2 - s.dc[1]) + g.kTp * (c2 - s.c[1])
    k_e = model.contact.k_e
    f_err = f_d - contact.normal_force
    # depth d = -h: d̈ = (f̈_d + kNv (ḟ_d - k_e ḋ) + kNp f̃ + kNi ∫f̃)/k_e  (eq. (9.3.16) for ḟ)
    dd_depth = (ddf_d + g.kNv * (df_d + k_e * s.dh) + g.kNp * f_err + g.kNi * state) / k_e
    alpha = g.kRp * orientation_error(ref.rotation, s.R) - g.kRv * s.omega
    a_star = jnp.concatenate([_world(E, jnp.stack([a1, a2, -dd_depth])), alpha])
    inertia = task_inertia(model, q, s.J)
    jdqd = spatial.tool_jdot_qdot(model.arm, q, dq)
    tau = (_mtv(s.J, spatial.solve(inertia.factor, a_star - jdqd)) + _compensation(model, q, dq) - _mtv(s.J[:3], contact.force)
           + _null_torque(q, dq, s.J, inertia, ref.posture, g.k_null, g.d_null))
    return tau, {"c1_d": c1, "c2_d": c2, "f_d": f_d}


class AdmittanceState(NamedTuple):
    h_c: Array  # commanded height [m]
    dh_c: Array
    q_c: Array  # joint reference (n,)
    dq_c: Array


def _admittance(g: AdmittanceGains, model, ref, t, q, dq, contact, state: AdmittanceState):
    w = g.w_i
    qdd = w * w * (state.q_c - q) + 2.0 * w * (state.dq_c - dq)
    M = spatial.mass_matrix(model.arm, q)
    tau = _mv(M, qdd) + _compensation(model, q, dq)
    (c1, *_), (c2, *_), _, (f_d, *_) = _desired(ref, t)
    return tau, {"c1_d": c1, "c2_d": c2, "h_c": state.h_c, "f_d": f_d}


def _ik_step(model, ref, q_c, target):
    """One damped least-squares step of differential IK from q_c toward the tool pose (target, R_d)."""
    arm = model.arm
    R, x = spatial.tool_pose(arm, q_c)
    J = spatial.tool_jacobian(arm, q_c)
    e = jnp.concatenate([target - x, orientation_error(ref.rotation, R)])
    A = jnp.sum(J[:, None, :] * J[None, :, :], axis=2) + IK_DAMPING**2 * jnp.eye(6, dtype=J.dtype)
    return q_c + _mtv(J, spatial.solve_spd(A, e))


# ----------------------------------------------------------------------------------------------
# The registry: one class per law, holding everything the rest of diffforce asks of it

class StartInertia(NamedTuple):
    """What a law's step-rate rule may use, at the scenario's start (validation.step_rate): the
    smallest mass the tool presents m [kg] (1/tr(J_v M⁻¹ J_vᵀ)), each joint's own inertia M_ii, the
    plant's and the model's k_e [N/m]."""

    m: Array
    M_ii: Array
    k_e: Array
    k_e_model: Array


class Law:
    """A control law of spatial arms. A new law is a subclass naming its `gains` type (a NamedTuple
    of arrays with `fields()`: name, unit, rule and meaning of each gain) and its `torque`, plus, where
    it has memory, `init` and `update`, and its `rates`; then its line in control/laws.py."""

    gains: type
    settles = "tracking"  # the settling metric that fits it: "step" (to a set point) or "tracking"
    # The fewest joints the law works with: 6 where it inverts the tool's 6 × 6 task-space inertia
    # J M⁻¹ Jᵀ (singular on an arm of fewer joints: the command would be NaN from the start).
    min_joints = 1

    @staticmethod
    def torque(g, model, ref: SpatialReference, t, q, dq, contact: TipContact, state):
        """(τ: joint torques [N m or N], desired values by sample column)."""
        raise NotImplementedError

    @staticmethod
    def init(g, model, ref: SpatialReference, q0, dq0):
        """The memory at t = 0 (a pytree; () for none)."""
        return ()

    @staticmethod
    def update(g, model, ref: SpatialReference, t, q, dq, contact: TipContact, state, dt):
        """The memory for the period starting at t, from the sample at t (before `torque` uses it)."""
        return state

    @staticmethod
    def rates(g, start: StartInertia) -> tuple:
        """(stiffness [N/m] and damping [N s/m] the law adds along the contact's normal, the rates
        [1/s] of its own loops): the step-size rule's share of the law (validation.step_rate)."""
        return 0.0, 0.0, []


def _integral_init(g, model, ref, q0, dq0):
    return jnp.zeros((), q0.dtype)


def _integral_update(g, model, ref, t, q, dq, contact, state, dt):
    """∫(f_d - f_n) dt: in contact it integrates, the current sample's error included; off the
    surface it neither winds up on the approach nor holds a negative value (left by an impact's
    force peak) that would keep the tool off the surface for good: there it only returns to zero.
    The gate between the two opens at f_n > 0 (f_gate = 0), or linearly over 0 < f_n < f_gate."""
    f_n = contact.normal_force
    step = state + (ref.force(t) - f_n) * dt
    off = jnp.minimum(step, jnp.maximum(state, 0.0))
    gate = jnp.asarray(g.f_gate, f_n.dtype)
    opened = jnp.clip(f_n / jnp.where(gate > 0, gate, 1.0), 0.0, 1.0)
    w = jnp.where(gate > 0, opened, (f_n > 0).astype(f_n.dtype))
    return jnp.where(w >= 1, step, jnp.where(w <= 0, off, off + w * (step - off)))


class JointPD(Law):
    gains = JointPDGains
    torque = staticmethod(_joint_pd)

    @staticmethod
    def rates(g, start):
        return 0.0, 0.0, [jnp.max(jnp.sqrt(g.kp / start.M_ii)), jnp.max(g.kd / start.M_ii)]


class Stiffness6D(Law):
    gains = SpatialStiffnessGains
    torque = staticmethod(_stiffness)

    @staticmethod
    def rates(g, start):
        return jnp.max(g.kp_t), jnp.max(g.kv_t), []


class ForceIntegralLaw(Law):
    """A law whose memory is ∫(f_d - f_n) dt, integrated in contact only (_integral_update)."""

    init = staticmethod(_integral_init)
    update = staticmethod(_integral_update)


class Impedance(ForceIntegralLaw):
    gains = ImpedanceGains
    torque = staticmethod(_impedance)
    min_joints = 6  # the task-space inertia per axis

    @staticmethod
    def rates(g, start):
        return jnp.max(g.k_t), 0.0, [2 * jnp.maximum(g.zeta_t, 1.0) * jnp.sqrt(jnp.max(g.k_t) / start.m)]


class ShapedImpedance(Impedance):
    gains = ShapedImpedanceGains

    @staticmethod
    def rates(g, start):  # the tool moves as the shaped inertia
        m_t, m_r = jnp.min(g.m_t), jnp.min(g.m_r)
        return 0.0, 0.0, [2 * jnp.maximum(g.zeta_t, 1.0) * jnp.sqrt(jnp.max(g.k_t) / m_t),
                          2 * jnp.maximum(g.zeta_r, 1.0) * jnp.sqrt(jnp.max(g.k_r) / m_r),
                          jnp.sqrt((start.k_e + jnp.max(g.k_t)) / m_t)]


class OperationalHybrid(ForceIntegralLaw):
    gains = OperationalHybridGains
    torque = staticmethod(_hybrid)
    min_joints = 6  # Λ = (J M⁻¹ Jᵀ)⁻¹

    @staticmethod
    def rates(g, start):
        # the depth's loop: stiffness kNp k_e/k_e_model, damping kNv (ḟ is manufactured from the
        # model's k_e, so the true k_e does not scale the damping)
        ratio = start.k_e / start.k_e_model
        return 0.0, 0.0, [jnp.sqrt(jnp.maximum(jnp.maximum(g.kTp, g.kRp), ratio * g.kNp)),
                          jnp.maximum(jnp.maximum(g.kTv, g.kRv), g.kNv)]


class Admittance(Law):
    gains = AdmittanceGains
    torque = staticmethod(_admittance)

    @staticmethod
    def init(g, model, ref, q0, dq0):
        """At rest at the arm's own pose."""
        s = tool_state(model, ref, q0, dq0)
        return AdmittanceState(s.h, jnp.zeros((), q0.dtype), q0, jnp.zeros_like(q0))

    @staticmethod
    def update(g, model, ref, t, q, dq, contact, state, dt):
        # semi-implicit Euler of the virtual mass-spring-damper over the period, then one IK step
        # from the previous joint reference (docs/spec.md §12.4)
        h_d = ref.height(t)
        ddh = (contact.normal_force - ref.force(t) - g.d_a * state.dh_c - g.k_a * (state.h_c - h_d)) / g.m_a
        dh_c = state.dh_c + dt * ddh
        h_c = state.h_c + dt * dh_c
        target = task_point(model, ref, ref.position(t + dt), ref.lateral(t + dt), h_c)
        q_c = _ik_step(model, ref, state.q_c, target)
        return AdmittanceState(h_c, dh_c, q_c, (q_c - state.q_c) / dt)

    @staticmethod
    def rates(g, start):
        return 0.0, 0.0, [2 * g.w_i]


# The spatial laws of the project's own (control/laws.py joins them with the deployed controllers'
# into the one registry).
BUILT_IN = (JointPD, Stiffness6D, Impedance, ShapedImpedance, OperationalHybrid, Admittance)
