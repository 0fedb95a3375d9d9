"""Mayr et al.'s Cartesian impedance controller (github.com/matthias-mayr/Cartesian-Impedance-Controller,
BSD-3-Clause; JOSS 2024), ROS 2 version: read from src/cartesian_impedance_controller.cpp, its header
include/cartesian_impedance_controller/cartesian_impedance_controller.hpp, src/pseudo_inversion.h,
src/cartesian_impedance_controller_ros.cpp and src/cartesian_impedance_controller_parameters.yaml at
commit b2a6137e1d14df85251692065c649e438f19076f; re-implemented here from those equations.

Per control period, from the sample at t_k (the package filters first, then computes):

    s(p) = 1 / (κ f + 1), κ = -1/ln(1 - min(p, 0.999999)), f = update_frequency  (s = 1 at p = 1)
    q_ns ← s_ns q_r + (1 - s_ns) q_ns
    K ← s_K K_target + (1 - s_K) K, D ← s_K D_target + (1 - s_K) D (k_ns, d_ns alike),
        D_target = damping factor · 2√K_target per axis (and d_ns,target = factor_ns · 2√k_ns,target)
    x_d ← s_p x_target + (1 - s_p) x_d,  q_d ← slerp(q_d, q_target, s_p)
    F ← s_w F_target + (1 - s_w) F
    e = (x - x_d, θ u of the quaternion q q_d⁻¹)   (q flipped onto q_d's hemisphere first)
    τ_d = Jᵀ(-K e - D J q̇) + (I - Jᵀ J^+ᵀ)(k_ns (q_ns - q) - d_ns q̇) + Jᵀ F
    τ = τ_prev + clip(τ_d - τ_prev, ±δτ_max)

K and D are diagonal in the robot's root frame. J^+ᵀ is the damped pseudo-inverse (λ = 0.2) of Jᵀ.
The package adds neither gravity nor Coriolis: the robots it targets (Franka, KUKA iiwa)
compensate gravity themselves, so the torque applied is τ + G(q) of the model. The force set-point
enters as the commanded wrench: F_target = (-f_d n, 0), the tool pressing along -n.
"""
from pathlib import Path
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from diffforce.control import operational
from diffforce.control.deployed import ros2
from diffforce.control.deployed.franka import _safe_sqrt, quat_from_matrix, quat_mul, slerp
from diffforce.fields import NON_NEGATIVE, POSITIVE, Field, Rule
from diffforce.physics import spatial

MAYR_PINV_DAMPING = 0.2  # pseudo_inversion.h, damped = true
MAYR_FILTER_CAP = 0.999999  # filterStep's min(filter_percentage, 0.999999)
# the constructor's setStiffness(200, 200, 200, 20, 20, 20, 0): where the filtered stiffness starts
MAYR_START_STIFFNESS = (200.0, 200.0, 200.0, 20.0, 20.0, 20.0)
MAYR_CONTROLLER = "cartesian_impedance_controller"
MAYR_PLUGIN = "cartesian_impedance_controller/CartesianImpedanceController"
MAYR_DECLARATIONS = "cartesian_impedance_controller_parameters.yaml"
MAYR_TOOL_LINK = "tool_point"  # the URDF link at diffforce's tool point the file names (see docs/deployed.md)
AXES = "xyz"
UNIT_INTERVAL = Rule(lambda v: (v > 0) & (v <= 1), "in (0, 1]")

# src/cartesian_impedance_controller_parameters.yaml (generate_parameter_library): name: (type, default, bounds)
MAYR_DECLARED = {
    "delta_tau_max": ("double", 1.0, (0.0, 1.0)),
    "wrench_ee_frame": ("string", "", None),
    "update_frequency": ("double", 500.0, (200.0, 1000.0)),
    "end_effector": ("string", "", None),
    "robot_description": ("string", "robot_description", None),
    **{f"damping.translation.{a}": ("double", 1.0, (0.0, 1.0)) for a in AXES},
    **{f"damping.rotation.{a}": ("double", 1.0, (0.0, 1.0)) for a in AXES},
    "damping.nullspace_damping": ("double", 1.0, (0.0, 1.0)),
    "damping.update_damping_factors": ("bool", False, None),
    **{f"stiffness.translation.{a}": ("double", 200.0, (0.0, 2000.0)) for a in AXES},
    **{f"stiffness.rotation.{a}": ("double", 20.0, (0.0, 300.0)) for a in AXES},
    "stiffness.nullspace_stiffness": ("double", 10.0, (0.0, 50.0)),
    "stiffness.update_stiffness": ("bool", False, None),
    "wrench.apply_wrench": ("bool", False, None),
    **{f"wrench.force_{a}": ("double", 0.0, (-30.0, 30.0)) for a in AXES},
    **{f"wrench.torque_{a}": ("double", 0.0, (-10.0, 10.0)) for a in AXES},
    **{f"filtering.{k}": ("double", 0.1, (0.0, 1.0)) for k in ("nullspace_config", "stiffness", "pose", "wrench")},
    "joints": ("string_array", [], None),
    "verbosity.verbose_print": ("bool", False, None),
    "verbosity.tf_frames": ("bool", False, None),
    "verbosity.state_msgs": ("bool", False, None),
}
# on_configure fails without joints; RBDyn without an end-effector link
MAYR_REQUIRED = ("joints", "end_effector")


class MayrCartesianImpedanceGains(NamedTuple):
    """Mayr et al.'s Cartesian impedance controller: per-axis stiffness in the root frame, damping
    factor · 2√K, filtered set-point, stiffness, null-space posture and wrench, torque-rate limit
    (docs/deployed.md). Each name is the package's parameter with '.' as '_'."""

    stiffness_translation: Array  # (3,) [N/m]
    stiffness_rotation: Array  # (3,) [N m/rad]
    stiffness_nullspace_stiffness: Array  # [N m/rad]
    damping_translation: Array  # (3,) [-]
    damping_rotation: Array  # (3,) [-]
    damping_nullspace_damping: Array  # [-]
    filtering_nullspace_config: Array  # [-]
    filtering_stiffness: Array  # [-]
    filtering_pose: Array  # [-]
    filtering_wrench: Array  # [-]
    delta_tau_max: Array  # [N m] per control period
    update_frequency: Array  # [Hz] the rate the filters assume

    def fields(self) -> tuple[Field, ...]:
        def axes(name, unit, help):
            return tuple(Field(f"{name}_{a}", (name, k), unit, f"{help}, along the root frame's {a}", NON_NEGATIVE)
                         for k, a in enumerate(AXES))
        return (*axes("stiffness_translation", "N/m", "translational stiffness"),
                *axes("stiffness_rotation", "N m/rad", "rotational stiffness"),
                Field("stiffness_nullspace_stiffness", ("stiffness_nullspace_stiffness",), "N m/rad", "null-space stiffness toward the posture", NON_NEGATIVE),
                *axes("damping_translation", "", "translational damping factor (damping = factor · 2√K)"),
                *axes("damping_rotation", "", "rotational damping factor (damping = factor · 2√K)"),
                Field("damping_nullspace_damping", ("damping_nullspace_damping",), "", "null-space damping factor (damping = factor · 2√k_ns)", NON_NEGATIVE),
                Field("filtering_nullspace_config", ("filtering_nullspace_config",), "", "filter of the null-space posture", UNIT_INTERVAL),
                Field("filtering_stiffness", ("filtering_stiffness",), "", "filter of stiffness and damping", UNIT_INTERVAL),
                Field("filtering_pose", ("filtering_pose",), "", "filter of the set-point pose", UNIT_INTERVAL),
                Field("filtering_wrench", ("filtering_wrench",), "", "filter of the commanded wrench", UNIT_INTERVAL),
                Field("delta_tau_max", ("delta_tau_max",), "N m", "largest change of the commanded torque per period", POSITIVE),
                Field("update_frequency", ("update_frequency",), "Hz", "control rate the filters assume", POSITIVE))


class MayrState(NamedTuple):
    K: Array  # (6,) filtered stiffness, root-frame axes
    D: Array  # (6,) filtered damping
    k_ns: Array  # filtered null-space stiffness
    d_ns: Array  # filtered null-space damping
    q_ns: Array  # (n,) filtered null-space posture
    x_d: Array  # (3,) filtered set-point
    quat_d: Array  # (4,) filtered orientation (w, x, y, z)
    wrench: Array  # (6,) filtered commanded wrench, world
    tau: Array  # (n,) the command of the period, without gravity


def filter_step(update_frequency, p):
    """filterStep: the weight per period of a filter parameter p at the given rate; 1 at p = 1
    (the package assigns the target directly there)."""
    p = jnp.clip(p, 1e-7, 1.0)  # setFilterValue's saturation
    pc = jnp.minimum(p, MAYR_FILTER_CAP)
    kappa = -1.0 / jnp.log1p(-pc)
    return jnp.where(p == 1.0, 1.0, 1.0 / (kappa * jnp.maximum(update_frequency, 0.0) + 1.0))


def rotation_vector(quat: Array) -> Array:
    """Eigen's AngleAxis of a unit quaternion (w, v), as axis · angle: 2 atan2(|v|, |w|) sign(w) v/|v|."""
    w, v = quat[0], quat[1:]
    n2 = jnp.sum(v * v)
    n = _safe_sqrt(n2)
    ratio = jnp.where(n2 > 0, 2.0 * jnp.arctan2(n, jnp.abs(w)) / jnp.where(n2 > 0, n, 1.0), 2.0 / jnp.abs(w))
    return ratio * jnp.where(w < 0, -1.0, 1.0) * v


def _axes(B, k):
    """diag(k) (3,) in the root frame's axes, as a world matrix B diag(k) Bᵀ."""
    return (B * k[None, :]) @ B.T


def _mayr_targets(g, model, ref, t):
    (c1, *_), (c2, *_), (h_d, *_), (f_d, *_) = operational._desired(ref, t)
    x = operational.task_point(model, ref, c1, c2, h_d)
    wrench = jnp.concatenate([-f_d * ref.frame[2], jnp.zeros(3, ref.frame.dtype)])
    return x, quat_from_matrix(ref.rotation), wrench, (c1, c2, h_d, f_d)


def _mayr_init(g, model, ref, q0, dq0):
    """As the constructor and on_activate leave it: stiffness and damping at the constructor's
    (200, 20, factors 1), null-space stiffness and damping 0, the set-point and the null-space
    posture at the arm's pose, no wrench, the previous command 0."""
    R, x = spatial.tool_pose(model.arm, q0)
    K = jnp.asarray(MAYR_START_STIFFNESS, q0.dtype)
    zero = jnp.zeros((), q0.dtype)
    return MayrState(K, 2.0 * jnp.sqrt(K), zero, zero, q0, x, quat_from_matrix(R), jnp.zeros(6, q0.dtype), jnp.zeros_like(q0))


def mayr_command(g: MayrCartesianImpedanceGains, model, ref, t, q, dq, s: MayrState) -> MayrState:
    """The memory of the period at t: the four filters stepped toward their targets, then τ."""
    f = g.update_frequency
    x_t, quat_t, wrench_t, _ = _mayr_targets(g, model, ref, t)
    K_t = jnp.maximum(jnp.concatenate([g.stiffness_translation, g.stiffness_rotation]), 0.0)
    D_t = jnp.concatenate([g.damping_translation, g.damping_rotation]) * 2.0 * _safe_sqrt(K_t)
    kns_t = jnp.maximum(g.stiffness_nullspace_stiffness, 0.0)
    dns_t = g.damping_nullspace_damping * 2.0 * _safe_sqrt(kns_t)

    a = filter_step(f, g.filtering_nullspace_config)
    q_ns = a * ref.posture + (1 - a) * s.q_ns
    a = filter_step(f, g.filtering_stiffness)
    K, D = a * K_t + (1 - a) * s.K, a * D_t + (1 - a) * s.D
    k_ns, d_ns = a * kns_t + (1 - a) * s.k_ns, a * dns_t + (1 - a) * s.d_ns
    q_ns = jnp.where(g.filtering_stiffness >= 1.0, ref.posture, q_ns)  # updateFilteredStiffness assigns it too
    a = filter_step(f, g.filtering_pose)
    x_d = a * x_t + (1 - a) * s.x_d
    quat_d = jnp.where(a >= 1.0, quat_t, slerp(s.quat_d, quat_t, a))
    a = filter_step(f, g.filtering_wrench)
    wrench = a * wrench_t + (1 - a) * s.wrench

    arm = model.arm
    B = arm.base_rotation
    J = spatial.tool_jacobian(arm, q)
    R, x = spatial.tool_pose(arm, q)
    quat = quat_from_matrix(R)
    quat = jnp.where(jnp.sum(quat_d * quat) < 0, -quat, quat)
    err = jnp.concatenate([x - x_d, rotation_vector(quat_mul(quat, quat_d * jnp.array([1.0, -1.0, -1.0, -1.0])))])
    v = J @ dq
    Ke = jnp.concatenate([_axes(B, K[:3]) @ err[:3], _axes(B, K[3:]) @ err[3:]])
    Dv = jnp.concatenate([_axes(B, D[:3]) @ v[:3], _axes(B, D[3:]) @ v[3:]])
    pinv = jnp.linalg.solve(J @ J.T + MAYR_PINV_DAMPING**2 * jnp.eye(6, dtype=J.dtype), J)  # (Jᵀ)^+, damped
    null = jnp.eye(q.shape[0], dtype=J.dtype) - J.T @ pinv
    tau_d = J.T @ (-Ke - Dv) + null @ (k_ns * (q_ns - q) - d_ns * dq) + J.T @ wrench
    step = tau_d - s.tau
    tau = jnp.where(jnp.abs(step) <= g.delta_tau_max, tau_d, s.tau + jnp.clip(step, -g.delta_tau_max, g.delta_tau_max))
    return MayrState(K, D, k_ns, d_ns, q_ns, x_d, quat_d, wrench, tau)


class MayrCartesianImpedance(operational.Law):
    gains = MayrCartesianImpedanceGains
    init = staticmethod(_mayr_init)

    @staticmethod
    def update(g, model, ref, t, q, dq, contact, state, dt):
        return mayr_command(g, model, ref, t, q, dq, state)

    @staticmethod
    def torque(g, model, ref, t, q, dq, contact, state):
        _, _, _, (c1, c2, h_d, f_d) = _mayr_targets(g, model, ref, t)
        return state.tau + spatial.gravity(model.arm, q), {"c1_d": c1, "c2_d": c2, "h_d": h_d, "f_d": f_d}

    @staticmethod
    def rates(g, start):
        K = jnp.max(g.stiffness_translation)
        D = jnp.max(g.damping_translation * 2.0 * _safe_sqrt(g.stiffness_translation))
        return K, D, [D / start.m, _safe_sqrt(K / start.m)]




# ----------------------------------------------------------------------------------------------
# The ROS 2 parameter file

# gains field -> the package's parameter
_NAMES = {**{f"stiffness_translation_{a}": f"stiffness.translation.{a}" for a in AXES},
          **{f"stiffness_rotation_{a}": f"stiffness.rotation.{a}" for a in AXES},
          "stiffness_nullspace_stiffness": "stiffness.nullspace_stiffness",
          **{f"damping_translation_{a}": f"damping.translation.{a}" for a in AXES},
          **{f"damping_rotation_{a}": f"damping.rotation.{a}" for a in AXES},
          "damping_nullspace_damping": "damping.nullspace_damping",
          **{f"filtering_{k}": f"filtering.{k}" for k in ("nullspace_config", "stiffness", "pose", "wrench")},
          "delta_tau_max": "delta_tau_max", "update_frequency": "update_frequency"}


def _values(g) -> dict:
    """{field name: float} of the gains, per axis."""
    out = {}
    for f in g.fields():
        v = getattr(g, f.path[0])
        out[f.name] = float(v[f.path[1]] if len(f.path) > 1 else v)
    return out


def mayr_gains(**given) -> MayrCartesianImpedanceGains:
    """The gains with the package's declared defaults where not given (field names, per axis)."""
    values = {field: MAYR_DECLARED[param][1] for field, param in _NAMES.items()}
    unknown = set(given) - set(values)
    if unknown:
        from diffforce.errors import InputError
        raise InputError(f"mayr_gains: unknown gain {sorted(unknown)[0]!r}; allowed: {', '.join(values)}")
    values.update({k: float(v) for k, v in given.items()})
    vec = lambda name: jnp.asarray([values[f"{name}_{a}"] for a in AXES])
    scalars = {k: jnp.asarray(values[k]) for k in MayrCartesianImpedanceGains._fields if k in values}
    return MayrCartesianImpedanceGains(**{**scalars, **{k: vec(k) for k in ("stiffness_translation", "stiffness_rotation",
                                                                              "damping_translation", "damping_rotation")}})


def mayr_files(scn) -> dict:
    """{file name: YAML text} of the controller_manager parameter file for scn's gains."""
    g = scn.gains
    params = {_NAMES[k]: v for k, v in _values(g).items()}
    rate = 1.0 / float(scn.dt)
    notes = ros2.out_of_bounds(params, MAYR_DECLARED, MAYR_DECLARATIONS)
    if abs(params["update_frequency"] - rate) > 1e-9 * rate:
        notes.append(f"# NOTE: update_frequency = {params['update_frequency']!r} Hz is not the scenario's control rate "
                     f"{rate:g} Hz: the filters assume the former")
    header = [f"# diffforce: tuned gains of {scn.name} for Mayr et al.'s {MAYR_CONTROLLER} (ROS 2)",
              "# load with the controller_manager: ros2 control load_controller --set-state active "
              f"{MAYR_CONTROLLER} (--param-file this.yaml)",
              f"# {MAYR_TOOL_LINK}: the URDF link at diffforce's tool point (the tip's centre); add it by a fixed joint",
              "# the force set-point is streamed on ~/set_cartesian_wrench as (-f_d n, 0) in the root frame", *notes]
    params = {"joints": list(scn.model.arm.names), "end_effector": MAYR_TOOL_LINK, **params}
    return {f"{MAYR_CONTROLLER}.yaml": ros2.controller_file(header, MAYR_CONTROLLER, MAYR_PLUGIN, round(rate), params)}


def read_mayr_parameters(path: str | Path) -> MayrCartesianImpedanceGains:
    """The law's gains from a parameter file (the declared defaults for those it does not set);
    a malformed file is an InputError naming the key."""
    flat = ros2.read(path, MAYR_CONTROLLER, MAYR_DECLARED, MAYR_REQUIRED)
    return mayr_gains(**{field: flat[param] for field, param in _NAMES.items() if param in flat})
