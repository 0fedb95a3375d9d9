"""FZI's cartesian_compliance_controller (github.com/fzi-forschungszentrum-informatik/cartesian_controllers,
BSD-3-Clause), ROS 2 branch, with its default `forward_dynamics` IK solver: read from
cartesian_compliance_controller/src/cartesian_compliance_controller.cpp,
cartesian_motion_controller/src/cartesian_motion_controller.cpp,
cartesian_force_controller/src/cartesian_force_controller.cpp and cartesian_controller_base/src/
{cartesian_controller_base,ForwardDynamicsSolver,IKSolver,SpatialPDController,PDController}.cpp at
commit f53f798029ea5e05993e8a5d1736c713379af0e2; re-implemented here from those equations.

The package turns a Cartesian error into joint position commands by simulating a virtual model of
the arm. Per control period, from the sample at t_k (q measured; the internal velocity and the
pose of the last simulated step are memory), `solver.iterations` times, with Δ = 0.02 s:

    e_x = clamp₁(x_t - x(q_pose)),  e_r = clamp₁(rotation vector of R_t R(q_pose)ᵀ)   (norms ≤ 1)
    w = R_c K R_cᵀ e + R_c f_s + w_t           R_c: compliance_ref_link's rotation at q_cur
    u = s (P w + D (w - w_prev)/Δ)             per base axis; w_prev ← w
    q̈ = M_v(q_cur)⁻¹ J(q_cur)ᵀ u
    q_cur ← clamp_limits(q_cur + Δ q̇_v),  q̇_v ← 0.9 (q̇_v + Δ q̈),  q_pose ← q_cur

with q_cur = q at the first iteration (synchronizeJointPositions) while q_pose is still the last
step's (updateKinematics is not run on synchronisation). M_v is the virtual model's inertia: every
moving link a point mass `link_mass` at its frame with 10⁻⁶ kg m² about it, the end-effector 1 kg
with 1 kg m² (buildGenericModel). The command is q_cur (position interface).

diffforce's model of the robot, not the package's: end_effector_link, compliance_ref_link and
ft_sensor_ref_link are the tool frame; the sensor reads the contact force at the tool point
(f_s = F_c, no moment); the target wrench is in the base frame (hand_frame_control: false),
w_t = (-f_d n, 0); the target pose is (c1_d, c2_d, h_d, R_d); and the robot's joint position
interface is a servo of bandwidth ω_s: τ = M(q)(ω_s²(q_cmd - q) - 2ω_s q̇) + C q̇ + G + F.
"""
import dataclasses
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from diffforce.control import operational
from diffforce.control.deployed import ros2
from diffforce.control.deployed.franka import _safe_sqrt, quat_from_matrix
from diffforce.errors import InputError
from diffforce.fields import NON_NEGATIVE, POSITIVE, Field, Rule
from diffforce.physics import spatial

FZI_PERIOD = 0.02  # the internal 'simulation time' per iteration, independent of the control period
FZI_VELOCITY_DECAY = 0.9  # ForwardDynamicsSolver: 10 % global damping per step
FZI_MAX_ERROR = 1.0  # computeMotionError: the largest distance [m] and angle [rad]
FZI_EE_MASS, FZI_EE_INERTIA, FZI_LINK_INERTIA = 1.0, 1.0, 1e-6  # buildGenericModel
FZI_MAX_ITERATIONS = 10  # diffforce's bound on solver.iterations (a fixed-length, masked loop)
FZI_CONTROLLER = "cartesian_compliance_controller"
FZI_PLUGIN = "cartesian_compliance_controller/CartesianComplianceController"
FZI_TOOL_LINK = "tool_point"
FZI_SERVO_BANDWIDTH = 60.0  # [rad/s] diffforce's default for the robot's joint position servo
AXES = ("trans_x", "trans_y", "trans_z", "rot_x", "rot_y", "rot_z")

# the packages' auto_declare / declare_parameter calls: name: (type, default, bounds)
FZI_DECLARED = {
    "ik_solver": ("string", "forward_dynamics", None),
    "robot_description": ("string", "", None),
    "robot_base_link": ("string", "", None),
    "end_effector_link": ("string", "", None),
    "joints": ("string_array", [], None),
    "command_interfaces": ("string_array", [], None),
    "solver.error_scale": ("double", 1.0, None),
    "solver.iterations": ("int", 1, None),
    "solver.publish_state_feedback": ("bool", False, None),
    "solver/forward_dynamics/link_mass": ("double", 0.1, None),
    **{f"pd_gains.{a}.{k}": ("double", 0.0, None) for a in AXES for k in "pd"},
    "ft_sensor_ref_link": ("string", "", None),
    "hand_frame_control": ("bool", True, None),
    "compliance_ref_link": ("string", "", None),
    **{f"stiffness.{a}": ("double", 500.0 if a.startswith("trans") else 50.0, None) for a in AXES},
}
# on_configure's checks: each of these empty or absent fails the configuration
FZI_REQUIRED = ("robot_base_link", "end_effector_link", "joints", "command_interfaces", "ft_sensor_ref_link",
                "compliance_ref_link")
ITERATIONS = Rule(lambda v: (v >= 1) & (v <= FZI_MAX_ITERATIONS) & (v == v // 1), f"an integer in [1, {FZI_MAX_ITERATIONS}]")


class FziCartesianComplianceGains(NamedTuple):
    """FZI's cartesian_compliance_controller with the forward-dynamics solver, tracked by a joint
    position servo (docs/deployed.md). Names are the package's parameters with '.' and '/' as '_',
    but servo_bandwidth, which is diffforce's model of the robot."""

    stiffness: Array  # (6,) [N/m, N m/rad] in compliance_ref_link's axes
    pd_p: Array  # (6,) [-] per base axis
    pd_d: Array  # (6,) [s]
    solver_error_scale: Array  # [-]
    solver_iterations: Array  # [-] integer
    solver_forward_dynamics_link_mass: Array  # [kg]
    servo_bandwidth: Array  # [rad/s]

    def fields(self) -> tuple[Field, ...]:
        unit = lambda a, trans, rot: trans if a.startswith("trans") else rot
        return (*(Field(f"stiffness_{a}", ("stiffness", k), unit(a, "N/m", "N m/rad"), f"compliance stiffness, {a} of compliance_ref_link", NON_NEGATIVE)
                  for k, a in enumerate(AXES)),
                *(Field(f"pd_gains_{a}_p", ("pd_p", k), "", f"solver's proportional gain, {a} of the base", NON_NEGATIVE)
                  for k, a in enumerate(AXES)),
                *(Field(f"pd_gains_{a}_d", ("pd_d", k), "s", f"solver's derivative gain, {a} of the base", NON_NEGATIVE)
                  for k, a in enumerate(AXES)),
                Field("solver_error_scale", ("solver_error_scale",), "", "scale of the solver's input", POSITIVE),
                Field("solver_iterations", ("solver_iterations",), "", "virtual-model steps per control period", ITERATIONS),
                Field("solver_forward_dynamics_link_mass", ("solver_forward_dynamics_link_mass",), "kg", "virtual mass of each moving link", POSITIVE),
                Field("servo_bandwidth", ("servo_bandwidth",), "rad/s", "bandwidth of the robot's joint position servo (diffforce's model)", POSITIVE))


class FziState(NamedTuple):
    q_pose: Array  # (n,) the joint positions of the last simulated step: the command
    dq_v: Array  # (n,) the virtual model's joint velocities
    w_prev: Array  # (6,) the PD's last input, base axes


def virtual_arm(arm: spatial.SpatialArm, link_mass) -> spatial.SpatialArm:
    """The solver's generic model of the arm: point masses at the link frames, 1 kg (1 kg m²) at
    the tool point, no armature or payload."""
    n = arm.dof
    dt = arm.mass.dtype
    link_mass = jnp.asarray(link_mass, dt)
    c_ee = arm.tool_translation + arm.tool_length * arm.tool_rotation[:, 2]  # tool point, last link's frame
    m_last = link_mass + FZI_EE_MASS
    c_last = c_ee * (FZI_EE_MASS / m_last)
    eye = jnp.eye(3, dtype=dt)
    shift = lambda m, d: m * (jnp.sum(d * d) * eye - jnp.outer(d, d))
    I_last = (FZI_LINK_INERTIA + FZI_EE_INERTIA) * eye + shift(link_mass, -c_last) + shift(FZI_EE_MASS, c_ee - c_last)
    mass = jnp.concatenate([jnp.full(n - 1, link_mass, dt), m_last[None]])
    com = jnp.concatenate([jnp.zeros((n - 1, 3), dt), c_last[None]])
    inertia = jnp.concatenate([jnp.broadcast_to(FZI_LINK_INERTIA * eye, (n - 1, 3, 3)), I_last[None]])
    return dataclasses.replace(arm, mass=mass, com=com, inertia=inertia, armature=jnp.zeros(n, dt),
                               payload_mass=jnp.zeros((), dt))


def clamped_rotation_vector(R: Array) -> Array:
    """The rotation vector of R (angle in [0, π]) with its angle clamped to FZI_MAX_ERROR."""
    quat = quat_from_matrix(R)  # w >= 0
    w, v = quat[0], quat[1:]
    n2 = jnp.sum(v * v)
    n = _safe_sqrt(n2)
    angle = 2.0 * jnp.arctan2(n, w)
    ratio = jnp.where(n2 > 0, jnp.minimum(angle, FZI_MAX_ERROR) / jnp.where(n2 > 0, n, 1.0), 2.0 / w)
    return ratio * v


def _clamp_limits(arm, q):
    lo, hi = arm.lower, arm.upper
    free = jnp.isnan(lo) | jnp.isnan(hi)  # continuous joints
    return jnp.where(free, q, jnp.clip(q, jnp.where(free, -jnp.inf, lo), jnp.where(free, jnp.inf, hi)))


def _fzi_targets(model, ref, t):
    (c1, *_), (c2, *_), (h_d, *_), (f_d, *_) = operational._desired(ref, t)
    x = operational.task_point(model, ref, c1, c2, h_d)
    return x, jnp.concatenate([-f_d * ref.frame[2], jnp.zeros(3, ref.frame.dtype)]), (c1, c2, h_d, f_d)


def _fzi_init(g, model, ref, q0, dq0):
    """As on_activate leaves it: the model at the arm's joints at rest, the PD's memory 0, the
    target pose the current one (diffforce's reference gives it from t = 0)."""
    return FziState(q0, jnp.zeros_like(q0), jnp.zeros(6, q0.dtype))


def fzi_command(g: FziCartesianComplianceGains, model, ref, t, q, contact, s: FziState) -> FziState:
    """The memory of the period at t: the solver's iterations from the measured q."""
    arm = model.arm
    virt = virtual_arm(arm, g.solver_forward_dynamics_link_mass)
    B = arm.base_rotation
    x_t, w_t, _ = _fzi_targets(model, ref, t)
    R_t = ref.rotation
    f_sensor = spatial.tool_pose(arm, q)[0].T @ contact.force  # read in the sensor's (tool) frame
    K_t, K_r = g.stiffness[:3], g.stiffness[3:]
    to_base = lambda w: jnp.concatenate([B.T @ w[:3], B.T @ w[3:]])
    to_world = lambda w: jnp.concatenate([B @ w[:3], B @ w[3:]])

    def iteration(carry, i):
        q_cur, q_pose, dq_v, w_prev = carry
        R_p, x_p = spatial.tool_pose(arm, q_pose)
        dp = x_t - x_p
        d2 = jnp.sum(dp * dp)
        dp = dp * jnp.where(d2 > FZI_MAX_ERROR**2, FZI_MAX_ERROR / _safe_sqrt(jnp.where(d2 > 0, d2, 1.0)), 1.0)
        er = clamped_rotation_vector(R_t @ R_p.T)
        R_c, _ = spatial.tool_pose(arm, q_cur)
        w = jnp.concatenate([R_c @ (K_t * (R_c.T @ dp)) + R_c @ f_sensor, R_c @ (K_r * (R_c.T @ er))]) + w_t
        w_b = to_base(w)
        u = g.solver_error_scale * to_world(g.pd_p * w_b + g.pd_d * (w_b - w_prev) / FZI_PERIOD)
        J = spatial.tool_jacobian(arm, q_cur)
        ddq = spatial.solve_spd(spatial.mass_matrix(virt, q_cur), J.T @ u)
        q_new = _clamp_limits(arm, q_cur + FZI_PERIOD * dq_v)
        dq_new = FZI_VELOCITY_DECAY * (dq_v + FZI_PERIOD * ddq)
        active = i < g.solver_iterations
        new = (q_new, q_new, dq_new, w_b)
        return tuple(jnp.where(active, a, b) for a, b in zip(new, carry)), None

    (_, q_pose, dq_v, w_prev), _ = jax.lax.scan(iteration, (q, s.q_pose, s.dq_v, s.w_prev),
                                               jnp.arange(FZI_MAX_ITERATIONS, dtype=q.dtype))
    return FziState(q_pose, dq_v, w_prev)


def servo_torque(g, model, q, dq, q_cmd):
    """diffforce's model of the robot's joint position interface: a critically damped servo."""
    w = g.servo_bandwidth
    M = spatial.mass_matrix(model.arm, q)
    return M @ (w * w * (q_cmd - q) - 2.0 * w * dq) + spatial.bias(model.arm, q, dq) + spatial.joint_friction(model.arm, dq)


class FziCartesianCompliance(operational.Law):
    gains = FziCartesianComplianceGains
    init = staticmethod(_fzi_init)

    @staticmethod
    def update(g, model, ref, t, q, dq, contact, state, dt):
        return fzi_command(g, model, ref, t, q, contact, state)

    @staticmethod
    def torque(g, model, ref, t, q, dq, contact, state):
        _, _, (c1, c2, h_d, f_d) = _fzi_targets(model, ref, t)
        return servo_torque(g, model, q, dq, state.q_pose), {"c1_d": c1, "c2_d": c2, "h_d": h_d, "f_d": f_d}

    @staticmethod
    def rates(g, start):
        return 0.0, 0.0, [2.0 * g.servo_bandwidth]




# ----------------------------------------------------------------------------------------------
# The ROS 2 parameter file

def _names() -> dict:
    """gains field -> the package's parameter (servo_bandwidth has none)."""
    return {**{f"stiffness_{a}": f"stiffness.{a}" for a in AXES},
            **{f"pd_gains_{a}_{k}": f"pd_gains.{a}.{k}" for a in AXES for k in "pd"},
            "solver_error_scale": "solver.error_scale", "solver_iterations": "solver.iterations",
            "solver_forward_dynamics_link_mass": "solver/forward_dynamics/link_mass"}


def fzi_gains(**given) -> FziCartesianComplianceGains:
    """The gains with the package's declared defaults where not given (field names, per axis)."""
    names = _names()
    values = {field: FZI_DECLARED[param][1] for field, param in names.items()}
    values["servo_bandwidth"] = FZI_SERVO_BANDWIDTH
    unknown = set(given) - set(values)
    if unknown:
        raise InputError(f"fzi_gains: unknown gain {sorted(unknown)[0]!r}; allowed: {', '.join(values)}")
    values.update(given)
    vec = lambda fmt: jnp.asarray([float(values[fmt.format(a)]) for a in AXES])
    return FziCartesianComplianceGains(vec("stiffness_{}"), vec("pd_gains_{}_p"), vec("pd_gains_{}_d"),
                                       *(jnp.asarray(float(values[k])) for k in FziCartesianComplianceGains._fields[3:]))


def _base_link(arm) -> str:
    first = arm.links[0] if arm.links else ""
    return first[:-1] + "0" if first.endswith("link1") else "base_link"


def fzi_files(scn) -> dict:
    """{file name: YAML text} of the controller_manager parameter file for scn's gains."""
    g = scn.gains
    params = {}
    for f in g.fields():
        if f.name in _names():
            v = getattr(g, f.path[0])
            v = float(v[f.path[1]] if len(f.path) > 1 else v)
            params[_names()[f.name]] = int(round(v)) if f.name == "solver_iterations" else v
    rate = 1.0 / float(scn.dt)
    header = [f"# diffforce: tuned gains of {scn.name} for FZI's {FZI_CONTROLLER} (ROS 2, forward_dynamics solver)",
              f"# load with the controller_manager: ros2 control load_controller --set-state active {FZI_CONTROLLER} "
              "(--param-file this.yaml)",
              f"# {FZI_TOOL_LINK}: the URDF link at diffforce's tool point (the tip's centre), the F/T sensor's "
              "frame as well; add it by a fixed joint",
              "# the target pose is streamed on ~/target_frame, the force set-point on ~/target_wrench as "
              "(-f_d n, 0) in robot_base_link",
              f"# the joint position servo assumed in diffforce: bandwidth {float(g.servo_bandwidth)!r} rad/s "
              "(not a parameter of the package)"]
    params = {"robot_base_link": _base_link(scn.model.arm), "end_effector_link": FZI_TOOL_LINK,
              "ft_sensor_ref_link": FZI_TOOL_LINK, "compliance_ref_link": FZI_TOOL_LINK,
              "joints": list(scn.model.arm.names), "command_interfaces": ["position"], "hand_frame_control": False,
              "ik_solver": "forward_dynamics", **params}
    return {f"{FZI_CONTROLLER}.yaml": ros2.controller_file(header, FZI_CONTROLLER, FZI_PLUGIN, round(rate), params)}


def read_fzi_parameters(path: str | Path, servo_bandwidth: float = FZI_SERVO_BANDWIDTH) -> FziCartesianComplianceGains:
    """The law's gains from a parameter file (the declared defaults for those it does not set, the
    given servo bandwidth); a malformed file is an InputError naming the key."""
    flat = ros2.read(path, FZI_CONTROLLER, FZI_DECLARED, FZI_REQUIRED)
    key = f"{FZI_CONTROLLER}.ros__parameters"
    if flat.get("ik_solver", "forward_dynamics") != "forward_dynamics":
        raise InputError(f"{path}: key {key}.ik_solver = {flat['ik_solver']!r}: diffforce models the forward_dynamics solver only")
    if flat.get("hand_frame_control", True) is not False:
        raise InputError(f"{path}: key {key}.hand_frame_control = {flat.get('hand_frame_control', True)!r}: diffforce "
                         "models the target wrench in robot_base_link, false")
    if flat.get("command_interfaces") != ["position"]:
        raise InputError(f"{path}: key {key}.command_interfaces = {flat.get('command_interfaces')!r}: diffforce models "
                         "the position interface, ['position']")
    it = flat.get("solver.iterations", 1)
    if not 1 <= it <= FZI_MAX_ITERATIONS:
        raise InputError(f"{path}: key {key}.solver.iterations = {it!r}: an integer in [1, {FZI_MAX_ITERATIONS}]")
    names = _names()
    return fzi_gains(servo_bandwidth=servo_bandwidth, **{field: flat[param] for field, param in names.items() if param in flat})
