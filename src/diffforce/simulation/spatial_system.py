"""Spatial arms as a System (simulation/system.py; docs/spec.md §12): what the rollout's loop, the
checks and the studies need from a plant whose arm is a `SpatialArm` and whose surface a solid
(physics/solids.py).

    (M(q) + armature) q̈ + C(q, q̇) q̇ + G(q) + friction(q̇) = sat(τ) + J_v(q)ᵀ F_c

F_c is the tip contact's force on the arm; sat clips the command to the plant's effort limits
(the actuators' range, from the URDF). The controller measures F_c (a wrist force sensor) and the
state; the laws are in control/operational.py.
"""
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control import laws, operational
from diffforce.control.signals import signal
from diffforce.errors import InputError
from diffforce.physics import sensors as sensors_lib
from diffforce.physics import solids, spatial
from diffforce.simulation import samples, validation
from diffforce.simulation.integrators import integrate_period
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import Step, Switch

ARM = spatial.SpatialArm
NAME = "spatial"
EFFORT_LIMITED = True  # the URDF's effort limits clip every command
START_DEPTH = validation.SPATIAL_START_DEPTH
POSITION_UNIT = ("mm", 1e3)  # a robot's tool moves millimetres
LOOP_ON_CPU = True  # a batch's lanes one at a time on CPU (system.over_lanes)
STUDY_COLUMNS = ("saturated_s",)  # how long any joint's command was beyond its effort limit
# Its held loop's rest is found by rolling out to it and Newton on the period map (a force
# integral frozen out of contact also rests hovering: analysis/stability.py)
REST_BY_APPROACH = True
FROM_URDF = True  # its arm is a URDF robot: an identification names its joints
GRADIENT_COST = 6.5  # a value and gradient / a loss (`benchmarks/bench_spatial.py gradients`)


def dof(arm) -> int:
    return arm.dof


def planned_rate(arm, batched: bool) -> tuple[float, str]:
    """Integrator steps per second planned for studies (studies/budget.py), and their benchmark:
    about in proportion to the joints, from the 7-joint Panda of bench_spatial.py (batched on 2 CPU
    devices: 2.1e6 steps/s × joints; one rollout alone: 8.4e5)."""
    n = dof(arm)
    return (2.1e6 if batched else 8.4e5) / n, f"a {n}-joint spatial arm (benchmarks/bench_spatial.py)"


def gravity(arm, q):
    return spatial.gravity(arm, jnp.stack(list(q)) if isinstance(q, tuple | list) else q)


def held(scn, t):
    """The scenario with every reference held at its value at t."""
    ref = scn.reference
    return scn.replace(reference=ref._replace(**{part: signal(offset=getattr(ref, part)(t))
                                                 for part in ("position", "lateral", "height", "force")}))


def columns(traj) -> list[str]:
    """A spatial arm's CSV columns: time, joints, the tool, the contact, then the saturation flags."""
    n = sum(1 for k in traj if k.startswith("tau") and k[3:].isdigit())
    joints = [f"{name}{i + 1}" for name in ("q", "dq", "tau") for i in range(n)]
    tool = ["x", "y", "z", "c1", "c2", "h", "c1_d", "c2_d", "h_d", "h_c", "v", "v_d", "e_t", "f_n", "f_t", "f_d", "depth",
            "manipulability"]
    order = ["t", *joints, *tool, *(f"sat{i + 1}" for i in range(n))]
    return [k for k in order if k in traj] + [k for k in traj if k not in order]


def describe(arm) -> str:
    return f"{arm.name} ({arm.dof} joints)"


def start_depth(scn):
    """How far inside the plant's surface the tool tip starts [m] (negative: outside)."""
    return measure(scn, scn.q0, scn.dq0).depth


def sample_width(arm) -> int:
    """How many columns a sample has (for memory estimates before a rollout)."""
    return 20 + 4 * arm.dof


def valid_bodies(scn) -> Array:
    """The plant's and the model's bodies physically consistent (spatial.consistent_bodies), and the
    sensors' levels within their rules against the control period, traced."""
    ok = jnp.ones((), bool) if scn.sensors is None else sensors_lib.valid(scn.sensors, scn.dt)
    for _, arm in _spatial_arms(scn):
        ok = ok & jnp.all(jnp.stack([jnp.all(part) for part in spatial.consistent_bodies(arm)]))
    return ok


def step(scn) -> Step:
    """What the rollout's loop needs: the controller measures, updates its memory, commands; with
    sensors (physics/sensors.py) it measures through them and commands through the actuators."""
    def control(s, t, q, dq, state):
        contact = measure(s, q, dq)
        if s.sensors is None:
            state = update_state(s, t, q, dq, contact, state)
            tau, desired = commanded(s, t, q, dq, contact, state)
            return state, tau, contact, desired
        law, memory = state
        k = jnp.round(t / s.dt).astype(jnp.int32)  # the period's index keys its noise
        seen, q_seen, dq_seen, memory = _sensed(s, q, dq, contact, memory, k)
        law = update_state(s, t, q_seen, dq_seen, seen, law)
        tau, desired = commanded(s, t, q_seen, dq_seen, seen, law)
        tau, memory = sensors_lib.actuate(s.sensors, memory, tau, s.dt, k)
        return (law, memory), tau, contact, desired  # the sample records the true contact

    def advance(s, t, q, dq, held_tau, state):
        if isinstance(held_tau, Switch):  # control jitter: the previous command until the new one arrives
            late = held_tau.at
            q, dq = integrate_period(s, field(s, saturate(s, held_tau.before), state), t, q, dq, as_loop=True,
                                     span=late, steps=1)
            return integrate_period(s, field(s, saturate(s, held_tau.after), state), t + late, q, dq, as_loop=True,
                                    span=s.dt - late)
        held_tau = None if held_tau is None else saturate(s, held_tau)
        return integrate_period(s, field(s, held_tau, state), t, q, dq, as_loop=True)

    return Step(initial_state, control, saturate, advance, sample, lambda s: (s.q0, s.dq0), peel_first=False)


def _contact(scn, q, dq, kinematics):
    """(the tool point's translational Jacobian J_v (3, n), the contact at the plant's tool tip)."""
    arm = scn.plant.arm
    J_v = spatial.tool_jacobian(arm, q, kinematics)[:3]
    x = kinematics[1][1]
    dx = jnp.sum(J_v * dq[None, :], axis=1)
    return J_v, solids.tip_contact(scn.plant.surface, scn.plant.contact, x, dx, arm.tip_radius)


def _sensed(scn, q, dq, contact, memory, k):
    """(the contact as the wrist sensor reports it, the joints as measured, the memory)."""
    force, q_seen, dq_seen, memory = sensors_lib.read(scn.sensors, memory, contact.force, q, dq, scn.dt, k)
    normal = scn.plant.surface.outward(spatial.tool_pose(scn.plant.arm, q_seen)[1])
    return contact._replace(force=force, normal_force=jnp.sum(force * normal)), q_seen, dq_seen, memory


def measure(scn, q, dq) -> solids.TipContact:
    """The contact at the plant's tool tip."""
    return _contact(scn, q, dq, spatial.forward_kinematics(scn.plant.arm, q))[1]


def commanded(scn, t, q, dq, contact, state):
    """(τ the controller commands, desired values)."""
    return laws.torque(scn.gains, scn.model, scn.reference, t, q, dq, contact, state)


def saturate(scn, tau):
    limit = scn.plant.arm.effort_limit
    return jnp.clip(tau, -limit, limit)


def field(scn, held_tau, state):
    """(t, q, q̇) -> (q̇, q̈): the controller inside every stage when held_tau is None, else held."""
    arm = scn.plant.arm

    def f(t, q, dq):
        kinematics = spatial.forward_kinematics(arm, q)  # once for the contact and the mass matrix
        J_v, contact = _contact(scn, q, dq, kinematics)
        tau = held_tau if held_tau is not None else saturate(scn, commanded(scn, t, q, dq, contact, state)[0])
        tau = tau + jnp.sum(J_v * contact.force[:, None], axis=0)
        return dq, spatial.forward_dynamics(arm, q, dq, tau, kinematics)
    return f


def initial_state(scn):
    law = laws.initial_state(scn.gains, scn.model, scn.reference, scn.q0, scn.dq0)
    if scn.sensors is None:
        return law
    contact = measure(scn, scn.q0, scn.dq0)  # the filter starts at the first reading, the actuators at the first command
    tau0, _ = commanded(scn, jnp.zeros_like(scn.dt), scn.q0, scn.dq0, contact,
                        update_state(scn, jnp.zeros_like(scn.dt), scn.q0, scn.dq0, contact, law))
    return law, sensors_lib.initial(scn.sensors, contact.force, scn.q0, scn.dq0, tau0, scn.dt)


def update_state(scn, t, q, dq, contact, state):
    return laws.update_state(scn.gains, scn.model, scn.reference, t, q, dq, contact, state, scn.dt)


def sample(scn, t, q, dq, tau, command, contact: solids.TipContact, desired) -> samples.Sample:
    """One sample: joints, the tool in the world and in the task frame, the contact, the desired
    values, the manipulability, the commanded torques and which joints saturate."""
    ref = scn.reference
    state = operational.tool_state(scn.plant, ref, q, dq)  # the true tool, against the plant's surface
    n = q.shape[0]
    f_t = jnp.sqrt(jnp.sum((contact.force - contact.normal_force * scn.plant.surface.outward(state.x)) ** 2))
    f_d = desired.get("f_d", ref.force(t))
    # the position channel (analysis/metrics.py) is the first tangent coordinate; e_t the whole
    # tangent error, for paths in the plane
    v_d = desired.get("c1_d", ref.position(t))
    c2_d = desired.get("c2_d", ref.lateral(t))
    extra = dict(x=state.x[0], y=state.x[1], z=state.x[2], c1=state.c[0], c2=state.c[1], h=state.h,
                 depth=contact.depth, **{k: x for k, x in desired.items() if k not in samples.SCALARS})
    extra["e_t"] = jnp.sqrt((v_d - state.c[0]) ** 2 + (c2_d - state.c[1]) ** 2)
    extra["manipulability"] = spatial.manipulability(scn.plant.arm, q)
    limit = scn.plant.arm.effort_limit
    extra.update({f"sat{i + 1}": (jnp.abs(command[i]) > limit[i]).astype(t.dtype) for i in range(n)})
    joints = lambda x: tuple(x[i] for i in range(n))
    return samples.Sample(t, joints(q), joints(dq), joints(tau), joints(command), contact.normal_force, f_t, f_d,
                  state.c[0], v_d, extra)


def _spatial_arms(scn: Scenario):
    """(suffix, arm) of the plant's and the model's spatial arms (none for a planar scenario)."""
    if isinstance(scn.plant.arm, ARM):
        yield "", scn.plant.arm
    if isinstance(scn.model.arm, ARM):
        yield "_model", scn.model.arm


def _check_consistency(scn: Scenario) -> None:
    """The physical-consistency rule (spatial.consistent_bodies) on concrete arms, with a message
    naming the parameter or the link that breaks it (valid() applies the same rule traced)."""
    for who, arm in _spatial_arms(scn):
        parts = [validation.concrete(getattr(arm, key)) for key in ("mass", "inertia", "armature", "payload_mass")]
        if any(v is None for v in parts):
            continue
        mass, inertia, armature, payload = parts
        mass_ok, inertia_ok, payload_ok = spatial.consistent_bodies(
            arm.replace(mass=mass, inertia=inertia, armature=armature, payload_mass=payload))
        if not np.all(payload_ok):
            raise InputError(f"payload{who}={float(np.min(payload))!r} is invalid: must be >= 0 kg")
        for bad, ok in ((0, mass_ok), (1, inertia_ok)):
            if np.all(ok):
                continue
            at = tuple(np.argwhere(~np.broadcast_to(ok, mass.shape))[0])
            i, link = at[-1], f"link {arm.links[at[-1]]!r} (moved by joint {arm.names[at[-1]]!r})"
            if bad == 0:
                raise InputError(f"mass_{i + 1}{who}={mass[at].item()!r} kg of {link} is invalid: must be > 0 kg, or 0 "
                                 f"where armature_{i + 1}{who} > 0 (={armature[at].item()!r}) and the link has no inertia")
            I = inertia[at]
            raise InputError(f"the inertia of {link}{' in the model' if who else ''} is not physically consistent: its "
                             f"principal moments are {np.linalg.eigvalsh(0.5 * (I + I.T)).tolist()} kg m² "
                             f"(symmetric part); it must be {spatial.CONSISTENCY}")


def check(scn: Scenario, step_size: bool = True) -> Scenario:
    """check() for a spatial arm, after validation's common checks: sizes, parameter rules, the
    bodies' physical consistency, the start (inside the surface, beyond a joint limit, near a
    singular Jacobian) and the step size."""
    if scn.spring != "one_sided":
        raise InputError(f"spring={scn.spring!r}: a spatial arm's tip contact is one-sided (a surface pushes, never pulls)")
    if scn.sensors is not None and scn.control != "sampled":
        raise InputError(f"sensors need control=\"sampled\" (a sensor is read once per control period); got "
                         f"control={scn.control!r}")
    if scn.sensors is not None:
        sensors_lib.check(scn.sensors, validation.concrete(scn.dt))
    if type(scn.gains) not in laws.SPATIAL:
        raise InputError(f"gains of type {type(scn.gains).__name__} are no spatial law (a planar law?); a spatial arm takes one "
                         f"of {', '.join(t.__name__ for t in laws.SPATIAL)}")
    n = scn.plant.arm.dof
    law = laws.SPATIAL[type(scn.gains)]
    if n < law.min_joints:
        raise InputError(f"the {law.__name__} law needs an arm of at least {law.min_joints} joints (it inverts the tool's "
                         f"6 x 6 task-space inertia J M⁻¹ Jᵀ); {scn.plant.arm.name!r} has {n}: use a joint-space or "
                         "Jacobian-transpose law (joint_pd, spatial_stiffness)")
    for who, size in (("model arm", scn.model.arm.dof), ("q0", scn.q0.shape[-1]), ("dq0", scn.dq0.shape[-1]),
                      ("reference posture", scn.reference.posture.shape[-1])):
        if size != n:
            raise InputError(f"{who} has {size} joints; the plant arm {scn.plant.arm.name!r} has {n}")
    validation.check_static(scn)
    values = validation.check_values(scn)
    _check_consistency(scn)
    q0 = validation.concrete(scn.q0)
    if q0 is not None and q0.ndim == 1:
        arm = scn.plant.arm
        lower, upper = np.asarray(arm.lower), np.asarray(arm.upper)
        for i in np.flatnonzero((q0 < lower - 1e-12) | (q0 > upper + 1e-12)):
            raise InputError(f"q0[{i}]={q0[i]:.6g} is beyond the limits [{lower[i]:.6g}, {upper[i]:.6g}] of joint "
                             f"{arm.names[i]!r}")
        contact, reaches = _start(scn)
        depth = float(contact.depth)
        if depth > START_DEPTH:
            raise InputError(f"q0 starts the tool tip {depth:.4g} m inside the plant surface (an initial spring force of "
                             f"{float(contact.normal_force):.4g} N): start on or outside it (at most {START_DEPTH} m inside)")
        for who, reach in zip(("plant", "model"), map(float, reaches)):
            if not reach >= validation.SINGULAR:
                raise InputError(f"q0 is {reach:.3g} from a singular configuration of the {who} arm (manipulability, "
                                 f"at least {validation.SINGULAR} needed): start away from it")
    if step_size:
        validation.check_step_size(scn, values["dt"])
    return scn




@jax.jit
def _start(scn: Scenario):
    """(the contact at the start, the plant's and the model's manipulability there): one program
    for the eager start checks (op by op they were dozens)."""
    return measure(scn, scn.q0, scn.dq0), [spatial.manipulability(part.arm, scn.q0) for part in (scn.plant, scn.model)]


def step_rate(scn: Scenario) -> Array:
    """The step-size rule of a spatial arm at its start (validation.step_rate): the contact spring (and the controller's own
    stiffness along the normal) against the smallest mass the tool presents, 1/tr(J_v M⁻¹ J_vᵀ) (a
    lower bound of the smallest eigenvalue of the task-space inertia, without an eigen-solver); the
    joint-level rates of the gains, the joint damping against each joint's own inertia M_ii."""
    arm, g, q = scn.plant.arm, scn.gains, scn.q0
    M = spatial.mass_matrix(arm, q)
    J = spatial.tool_jacobian(arm, q)[:3]
    m = 1.0 / jnp.sum(J * spatial.solve_spd(M, J.T).T)
    M_ii = jnp.diagonal(M)
    k_e, b_e = scn.plant.contact.k_e, scn.plant.contact.damping
    stiff, damp = k_e, (jnp.zeros_like(k_e) if b_e is None else b_e)
    law_stiff, law_damp, law_rates = laws.SPATIAL[type(g)].rates(g, operational.StartInertia(m, M_ii, k_e, scn.model.contact.k_e))
    stiff, damp = stiff + law_stiff, damp + law_damp
    rates = [jnp.max(arm.damping / M_ii), *law_rates]
    rates += [jnp.sqrt(stiff / m), damp / m]
    return jnp.max(jnp.stack(rates)) * scn.dt / scn.substeps
