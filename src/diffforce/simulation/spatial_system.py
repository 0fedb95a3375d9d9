"""The time step of a spatial arm (docs/spec.md §12): what the rollout's loop needs from a plant
whose arm is a `SpatialArm` and whose surface a solid (physics/solids.py).

    (M(q) + armature) q̈ + C(q, q̇) q̇ + G(q) + friction(q̇) = sat(τ) + J_v(q)ᵀ F_c

F_c is the tip contact's force on the arm; sat clips the command to the plant's effort limits
(the actuators' range, from the URDF). The controller measures F_c (a wrist force sensor) and the
state; the laws are in control/operational.py.
"""
import jax.numpy as jnp

from diffforce.control import operational
from diffforce.physics import solids, spatial


def is_spatial(scn) -> bool:
    return isinstance(scn.plant.arm, spatial.SpatialArm)


def _contact(scn, q, dq, kinematics):
    """(the tool point's translational Jacobian J_v (3, n), the contact at the plant's tool tip)."""
    arm = scn.plant.arm
    J_v = spatial.tool_jacobian(arm, q, kinematics)[:3]
    x = kinematics[1][1]
    dx = jnp.sum(J_v * dq[None, :], axis=1)
    return J_v, solids.tip_contact(scn.plant.surface, scn.plant.contact, x, dx, arm.tip_radius)


def measure(scn, q, dq) -> solids.TipContact:
    """The contact at the plant's tool tip."""
    return _contact(scn, q, dq, spatial.forward_kinematics(scn.plant.arm, q))[1]


def commanded(scn, t, q, dq, contact, state):
    """(τ the controller commands, desired values)."""
    return operational.torque(scn.gains, scn.model, scn.reference, t, q, dq, contact, state)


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
    return operational.initial_state(scn.gains, scn.model, scn.reference, scn.q0, scn.dq0)


def update_state(scn, t, q, dq, contact, state):
    return operational.update_state(scn.gains, scn.model, scn.reference, t, q, dq, contact, state, scn.dt)


def sample(scn, t, q, dq, tau, command, contact: solids.TipContact, desired) -> dict:
    """The columns of one sample: joints, the tool in the world and in the task frame, the contact,
    the desired values, the manipulability, the commanded torques and which joints saturate."""
    ref = scn.reference
    state = operational.tool_state(scn.plant, ref, q, dq)  # the true tool, against the plant's surface
    out = {"t": t}
    n = q.shape[0]
    for name, values in (("q", q), ("dq", dq), ("tau", tau)):
        out.update({f"{name}{i + 1}": values[i] for i in range(n)})
    out.update(x=state.x[0], y=state.x[1], z=state.x[2], c1=state.c[0], c2=state.c[1], h=state.h,
               f_n=contact.normal_force, f_t=jnp.sqrt(jnp.sum((contact.force - contact.normal_force
                                                             * scn.plant.surface.outward(state.x)) ** 2)),
               depth=contact.depth)
    out.update(desired)
    out.setdefault("f_d", ref.force(t))
    # the position channel (analysis/metrics.py) is the first tangent coordinate; e_t the whole
    # tangent error, for paths in the plane
    out["v"], out["v_d"] = state.c[0], desired.get("c1_d", ref.position(t))
    c2_d = desired.get("c2_d", ref.lateral(t))
    out["e_t"] = jnp.sqrt((out["v_d"] - state.c[0]) ** 2 + (c2_d - state.c[1]) ** 2)
    out["manipulability"] = spatial.manipulability(scn.plant.arm, q)
    limit = scn.plant.arm.effort_limit
    out.update({f"sat{i + 1}": (jnp.abs(command[i]) > limit[i]).astype(t.dtype) for i in range(n)})
    out.update({f"tau_cmd{i + 1}": command[i] for i in range(n)})  # before saturation: a loss's saturation term
    return out
