"""Spatial arms from URDF (docs/spec.md §12): closed-form properties (symmetric positive definite M,
Ṁ - 2C skew, energy conserved at RK4's order), the planar arms written as URDF, finite differences,
the loader's errors and contact in 3-D. (Against Pinocchio:
tests/reference/pinocchio/test_spatial_pinocchio.py.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planar_urdf import planar_urdf
from robot_states import ROBOTS, random_states

import diffforce as df
from diffforce.errors import InputError
from diffforce.physics import arms, spatial, urdf
from diffforce.physics.vec import Vec2
from diffforce.simulation.integrators import rk4

# as before its comparisons with Pinocchio moved to tests/reference/pinocchio/: run where Pinocchio is installed
pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def panda():
    return urdf.load(urdf.robot_description(ROBOTS["panda"][0]), end_link="panda_link8", armature=0.1)


@pytest.mark.slow
def test_mass_matrix_is_symmetric_positive_definite_and_mdot_minus_2c_is_skew(panda):
    """C from the Christoffel symbols of M (autodiff of the CRBA): its product with q̇ is RNEA's
    Coriolis and centrifugal term, and Ṁ - 2C is skew."""
    dM = jax.jacfwd(spatial.mass_matrix, argnums=1)
    for theta, v, _, _ in random_states(panda, 5, seed=1):
        q, dq = jnp.asarray(theta), jnp.asarray(v)
        M = np.asarray(spatial.mass_matrix(panda, q))
        np.testing.assert_allclose(M, M.T, atol=1e-15)
        assert np.linalg.eigvalsh(M).min() > 0.05  # the armature alone gives 0.1
        D = np.asarray(dM(panda, q))  # D[i, j, k] = ∂M_ij/∂q_k
        C = 0.5 * np.einsum("ijk,k->ij", D + D.transpose(0, 2, 1) - D.transpose(2, 1, 0), v)
        coriolis = np.asarray(spatial.bias(panda, q, dq) - spatial.gravity(panda, q))
        np.testing.assert_allclose(C @ v, coriolis, rtol=1e-10, atol=1e-12)
        Mdot = np.einsum("ijk,k->ij", D, v)
        S = Mdot - 2 * C
        np.testing.assert_allclose(S, -S.T, atol=1e-12)


@pytest.mark.slow
def test_gravity_is_the_gradient_of_the_potential_energy(panda):
    for theta, *_ in random_states(panda, 3, seed=2):
        q = jnp.asarray(theta)
        np.testing.assert_allclose(spatial.gravity(panda, q), jax.grad(spatial.potential_energy, argnums=1)(panda, q),
                                   rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_energy_is_conserved_to_the_order_of_rk4(panda):
    """100 RK4 steps of the free, frictionless arm at three step sizes (one compiled program, the
    step size traced): the energy error is n·O(h⁵), so it falls with h at slope 5 or more when n is
    fixed (more before the asymptotic range); wrong dynamics would not conserve energy at all and
    fall at slope 1."""
    free = panda.replace(damping=0 * panda.damping, friction=0 * panda.friction)
    n = free.dof

    def field(x):
        return jnp.concatenate([x[n:], spatial.forward_dynamics(free, x[:n], x[n:], jnp.zeros(n))])

    def energy(x):
        return spatial.kinetic_energy(free, x[:n], x[n:]) + spatial.potential_energy(free, x[:n])

    @jax.jit
    def energy_error(h):
        def step(x, _):
            q, dq = rk4(lambda t, q, dq: tuple(jnp.split(field(jnp.concatenate([q, dq])), 2)), 0.0, x[:n], x[n:], h, as_loop=True)
            return jnp.concatenate([q, dq]), None
        x0 = jnp.asarray([0.3, -0.5, 0.2, -1.8, 0.1, 1.2, 0.4, 1.0, -0.5, 0.8, 0.3, -1.2, 0.6, 1.5])
        return jnp.abs(energy(jax.lax.scan(step, x0, length=100)[0]) - energy(x0))

    h = np.array([4e-3, 2e-3, 1e-3])
    errors = np.array([float(energy_error(x)) for x in h])
    slopes = np.diff(np.log(errors)) / np.diff(np.log(h))
    assert np.all(slopes > 4.5) and errors[-1] < 1e-12 * 10.0, (errors, slopes)


# ---------------------------------------------------------------------------------------------
# The planar arms written as URDF

@pytest.mark.slow
def test_the_planar_arms_written_as_urdf_have_the_built_in_arms_dynamics():
    rng = np.random.default_rng(3)
    revolute = urdf.load(planar_urdf("revolute", m1=1.3, m2=0.7, a1=1.1, a2=0.8), gravity=(0.0, -9.81, 0.0))
    planar = arms.revolute_arm((1.3, 0.7), (1.1, 0.8))
    cartesian = urdf.load(planar_urdf("cartesian", m1=1.5, m2=0.5), gravity=(0.0, -9.81, 0.0))
    seed = arms.arm(1.5, 0.5)
    for _ in range(10):
        q, dq = rng.uniform(-2, 2, 2), rng.normal(size=2)
        Q, dQ = Vec2(*map(jnp.asarray, q)), Vec2(*map(jnp.asarray, dq))
        np.testing.assert_allclose(spatial.mass_matrix(revolute, jnp.asarray(q)), np.array(arms.mass_matrix(planar, Q)), atol=1e-12)
        np.testing.assert_allclose(spatial.bias(revolute, jnp.asarray(q), jnp.asarray(dq)),
                                   np.array(arms.coriolis(planar, Q, dQ)) + np.array(arms.gravity(planar, Q)), atol=1e-12)
        np.testing.assert_allclose(spatial.tool_pose(revolute, jnp.asarray(q))[1][:2], np.array(planar.tip(Q)), atol=1e-12)
        swap = [1, 0]  # the chain moves q2 (the y slide) first
        np.testing.assert_allclose(np.asarray(spatial.mass_matrix(cartesian, jnp.asarray(q[swap])))[np.ix_(swap, swap)],
                                   np.array(arms.mass_matrix(seed, Q)), atol=1e-12)
        np.testing.assert_allclose(np.asarray(spatial.gravity(cartesian, jnp.asarray(q[swap])))[swap], np.array(arms.gravity(seed, Q)), atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Derivatives and the loader's errors

def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.slow
def test_derivatives_with_respect_to_a_link_mass_and_the_tool_length_match_central_differences(panda):
    """The Panda's q̈ and tool position against a link mass and the tool length (every parameter is
    traced), at a state away from rest."""
    q, dq, tau = jnp.asarray([0.3, -0.5, 0.2, -1.8, 0.1, 1.2, 0.4]), jnp.linspace(-1.0, 1.0, 7), jnp.linspace(5.0, -5.0, 7)

    def outputs(mass4, tool_z):
        arm = panda.replace(mass=panda.mass.at[4].set(mass4), tool_translation=panda.tool_translation.at[2].set(tool_z))
        return jnp.concatenate([spatial.forward_dynamics(arm, q, dq, tau), spatial.tool_pose(arm, q)[1],
                                spatial.tool_jdot_qdot(arm, q, dq)])
    f = jax.jit(outputs)
    base = (float(panda.mass[4]), float(panda.tool_translation[2]))
    jac = jax.jit(jax.jacfwd(outputs, argnums=(0, 1)))(*base)
    np.testing.assert_allclose(jac[0], _central(lambda m: f(m, base[1]), base[0], 1e-5), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(jac[1], _central(lambda t: f(base[0], t), base[1], 1e-6), rtol=1e-6, atol=1e-9)
    assert np.abs(jac[0]).max() > 1e-3 and np.abs(jac[1][7:10]).max() > 0.5


@pytest.mark.parametrize("text,message", [
    ('<robot name="r"><link name="a"/><link name="b"/><joint name="f" type="floating"><parent link="a"/><child link="b"/></joint></robot>',
     "joint 'f' is of type 'floating'"),
    ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
     '<axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>',
     "link 'b', moved by joint 'j', has no inertial"),
    ('<robot name="r"><link name="a"/><link name="b"/><link name="c"/></robot>', "has 3 root links"),
    ('<robot name="r"><link name="a">', "cannot read the URDF"),
])
def test_unsupported_urdf_content_is_named(text, message):
    with pytest.raises(InputError, match=message):
        urdf.load(text)


def test_a_branching_urdf_needs_its_end_link_and_a_mimic_on_the_arm_is_refused():
    path = urdf.robot_description(ROBOTS["panda"][0])
    with pytest.raises(InputError, match="branches .* name the end link"):
        urdf.load(path)
    with pytest.raises(InputError, match="joint 'panda_finger_joint2' mimics 'panda_finger_joint1'"):
        urdf.load(path, end_link="panda_rightfinger")
    with pytest.raises(InputError, match="does not exist"):
        urdf.load("/nonexistent/robot.urdf")
    arm = urdf.load(path, end_link="panda_link8")
    assert arm.dof == 7 and arm.names[0] == "panda_joint1" and float(arm.effort_limit[0]) == 87.0
    tcp = urdf.load(path, end_link="panda_hand_tcp")  # the hand's mass stays with either end link
    np.testing.assert_allclose(float(jnp.sum(tcp.mass)), float(jnp.sum(arm.mass)), rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# Contact in 3-D

def test_tip_contact_against_closed_forms():
    from diffforce.physics import solids
    env = df.environment(2e4, damping=50.0, friction=0.5, slip_speed=1e-4)
    table = solids.table(0.2)
    x, dx = jnp.array([0.4, 0.1, 0.197]), jnp.array([0.3, -0.4, -0.01])  # 3 mm in, sliding at 0.5 m/s, sinking
    c = solids.tip_contact(table, env, x, dx)
    f_n = 2e4 * 0.003 + 50.0 * 0.01
    np.testing.assert_allclose(c.normal_force, f_n, rtol=1e-12)
    np.testing.assert_allclose(c.force, [-0.5 * f_n * 0.6, 0.5 * f_n * 0.8, f_n], rtol=1e-6)  # friction against the slip
    assert float(solids.tip_contact(table, env, x + jnp.array([0, 0, 0.01]), dx).normal_force) == 0.0  # above: none
    pulling = solids.tip_contact(table, env, x, jnp.array([0.0, 0.0, 2.0]))  # leaving fast: damping may not pull
    assert float(pulling.normal_force) == 0.0
    ball = solids.Sphere(jnp.zeros(3), jnp.asarray(0.5))
    c = solids.tip_contact(ball, df.environment(1000.0), jnp.array([0.0, 0.3, 0.4 - 0.01]), jnp.zeros(3), tip_radius=0.02)
    np.testing.assert_allclose(c.depth, 0.5 - np.hypot(0.3, 0.39) + 0.02, rtol=1e-12)
    np.testing.assert_allclose(c.force / c.normal_force, np.array([0.0, 0.3, 0.39]) / np.hypot(0.3, 0.39), rtol=1e-12)
    rod = solids.Cylinder(jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]), jnp.asarray(0.1))
    np.testing.assert_allclose(solids.tip_contact(rod, df.environment(1000.0), jnp.array([0.095, 0.0, 3.0]), jnp.zeros(3)).force,
                               [5.0, 0.0, 0.0], rtol=1e-10)


@pytest.mark.slow
def test_the_joints_feel_the_tip_force_as_the_gradient_of_the_springs_energy(panda):
    """Jᵀ f at the joints equals -∂/∂q of ½ k_e d(q)², d the tool tip's depth in the table."""
    from diffforce.physics import solids
    env, table = df.environment(2e4), solids.table(0.3)
    tip = lambda q: spatial.tool_pose(panda, q)[1]
    for theta, *_ in random_states(panda, 4, seed=5):
        q = jnp.asarray(theta)
        table = solids.table(float(tip(q)[2]) + 0.004)  # the tip 4 mm into the table
        f = solids.tip_contact(table, env, tip(q), jnp.zeros(3)).force
        tau = spatial.tool_jacobian(panda, q)[:3].T @ f
        energy = lambda q: 0.5 * 2e4 * table.depth(tip(q)) ** 2
        np.testing.assert_allclose(tau, -jax.grad(energy)(q), rtol=1e-10, atol=1e-12)
