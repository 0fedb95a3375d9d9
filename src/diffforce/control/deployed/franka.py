"""franka_ros' `cartesian_impedance_example_controller` (franka_example_controllers, Apache-2.0):
read from src/cartesian_impedance_example_controller.cpp, its header and cfg/compliance_param.cfg
at commit c11f000c2737acc22ed8dfeff40555b2644a4294; re-implemented here from those equations.

Per control period, from the sample at t_k (the filters first, then the command, so that with
filter_params = 1 every period uses its own targets):

    K ← α K_target + (1 - α) K,  D ← α 2√K_target + (1 - α) D,  k_ns ← α k_ns,target + (1 - α) k_ns
    x_d ← α x_target + (1 - α) x_d,  q_d ← slerp(q_d, q_target, α)
    e = (x - x_d, -R vec(q⁻¹ q_d))   (q flipped onto q_d's hemisphere)
    τ_d = Jᵀ(-K e - D J q̇) + (I - Jᵀ J^+ᵀ)(k_ns (q_r - q) - 2√k_ns q̇) + C q̇
    τ = τ_prev + clip(τ_d - τ_prev, ±δτ_max)

J^+ᵀ is the package's damped pseudo-inverse of Jᵀ, V diag(σ/(σ² + λ²)) Uᵀ with λ = 0.2, which is
(J Jᵀ + λ² I)⁻¹ J. The robot's firmware adds gravity: the torque applied is τ + G(q) of the model.
The controller has no force input: the press's force set-point becomes an equilibrium pose
f_d/K below the height reference, x_target = the task point (c1_d, c2_d, h_d - f_d/K_target).
"""
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from diffforce.control import operational
from diffforce.errors import InputError
from diffforce.fields import POSITIVE, Field, Rule
from diffforce.physics import spatial

# cartesian_impedance_example_controller.h: compiled-in values, not ROS parameters
FRANKA_FILTER_PARAMS = 0.005
FRANKA_DELTA_TAU_MAX = 1.0
FRANKA_NULLSPACE_START = 20.0  # nullspace_stiffness_ before the first filter step
FRANKA_PINV_DAMPING = 0.2  # pseudo_inversion.h, damped = true
# cfg/compliance_param.cfg: (name, default, min, max), all double_t
FRANKA_RECONFIGURE = (("translational_stiffness", 200.0, 0.0, 400.0), ("rotational_stiffness", 10.0, 0.0, 30.0),
                      ("nullspace_stiffness", 0.5, 0.0, 100.0))
FRANKA_CONTROLLER = "cartesian_impedance_example_controller"
FRANKA_TYPE = "franka_example_controllers/CartesianImpedanceExampleController"
FRANKA_RECONFIGURE_NODE = "dynamic_reconfigure_compliance_param_node"

UNIT_INTERVAL = Rule(lambda v: (v > 0) & (v <= 1), "in (0, 1]")


class FrankaCartesianImpedanceGains(NamedTuple):
    """franka_example_controllers' cartesian_impedance_example_controller: stiffness K, damping
    2√K (unit mass), set-point and stiffness filtered per period, torque-rate limit (docs/deployed.md)."""

    translational_stiffness: Array  # [N/m]
    rotational_stiffness: Array  # [N m/rad]
    nullspace_stiffness: Array  # [N m/rad]
    filter_params: Array  # [-] per control period
    delta_tau_max: Array  # [N m] per control period

    def fields(self) -> tuple[Field, ...]:
        return (Field("translational_stiffness", ("translational_stiffness",), "N/m", "Cartesian translational stiffness (damping 2√K)", POSITIVE),
                Field("rotational_stiffness", ("rotational_stiffness",), "N m/rad", "Cartesian rotational stiffness, on the error quaternion's vector part (damping 2√K)", Rule(lambda v: v >= 0, ">= 0")),
                Field("nullspace_stiffness", ("nullspace_stiffness",), "N m/rad", "null-space stiffness toward the posture (damping 2√K)", Rule(lambda v: v >= 0, ">= 0")),
                Field("filter_params", ("filter_params",), "", "first-order filter of set-point and stiffness, per period", UNIT_INTERVAL),
                Field("delta_tau_max", ("delta_tau_max",), "N m", "largest change of the commanded torque per period", POSITIVE))


class FrankaState(NamedTuple):
    K: Array  # (2,) filtered translational, rotational stiffness
    D: Array  # (2,) filtered damping
    k_ns: Array  # filtered null-space stiffness
    x_d: Array  # (3,) filtered set-point
    quat_d: Array  # (4,) filtered orientation (w, x, y, z)
    tau: Array  # (n,) the command of the period, without gravity


# ----------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z)

def quat_from_matrix(R: Array) -> Array:
    """The unit quaternion of a rotation matrix, from its largest of 4 candidates (stable everywhere)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    cand = jnp.stack([
        jnp.stack([1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
        jnp.stack([R[2, 1] - R[1, 2], 1 + R[0, 0] - R[1, 1] - R[2, 2], R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]]),
        jnp.stack([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - R[0, 0] + R[1, 1] - R[2, 2], R[1, 2] + R[2, 1]]),
        jnp.stack([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 - R[0, 0] - R[1, 1] + R[2, 2]])])
    k = jnp.argmax(jnp.stack([tr, R[0, 0], R[1, 1], R[2, 2]]))
    v = cand[k]
    v = v / jnp.sqrt(jnp.sum(v * v))
    return v * jnp.where(v[0] < 0, -1.0, 1.0)


def quat_mul(a: Array, b: Array) -> Array:
    w1, v1, w2, v2 = a[0], a[1:], b[0], b[1:]
    return jnp.concatenate([(w1 * w2 - jnp.sum(v1 * v2))[None], w1 * v2 + w2 * v1 + jnp.cross(v1, v2)])


def slerp(a: Array, b: Array, t) -> Array:
    """Eigen's Quaternion::slerp: the shorter arc; linear where the two are within 1e-12."""
    d = jnp.sum(a * b)
    ad = jnp.abs(d)
    near = ad >= 1.0 - 1e-12
    theta = jnp.arccos(jnp.where(near, 0.5, ad))  # safe branch: no NaN in the gradient
    s = jnp.sin(theta)
    s0 = jnp.where(near, 1.0 - t, jnp.sin((1.0 - t) * theta) / s)
    s1 = jnp.where(near, t, jnp.sin(t * theta) / s)
    return s0 * a + jnp.where(d < 0, -s1, s1) * b


def _safe_sqrt(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


# ----------------------------------------------------------------------------------------------
# The law

def _franka_targets(g: FrankaCartesianImpedanceGains, model, ref, t):
    (c1, *_), (c2, *_), (h_d, *_), (f_d, *_) = operational._desired(ref, t)
    x = operational.task_point(model, ref, c1, c2, h_d - f_d / g.translational_stiffness)
    return x, quat_from_matrix(ref.rotation), (c1, c2, h_d, f_d)


def _franka_init(g, model, ref, q0, dq0):
    """As the controller's starting(): the set-point at the arm's pose, stiffness and damping 0,
    the null-space stiffness at the header's 20 and the previous command (τ_J_d) 0."""
    R, x = spatial.tool_pose(model.arm, q0)
    z = jnp.zeros(2, q0.dtype)
    return FrankaState(z, z, jnp.asarray(FRANKA_NULLSPACE_START, q0.dtype), x, quat_from_matrix(R), jnp.zeros_like(q0))


def franka_command(g, model, ref, t, q, dq, state: FrankaState) -> FrankaState:
    """The memory of the period at t: filters stepped toward the targets, then the command τ."""
    a = g.filter_params
    x_t, quat_t, _ = _franka_targets(g, model, ref, t)
    K_t = jnp.stack([g.translational_stiffness, g.rotational_stiffness])
    K = a * K_t + (1 - a) * state.K
    D = a * 2.0 * _safe_sqrt(K_t) + (1 - a) * state.D
    k_ns = a * g.nullspace_stiffness + (1 - a) * state.k_ns
    x_d = a * x_t + (1 - a) * state.x_d
    quat_d = slerp(state.quat_d, quat_t, a)

    arm = model.arm
    J = spatial.tool_jacobian(arm, q)
    R, x = spatial.tool_pose(arm, q)
    quat = quat_from_matrix(R)
    quat = jnp.where(jnp.sum(quat_d * quat) < 0, -quat, quat)
    err_q = quat_mul(quat * jnp.array([1.0, -1.0, -1.0, -1.0]), quat_d)  # q⁻¹ q_d
    e = jnp.concatenate([x - x_d, -R @ err_q[1:]])
    v = J @ dq
    Kd, Dd = jnp.repeat(K, 3), jnp.repeat(D, 3)
    tau_task = J.T @ (-Kd * e - Dd * v)
    lam2 = FRANKA_PINV_DAMPING**2
    pinv = jnp.linalg.solve(J @ J.T + lam2 * jnp.eye(6, dtype=J.dtype), J)  # (Jᵀ)^+, damped
    null = jnp.eye(q.shape[0], dtype=J.dtype) - J.T @ pinv
    tau_null = null @ (k_ns * (ref.posture - q) - 2.0 * _safe_sqrt(k_ns) * dq)
    coriolis = spatial.bias(arm, q, dq) - spatial.gravity(arm, q)
    tau_d = tau_task + tau_null + coriolis
    step = tau_d - state.tau
    tau = jnp.where(jnp.abs(step) <= g.delta_tau_max, tau_d, state.tau + jnp.clip(step, -g.delta_tau_max, g.delta_tau_max))
    return FrankaState(K, D, k_ns, x_d, quat_d, tau)


class FrankaCartesianImpedance(operational.Law):
    gains = FrankaCartesianImpedanceGains
    init = staticmethod(_franka_init)

    @staticmethod
    def update(g, model, ref, t, q, dq, contact, state, dt):
        return franka_command(g, model, ref, t, q, dq, state)

    @staticmethod
    def torque(g, model, ref, t, q, dq, contact, state):
        _, _, (c1, c2, h_d, f_d) = _franka_targets(g, model, ref, t)
        return state.tau + spatial.gravity(model.arm, q), {"c1_d": c1, "c2_d": c2, "h_d": h_d, "f_d": f_d}

    @staticmethod
    def rates(g, start):
        K = g.translational_stiffness
        return K, 2.0 * _safe_sqrt(K), [2.0 * _safe_sqrt(K) / start.m, _safe_sqrt(K / start.m)]




# ----------------------------------------------------------------------------------------------
# ROS parameter files (ROS 1: rosparam YAML loaded before the controller spawner)

def franka_gains(**given) -> FrankaCartesianImpedanceGains:
    """The gains with the package's defaults (the cfg's and the header's) where not given."""
    values = {name: default for name, default, _, _ in FRANKA_RECONFIGURE}
    values.update(filter_params=FRANKA_FILTER_PARAMS, delta_tau_max=FRANKA_DELTA_TAU_MAX)
    values.update(given)
    return FrankaCartesianImpedanceGains(**{k: jnp.asarray(float(v)) for k, v in values.items()})


def _arm_id(arm) -> str:
    first = arm.names[0] if arm.names else "panda_joint1"
    return first.rsplit("_joint", 1)[0] if "_joint" in first else "panda"


def franka_files(scn) -> dict:
    """{file name: YAML text} of the rosparam file that scn's FrankaCartesianImpedanceGains load."""
    g = scn.gains
    arm_id = _arm_id(scn.model.arm)
    notes = []
    for name, _, lo, hi in FRANKA_RECONFIGURE:
        v = float(getattr(g, name))
        if not lo <= v <= hi:
            notes.append(f"# WARNING: {name} = {v:g} is outside the range [{lo:g}, {hi:g}] of compliance_param.cfg: "
                         f"dynamic_reconfigure clamps it")
    for name, const in (("filter_params", FRANKA_FILTER_PARAMS), ("delta_tau_max", FRANKA_DELTA_TAU_MAX)):
        v = float(getattr(g, name))
        if v != const:
            notes.append(f"# NOTE: {name} = {v!r} differs from the compiled-in {const!r} of "
                         f"cartesian_impedance_example_controller.h: set it there and rebuild")
    lines = [f"# diffforce: tuned gains of {scn.name} for franka_example_controllers' {FRANKA_CONTROLLER}",
             "# load with: rosparam load this.yaml (before spawning the controller)", *notes,
             f"{FRANKA_CONTROLLER}:", f"  type: {FRANKA_TYPE}", f"  arm_id: {arm_id}", "  joint_names:",
             *(f"    - {arm_id}_joint{i + 1}" for i in range(7)), f"  {FRANKA_RECONFIGURE_NODE}:",
             *(f"    {name}: {float(getattr(g, name))!r}" for name, *_ in FRANKA_RECONFIGURE)]
    return {f"{FRANKA_CONTROLLER}.yaml": "\n".join(lines) + "\n"}


def read_franka_parameters(path: str | Path) -> FrankaCartesianImpedanceGains:
    """The law's gains from an exported parameter file (the compiled-in filter and rate limit);
    a malformed file is an InputError naming the key."""
    from diffforce.control.deployed.ros2 import read_yaml
    path = Path(path)
    doc = read_yaml(path)
    where = f"{FRANKA_CONTROLLER}.{FRANKA_RECONFIGURE_NODE}"
    node = doc.get(FRANKA_CONTROLLER) if isinstance(doc, dict) else None
    node = node.get(FRANKA_RECONFIGURE_NODE) if isinstance(node, dict) else None
    if not isinstance(node, dict):
        raise InputError(f"{path}: key {where}: missing (a mapping of {', '.join(n for n, *_ in FRANKA_RECONFIGURE)})")
    declared = {name: (lo, hi) for name, _, lo, hi in FRANKA_RECONFIGURE}
    for key in node:
        if key not in declared:
            raise InputError(f"{path}: key {where}.{key}: unknown; allowed: {', '.join(declared)}")
    values = {}
    for name, (lo, hi) in declared.items():
        v = node.get(name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
            raise InputError(f"{path}: key {where}.{name} = {v!r}: a number (double) in [{lo:g}, {hi:g}]")
        values[name] = v
    return franka_gains(**values)
