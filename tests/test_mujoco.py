"""Spatial arms against MuJoCo (its own URDF import, mass matrix, bias forces, Jacobians and RK4):
the UR5 of example-robot-data, loaded by both from the same file.

How the holds are matched: MuJoCo's RK4 keeps `qfrc_applied` constant over a step, so the
project's side here holds the joint torques (and, in contact, the spring's joint forces computed
at the start of the step) constant over each step too; holding one side's force per step and
evaluating the other's in every stage would alone drift by O(dt).
"""
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce.physics import solids, spatial, urdf
from diffforce.simulation.integrators import rk4

mujoco = pytest.importorskip("mujoco")

DT = 1e-3


@pytest.fixture(scope="module")
def ur5():
    path = urdf.robot_description("ur_description/urdf/ur5_robot.urdf")
    text = path.read_text()  # MuJoCo reads the URDF once its meshes (.dae, which it cannot load) are stripped
    text = re.sub(r"<(visual|collision)>.*?</\1>", "", text, flags=re.S)
    model = mujoco.MjModel.from_xml_string(text)
    model.opt.timestep = DT
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT  # no joint-limit forces: free dynamics
    return model, urdf.load(path, end_link="wrist_3_link")  # MuJoCo fuses tool0 into wrist_3_link


@pytest.mark.slow
def test_mass_matrix_and_bias_forces_match_mujoco(ur5):
    model, arm = ur5
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, v = rng.uniform(-np.pi, np.pi, 6), rng.normal(size=6)
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_forward(model, data)
        M = np.zeros((6, 6))
        mujoco.mj_fullM(model, data, M)
        np.testing.assert_allclose(spatial.mass_matrix(arm, jnp.asarray(q)), M, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(spatial.bias(arm, jnp.asarray(q), jnp.asarray(v)), data.qfrc_bias, rtol=1e-10, atol=1e-11)
        jacp, jacr = np.zeros((3, 6)), np.zeros((3, 6))
        body = model.body("wrist_3_link").id
        mujoco.mj_jac(model, data, jacp, jacr, data.xpos[body], body)
        np.testing.assert_allclose(spatial.tool_jacobian(arm, jnp.asarray(q)), np.vstack([jacp, jacr]), atol=1e-12)


def held_rk4(arm, q0, dq0, generalized_force, steps):
    """The project's RK4 with each step's joint force held, like MuJoCo's qfrc_applied:
    generalized_force(k, q, dq) at the start of step k."""
    def field(q, dq, tau):
        return dq, spatial.forward_dynamics(arm, q, dq, tau)

    def step(x, k):
        tau = generalized_force(k, *x)
        q, dq = rk4(lambda t, q, dq: field(q, dq, tau), 0.0, *x, DT, as_loop=True)
        return (q, dq), q
    return np.asarray(jax.jit(lambda: jax.lax.scan(step, (q0, dq0), jnp.arange(steps))[1])())


READY = np.array([0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0])


@pytest.mark.slow
def test_an_open_loop_trajectory_matches_mujoco(ur5):
    """2 s under sinusoidal joint torques on top of the ready pose's gravity torques, from rest."""
    model, arm = ur5
    data = mujoco.MjData(model)
    data.qpos[:] = READY
    mujoco.mj_forward(model, data)
    hold = data.qfrc_bias.copy()
    t = np.arange(2000) * DT
    torques = hold + 2.0 * np.sin(np.outer(t, [1.0, 2.0, 3.0, 1.5, 2.5, 3.5]))
    ours = held_rk4(arm, jnp.asarray(READY), jnp.zeros(6), lambda k, q, dq: jnp.asarray(torques)[k], 2000)
    theirs = []
    for tau in torques:
        data.qfrc_applied[:] = tau
        mujoco.mj_step(model, data)
        theirs.append(data.qpos.copy())
    theirs = np.array(theirs)
    assert np.ptp(theirs, axis=0).max() > 0.5  # the arm moves
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_a_contact_case_fed_with_mujocos_states_matches(ur5):
    """The tool tip pushed into a table: MuJoCo integrates the project's spring, evaluated at its
    own states with its own Jacobian; the project integrates the same with its own."""
    model, arm = ur5
    data = mujoco.MjData(model)
    data.qpos[:] = READY
    mujoco.mj_forward(model, data)
    body = model.body("wrist_3_link").id
    hold = data.qfrc_bias.copy()
    env = df.environment(2e4, damping=30.0, friction=0.3, slip_speed=1e-3)
    tip0 = np.asarray(spatial.tool_pose(arm, jnp.asarray(READY))[1])
    table = solids.table(float(tip0[2]) - 0.01)  # 1 cm below the tip
    push = np.array([0.0, 0.0, -40.0])  # a constant downward push through Jᵀ, and a sideways one
    drive = lambda J: J[:3].T @ (push + np.array([15.0, 0.0, 0.0]))

    def ours_force(k, q, dq):
        J = spatial.tool_jacobian(arm, q)
        x, dx = spatial.tool_pose(arm, q)[1], J[:3] @ dq
        f = solids.tip_contact(table, env, x, dx).force
        return jnp.asarray(hold) + J[:3].T @ (f + jnp.asarray(push) + jnp.array([15.0, 0.0, 0.0]))
    ours = held_rk4(arm, jnp.asarray(READY), jnp.zeros(6), ours_force, 500)

    theirs, forces = [], []
    for _ in range(500):
        jacp, jacr = np.zeros((3, 6)), np.zeros((3, 6))
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        point = data.xpos[body].copy()
        mujoco.mj_jac(model, data, jacp, jacr, point, body)
        f = np.asarray(solids.tip_contact(table, env, jnp.asarray(point), jnp.asarray(jacp @ data.qvel)).force)
        forces.append(f[2])
        data.qfrc_applied[:] = hold + jacp.T @ f + drive(np.vstack([jacp, jacr]))
        mujoco.mj_step(model, data)
        theirs.append(data.qpos.copy())
    assert max(forces) > 20.0  # it touched and pressed
    np.testing.assert_allclose(ours, np.array(theirs), rtol=0, atol=1e-9)
