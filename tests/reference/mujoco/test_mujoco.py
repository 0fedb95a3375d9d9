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


UR5 = "ur_description/urdf/ur5_robot.urdf"


def mujoco_ur5():
    text = urdf.robot_description(UR5).read_text()  # MuJoCo reads the URDF once its meshes (.dae, which it cannot load) are stripped
    text = re.sub(r"<(visual|collision)>.*?</\1>", "", text, flags=re.S)
    model = mujoco.MjModel.from_xml_string(text)
    model.opt.timestep = DT
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT  # no joint-limit forces: free dynamics
    return model


@pytest.fixture(scope="module")
def ur5():
    return mujoco_ur5(), urdf.load(urdf.robot_description(UR5), end_link="wrist_3_link")  # MuJoCo fuses tool0 into wrist_3_link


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


def _impedance_on_mujoco(model, data, body, gains, ref, table_z, env, steps, gate=0.0):
    """Cartesian impedance with its PI force loop, written again here in NumPy on MuJoCo's M, bias
    forces, Jacobians, body pose and quaternions, sampled once per step and held over MuJoCo's
    forward dynamics in each RK4 stage, where the contact spring acts (as in the project's sampled
    rollout: the controller holds its torque over the period, the surface pushes continuously; the
    force integral takes the sample's error before the command is formed)."""
    n = model.nv
    E = np.asarray(ref.frame)
    E6 = np.block([[E, np.zeros((3, 3))], [np.zeros((3, 3)), E]])
    origin, posture = np.asarray(ref.origin), np.asarray(ref.posture)
    K = np.concatenate([gains.k_t, gains.k_r])
    zeta = np.concatenate([np.full(3, gains.zeta_t), np.full(3, gains.zeta_r)])

    def kinematics(q, v):
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_forward(model, data)
        jacp, jacr = np.zeros((3, n)), np.zeros((3, n))
        mujoco.mj_jac(model, data, jacp, jacr, data.xpos[body], body)
        return np.vstack([jacp, jacr]), data.xpos[body].copy(), data.xmat[body].reshape(3, 3).copy()

    def contact(x, dx):
        depth, rate = table_z - x[2], -dx[2]
        f_n = max(env.k_e * depth + env.damping * rate, 0.0) if depth > 0 else 0.0
        return np.array([0.0, 0.0, f_n])

    def control(t, q, v, f_n, integral):
        J, x, R = kinematics(q, v)
        M = np.zeros((n, n))
        mujoco.mj_fullM(model, data, M)
        bias = data.qfrc_bias.copy()
        Minv_Jt = np.linalg.solve(M, J.T)
        Lam_inv = J @ Minv_Jt
        mass = 1.0 / np.einsum("ij,jk,ik->i", E6, Lam_inv, E6)
        D = 2.0 * zeta * np.sqrt(K * mass)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, (np.asarray(ref.rotation) @ R.T).ravel())
        e_o = 2.0 * np.sign(quat[0]) * quat[1:]
        vel = J @ v
        c1_d, c2_d, h_d, f_d = (float(sig.derivatives(t)[0]) for sig in (ref.position, ref.lateral, ref.height, ref.force))
        err = np.concatenate([[c1_d - E[0] @ (x - origin), c2_d - E[1] @ (x - origin), h_d - (x[2] - table_z)], E @ e_o])
        w = K * err - D * np.concatenate([E @ vel[:3], E @ vel[3:]])
        w[2] -= f_d + gains.kf_p * (f_d - f_n) + gains.kf_i * integral
        tau0 = gains.k_null * (posture - q) - gains.d_null * v
        null = tau0 - J.T @ np.linalg.solve(Lam_inv, J @ np.linalg.solve(M, tau0))
        return J.T @ np.concatenate([E.T @ w[:3], E.T @ w[3:]]) + bias + null

    def field(q, v, tau):
        J, x, _ = kinematics(q, v)
        data.qfrc_applied[:] = tau + J[:3].T @ contact(x, J[:3] @ v)
        mujoco.mj_forward(model, data)
        return v.copy(), data.qacc.copy()

    q, v, integral, out = READY.copy(), np.zeros(n), 0.0, [READY.copy()]
    for k in range(steps):
        t = k * DT
        J, x, _ = kinematics(q, v)
        f_n = contact(x, J[:3] @ v)[2]
        f_d = float(ref.force.derivatives(t)[0])
        # the sample's error is in its own command; off the table the integral only returns to zero from below;
        # with a gate, the two blend linearly over 0 < f_n < gate (docs/spec.md §12.4)
        on = integral + (f_d - f_n) * DT
        off = min(on, max(integral, 0.0))
        opened = (1.0 if f_n > 0 else 0.0) if gate == 0 else min(max(f_n / gate, 0.0), 1.0)
        integral = on if opened == 1.0 else off if opened == 0.0 else off + opened * (on - off)
        tau = control(t, q, v, f_n, integral)
        k1 = field(q, v, tau)
        k2 = field(q + DT / 2 * k1[0], v + DT / 2 * k1[1], tau)
        k3 = field(q + DT / 2 * k2[0], v + DT / 2 * k2[1], tau)
        k4 = field(q + DT * k3[0], v + DT * k3[1], tau)
        q = q + DT / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        v = v + DT / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out.append(q.copy())
    return np.array(out)


@pytest.mark.slow
@pytest.mark.parametrize("gate", [0.0, 4.0])
def test_impedance_control_on_mujocos_dynamics_gives_the_same_closed_loop(ur5, gate):
    """The UR5 under Cartesian impedance with a PI force loop, from 2 cm above a table to a 15 N
    press while sliding 2 cm along x: the project's sampled rollout against the law written again on
    MuJoCo's dynamics, same hold (torque held per period, the spring in every stage); the force
    integral's contact gate a switch, and opening over 4 N."""
    from diffforce.control import operational as op
    from diffforce.control.signals import signal
    model, arm = mujoco_ur5(), ur5[1]
    arm = arm.replace(damping=0 * arm.damping, friction=0 * arm.friction)  # MuJoCo's bias has no friction
    model.dof_damping[:], model.dof_frictionloss[:] = 0.0, 0.0
    data = mujoco.MjData(model)
    R0, x0 = (np.asarray(a) for a in spatial.tool_pose(arm, jnp.asarray(READY)))
    table_z = float(x0[2]) - 0.02
    env = df.environment(2e4, damping=20.0)
    frame = np.eye(3)
    ref = op.SpatialReference(signal(0.0, amplitude=0.02, omega=4.0), signal(0.0), signal(0.02, rise=-0.02, rate=8.0),
                              signal(rise=15.0, rate=8.0), jnp.asarray(x0), jnp.asarray(frame), jnp.asarray(R0),
                              jnp.asarray(READY))
    gains = op.ImpedanceGains(*(jnp.asarray(g, float) for g in ((600.0, 600.0, 300.0), (30.0, 30.0, 30.0), 0.8, 1.0,
                                                                  2.0, 1.0, 0.5, 10.0)), f_gate=jnp.asarray(gate))
    plant = df.Plant(arm, solids.table(table_z), env)
    steps = 600
    scn = df.Scenario(plant=plant, gains=gains, model=df.Model(*plant), reference=ref, q0=jnp.asarray(READY),
                      dq0=jnp.zeros(6), dt=jnp.asarray(DT), steps=steps, control="sampled")
    traj = df.rollout(scn)
    ours = np.stack([np.asarray(traj[f"q{i + 1}"]) for i in range(6)], axis=1)
    theirs = _impedance_on_mujoco(model, data, model.body("wrist_3_link").id, jax.tree.map(np.asarray, gains), ref,
                                  table_z, env, steps, gate)
    f_n = np.asarray(traj["f_n"])
    assert float(f_n.max()) > 10.0  # it came down and pressed
    assert gate == 0 or np.any((f_n > 0) & (f_n < gate))  # samples inside the gate's ramp
    np.testing.assert_allclose(ours, theirs[: len(ours)], rtol=0, atol=1e-12)  # measured 1e-15
