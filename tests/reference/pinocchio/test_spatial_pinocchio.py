"""Spatial arms from URDF (docs/spec.md §12) against Pinocchio (its own URDF parser and algorithms):
mass matrix, bias and gravity, RNEA, ABA, tool pose, Jacobian and J̇q̇ of five robots, a 1 % error
that fails the comparison, and URDF origins rotated as Pinocchio reads them. (The rest of the
spatial arms' checks: tests/unit/physics/test_spatial.py.)"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from robot_states import ROBOTS, random_states

from diffforce.physics import spatial, urdf

pin = pytest.importorskip("pinocchio")


def pinocchio_model(name):
    """Pinocchio's model of the same URDF, with the joints off the arm (fingers) locked at zero."""
    path, end = ROBOTS[name]
    path = urdf.robot_description(path)
    model = pin.buildModelFromUrdf(str(path))
    arm = urdf.load(path, end_link=end)
    lock = [model.getJointId(j) for j in model.names[1:] if j not in arm.names]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    assert tuple(model.names[1:]) == arm.names
    return model, model.getFrameId(end), arm


def pin_q(model, theta):
    """Pinocchio's configuration for joint angles theta: continuous joints as (cos, sin)."""
    return np.concatenate([[t] if model.joints[i + 1].nq == 1 else [math.cos(t), math.sin(t)] for i, t in enumerate(theta)])


def compare(model, frame, arm, theta, v, a, tau):
    """Each quantity of ours against Pinocchio's: their largest difference relative to Pinocchio's size."""
    data = model.createData()
    q = pin_q(model, theta)
    M = pin.crba(model, data, q)
    ref = {"M": np.triu(M) + np.triu(M, 1).T, "nle": pin.nonLinearEffects(model, data, q, v),
           "gravity": pin.computeGeneralizedGravity(model, data, q), "rnea": pin.rnea(model, data, q, v, a),
           "aba": pin.aba(model, data, q, v, tau)}
    pin.forwardKinematics(model, data, q, v, 0 * v)
    pin.updateFramePlacements(model, data)
    acc = pin.getFrameClassicalAcceleration(model, data, frame, pin.LOCAL_WORLD_ALIGNED)
    ref |= {"position": data.oMf[frame].translation, "rotation": data.oMf[frame].rotation,
            "jacobian": pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED),
            "jdot_qdot": np.concatenate([acc.linear, acc.angular])}
    ours = _ours(arm, jnp.asarray(theta), jnp.asarray(v), jnp.asarray(a), jnp.asarray(tau))
    return {k: float(np.max(np.abs(np.asarray(ours[k]) - ref[k])) / np.max(np.abs(ref[k]))) for k in ref}


@jax.jit
def _ours(arm, q, dq, ddq, tau):
    rotation, position = spatial.tool_pose(arm, q)
    return {"M": spatial.mass_matrix(arm, q), "nle": spatial.bias(arm, q, dq), "gravity": spatial.gravity(arm, q),
            "rnea": spatial.rnea(arm, q, dq, ddq), "aba": spatial.forward_dynamics(arm, q, dq, tau),
            "position": position, "rotation": rotation, "jacobian": spatial.tool_jacobian(arm, q),
            "jdot_qdot": spatial.tool_jdot_qdot(arm, q, dq)}


@pytest.mark.slow
@pytest.mark.parametrize("robot", list(ROBOTS))
def test_dynamics_and_kinematics_match_pinocchio(robot):
    model, frame, arm = pinocchio_model(robot)
    arm = arm.replace(damping=0 * arm.damping, friction=0 * arm.friction)  # Pinocchio's ABA has no joint friction
    worst = {}
    for state in random_states(arm):
        for k, err in compare(model, frame, arm, *state).items():
            worst[k] = max(worst.get(k, 0.0), err)
    assert max(worst.values()) < 1e-10, worst


@pytest.mark.slow
@pytest.mark.parametrize("change", ["mass", "length"])
def test_a_one_percent_error_in_a_mass_or_a_length_fails_the_comparison(change):
    model, frame, arm = pinocchio_model("panda")
    arm = arm.replace(damping=0 * arm.damping, friction=0 * arm.friction)
    if change == "mass":
        wrong = arm.replace(mass=arm.mass.at[3].multiply(1.01))
    else:
        wrong = arm.replace(placement_translation=arm.placement_translation.at[4].multiply(1.01))
    state = next(random_states(arm))
    assert max(compare(model, frame, arm, *state).values()) < 1e-10
    assert max(compare(model, frame, wrong, *state).values()) > 1e-4


def test_urdf_origins_are_rotated_by_fixed_axis_roll_pitch_yaw_as_pinocchio_reads_them():
    from lxml import etree

    from diffforce.physics.urdf import _origin
    rng = np.random.default_rng(3)
    for r, p, y in rng.uniform(-np.pi, np.pi, size=(50, 3)).tolist():
        xyz = rng.normal(size=3).tolist()
        T = _origin(etree.fromstring(f'<origin xyz="{xyz[0]!r} {xyz[1]!r} {xyz[2]!r}" rpy="{r!r} {p!r} {y!r}"/>'), "test")
        np.testing.assert_allclose(T[:3, :3], pin.rpy.rpyToMatrix(r, p, y), atol=1e-14)
        np.testing.assert_allclose(T[:3, 3], xyz, atol=0)
