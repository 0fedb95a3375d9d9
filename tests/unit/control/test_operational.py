"""Spatial arms in rollouts and the controllers deployed on them (docs/spec.md §12.4-12.5), against
closed forms and the planar arms built in: the seed's Cartesian arm and the revolute arm written
as URDFs give the built-in trajectories; impedance control's equilibrium; the operational-space
hybrid law's task accelerations; the start checks. (Their linearisations:
tests/unit/analysis/test_spatial_stability.py.)"""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planar_urdf import as_spatial, planar_urdf

import diffforce as df
from diffforce.control import laws
from diffforce.control import operational as op
from diffforce.control.signals import signal
from diffforce.errors import InputError
from diffforce.physics import spatial, urdf
from diffforce.simulation import robots, spatial_system

pytest.importorskip("cmeel")  # example-robot-data's runtime: where it is missing, the robots are


@pytest.mark.slow
@pytest.mark.parametrize("kind, name, order", [("cartesian", "stiffness_slanted", [1, 0]),
                                               ("revolute", "revolute_stiffness_slanted", [0, 1])])
def test_planar_arms_written_as_urdf_give_the_built_in_trajectories(kind, name, order):
    planar = df.scenario(name, duration=2.0)
    arm = urdf.load(planar_urdf(kind), gravity=(0.0, -9.81, 0.0))
    ours = df.simulate(as_spatial(planar, arm, order))
    built_in = df.simulate(planar)
    for i, j in enumerate(order):  # the URDF's joint i is the built-in arm's joint j
        np.testing.assert_allclose(ours[f"q{i + 1}"], built_in[f"q{j + 1}"], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ours[f"tau{i + 1}"], built_in[f"tau{j + 1}"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours["f_n"], built_in["f_n"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(ours["v"], built_in["v"], rtol=0, atol=1e-12)


def test_orientation_error_is_the_rotation_vector_to_third_order():
    rng = np.random.default_rng(3)
    for angle in (1e-3, 1e-2, 0.1, 1.0):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R_err = np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K  # Rodrigues
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0] * np.sign(np.linalg.det(np.linalg.qr(rng.normal(size=(3, 3)))[0]))
        R = R if np.linalg.det(R) > 0 else -R
        e = np.asarray(op.orientation_error(jnp.asarray(R_err @ R), jnp.asarray(R)))
        np.testing.assert_allclose(e, 2 * math.sin(angle / 2) * axis, rtol=1e-12, atol=1e-15)  # exact form
        assert np.linalg.norm(e - angle * axis) <= angle**3 / 24 * (1 + 1e-6)  # the rotation vector, to third order


@pytest.fixture(scope="module")
def press():
    return df.scenario("panda_press_table")


def _assert_identity_in_and_out_of_contact(residual, scn, ready, rng, states):
    """residual(scn, q, dq, state, t) -> (r, a) vanishes (r ≤ 1e-9 |a|) at random states near the ready
    pose, every other one with the surface moved 3 mm past the tip: in contact."""
    surface = scn.plant.surface
    for k in range(states):
        q = jnp.asarray(ready) + rng.uniform(-0.05, 0.05, len(ready))
        dq = jnp.asarray(rng.uniform(-0.3, 0.3, len(ready)))
        depth = float(surface.depth(spatial.tool_pose(scn.plant.arm, q)[1]))
        here = df.vary(scn, {"offset": float(surface.offset) + (0.003 - depth if k % 2 else 0.0)}, model="follows")
        assert (float(spatial_system.measure(here, q, dq).normal_force) > 0) == bool(k % 2)
        r, a = residual(here, q, dq, jnp.asarray(rng.normal()), jnp.asarray(0.1 * k))
        assert float(jnp.max(jnp.abs(r))) <= 1e-9 * float(jnp.max(jnp.abs(a))), (k, np.asarray(r))


@pytest.mark.slow
def test_hybrid_law_gives_the_commanded_task_acceleration(press):
    """J q̈ + J̇ q̇ = a*, with an exact model, at random states in and out of contact, Panda and UR5:
    the identity from which the error laws of Table 9.3.1 follow in every direction."""
    rng = np.random.default_rng(0)
    gains = op.OperationalHybridGains(*(jnp.asarray(v) for v in (400.0, 40.0, 300.0, 30.0, 200.0, 50.0, 20.0, 5.0, 2.0)))
    for base, ready in ((press, robots.PANDA_READY), (df.scenario("ur5_push_wall"), robots.UR5_READY)):
        scn = base.replace(gains=gains, reference=base.reference._replace(
            position=signal(0.01, amplitude=0.02, omega=3.0), lateral=signal(-0.01), force=signal(4.0, rise=2.0, rate=3.0)))

        @jax.jit
        def residual(scn, q, dq, state, t):
            contact = spatial_system.measure(scn, q, dq)
            tau, _ = laws.torque(scn.gains, scn.model, scn.reference, t, q, dq, contact, state)
            arm = scn.plant.arm
            J = spatial.tool_jacobian(arm, q)
            ddq = spatial.forward_dynamics(arm, q, dq, tau + J[:3].T @ contact.force)
            s = op.tool_state(scn.model, scn.reference, q, dq)
            (c1, dc1, ddc1), (c2, dc2, ddc2), (f_d, df_d, ddf_d) = (scn.reference.position.derivatives(t),
                                                                     scn.reference.lateral.derivatives(t),
                                                                     scn.reference.force.derivatives(t))
            E = scn.reference.frame
            g, k_e = scn.gains, scn.model.contact.k_e
            a1 = ddc1 + g.kTv * (dc1 - s.dc[0]) + g.kTp * (c1 - s.c[0])
            a2 = ddc2 + g.kTv * (dc2 - s.dc[1]) + g.kTp * (c2 - s.c[1])
            dd_depth = (ddf_d + g.kNv * (df_d + k_e * s.dh) + g.kNp * (f_d - contact.normal_force) + g.kNi * state) / k_e
            alpha = g.kRp * op.orientation_error(scn.reference.rotation, s.R) - g.kRv * s.omega
            a_star = jnp.concatenate([E.T @ jnp.stack([a1, a2, -dd_depth]), alpha])
            return J @ ddq + spatial.tool_jdot_qdot(arm, q, dq) - a_star, a_star

        _assert_identity_in_and_out_of_contact(residual, scn, ready, rng, 6)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_impedance_at_equilibrium_presses_with_f_equal_k_times_the_set_point_depth(robot):
    """No force loop, the set point 2 cm inside the table: at rest f_n = k_n (h - h_d) = k_e (-h), so
    f_n = k_n k_e (-h_d)/(k_n + k_e) (closed form), whatever the arm."""
    if robot == "panda":
        scn = df.scenario("panda_press_table", duration=6.0)
    else:
        wall = df.scenario("ur5_push_wall", duration=6.0)
        scn = wall.replace(gains=robots.as_arrays(robots.PANDA_IMPEDANCE))
    k_n, h_d = 600.0, -0.02
    gains = scn.gains._replace(k_t=jnp.array([800.0, 800.0, k_n]), kf_p=jnp.asarray(0.0), kf_i=jnp.asarray(0.0))
    # constant references, built as the press's are (a rise of 0): the Panda's rollout is the one the
    # acceptance test compiles
    scn = scn.replace(gains=gains, reference=scn.reference._replace(height=signal(h_d, rise=0.0, rate=6.0),
                                                                    force=signal(0.0, rise=0.0, rate=6.0)))
    traj = df.simulate(scn)
    k_e = float(scn.plant.contact.k_e)
    f_n, h = float(traj["f_n"][-1]), float(traj["h"][-1])
    # its slowest mode decays at about 2.5/s (a sagittal sway of the Panda in contact): 6 s to 1e-6
    np.testing.assert_allclose(f_n, k_n * k_e * -h_d / (k_n + k_e), rtol=2e-6)
    np.testing.assert_allclose(f_n, k_n * (h - h_d), rtol=2e-6)
    assert abs(float(traj["c1"][-1])) < 1e-6 and abs(float(traj["c2"][-1])) < 1e-6  # no tangent error at rest


@pytest.mark.slow
def test_robot_scenarios_meet_their_acceptance_numbers():
    """docs/spec.md §12.5: the press settles to 10 N, both wipes hold 5 N over their last second, the
    admittance pushes the wall with 20 N (±3 %), with the controllers' models exact."""
    press = df.simulate(df.scenario("panda_press_table", duration=6.0))  # the impedance test's compile
    assert abs(float(press["f_n"][3000]) - 10.0) <= 0.3  # at 3 s
    shaped = df.simulate(df.scenario("panda_press_shaped"))
    assert abs(float(shaped["f_n"][-1]) - 10.0) <= 0.3  # at 3 s
    wipe = df.simulate(df.scenario("panda_wipe_table"))
    last = np.asarray(wipe["t"]) >= 7.0
    assert abs(float(np.mean(np.asarray(wipe["f_n"])[last])) - 5.0) <= 0.15
    assert float(np.max(np.asarray(wipe["e_t"])[last])) < 0.005  # on the circle within 5 mm
    wipe = df.simulate(df.scenario("panda_wipe_impedance"))
    assert abs(float(np.mean(np.asarray(wipe["f_n"])[last])) - 5.0) <= 0.15
    push = df.simulate(df.scenario("ur5_push_wall"))
    assert abs(float(push["f_n"][-1]) - 20.0) <= 0.6


@pytest.mark.slow
def test_the_stiff_table_and_the_friction_table_variants():
    """docs/spec.md §12.5: the press on a 5·10⁵ N/m table settles to 10 N, its tip f_n/k_e into the
    table; the wipe on a μ = 0.3 table holds 5 N with the tangential force Coulomb's μ f_n while the
    tip slides (a tip at 2π·0.25·0.1 m/s, far above the 1 mm/s slip speed: tanh(v/v_s) = 1)."""
    press = df.scenario("panda_press_stiff")
    assert float(press.plant.contact.k_e) == 5e5
    traj = df.simulate(press)
    assert abs(float(traj["f_n"][-1]) - 10.0) <= 0.3
    np.testing.assert_allclose(float(traj["depth"][-1]), float(traj["f_n"][-1]) / 5e5, rtol=1e-9)
    wipe = df.simulate(df.scenario("panda_wipe_friction"))
    t, f_n, f_t = (np.asarray(wipe[k]) for k in ("t", "f_n", "f_t"))
    last = t >= 7.0
    assert abs(float(np.mean(f_n[last])) - 5.0) <= 0.15
    np.testing.assert_allclose(f_t[last], 0.3 * f_n[last], rtol=1e-2)


@pytest.mark.slow
def test_spatial_starts_are_checked(press):
    arm = press.plant.arm
    below = press.replace(q0=robots.pose_for(arm, robots.PANDA_READY, press.reference, press.plant.surface, -0.03))
    with pytest.raises(InputError, match="inside the plant surface"):
        df.check(below)
    beyond = press.replace(q0=press.q0.at[3].set(0.1))  # joint 4's upper limit is -0.0698 rad
    with pytest.raises(InputError, match="beyond the limits.*panda_joint4"):
        df.check(beyond)
    wall = df.scenario("ur5_push_wall")
    wrist = wall.replace(q0=wall.q0.at[4].set(0.0))  # wrist 2 at zero: wrists 1 and 3 align
    with pytest.raises(InputError, match="singular configuration"):
        df.check(wrist)
    with pytest.raises(InputError, match="kp_q3"):
        df.check(df.with_params(df.scenario("panda_hold"), kp_q3=-1.0))
    with pytest.raises(InputError, match="planar law"):
        df.check(press.replace(gains=df.StiffnessGains(jnp.asarray(1.0), jnp.asarray(1.0))))
    with pytest.raises(InputError, match="dt=.*too large"):
        df.check(df.with_params(press, k_e=1e9))


@pytest.mark.slow
def test_gradients_through_a_spatial_rollout_match_central_differences():
    """The spatial time step (tool contact, 6-D stiffness law, CRBA/RNEA forward dynamics) is
    differentiable in the gains, the surface's offset, k_e, a link mass and the payload: on the
    seed's Cartesian arm written as URDF (the code path of any n; a 7-joint arm compiles the same
    test for minutes), reverse and forward mode against central differences. The start is 1 cm off
    the plane: on it, the loss has a kink in the offset (the start's contact switches)."""
    from diffforce.analysis import losses
    planar = df.scenario("stiffness_slanted", duration=1.0)
    scn = as_spatial(planar, urdf.load(planar_urdf("cartesian"), gravity=(0.0, -9.81, 0.0)), [1, 0])
    scn = df.with_params(scn, offset=float(df.get_param(scn, "offset")) - 0.01, payload=0.2)
    names = ["kp_n", "kv_t1", "offset", "k_e", "mass_2", "payload"]
    x0 = np.array([float(df.get_param(scn, n)) for n in names])
    reducer = losses.time_average([losses.tracking("force", 1.0), losses.tracking("position", 1.0)], scn.duration)

    def loss(x):
        return df.rollout(df.vary(scn, dict(zip(names, x)), model="follows"), reducer)
    value_and_grad = jax.jit(jax.value_and_grad(loss))
    _, reverse = value_and_grad(jnp.asarray(x0))
    forward = jax.jit(jax.jacfwd(loss))(jnp.asarray(x0))
    f = jax.jit(loss)
    for i, name in enumerate(names):
        # the offset moves the instant of contact, where the loss's second derivative jumps: central
        # differences err by O(h) there, so a smaller step (converged to 1e-8 at 1e-6)
        h = (1e-6 if name == "offset" else 1e-5) * max(abs(x0[i]), 1e-2)
        e = np.zeros_like(x0)
        e[i] = h
        fd = (float(f(jnp.asarray(x0 + e))) - float(f(jnp.asarray(x0 - e)))) / (2 * h)
        np.testing.assert_allclose(reverse[i], fd, rtol=1e-5, atol=1e-9, err_msg=name)
        np.testing.assert_allclose(forward[i], reverse[i], rtol=1e-10, atol=1e-14, err_msg=name)
    # the payload sits on the last link (joint 2's, the x slide): it weighs as that link's mass
    np.testing.assert_allclose(reverse[names.index("payload")], reverse[names.index("mass_2")], rtol=1e-10)


def _shaped(scn, zeta=0.7):
    """The scenario's impedance with inertia shaping: distinct stiffness and inertia per axis."""
    g = scn.gains
    gains = op.ShapedImpedanceGains(jnp.array([800.0, 500.0, 300.0]), jnp.array([40.0, 30.0, 20.0]), jnp.asarray(zeta),
                                    jnp.asarray(zeta), g.k_null, g.d_null, jnp.asarray(0.5), jnp.asarray(10.0),
                                    jnp.array([6.0, 4.0, 5.0]), jnp.array([0.3, 0.2, 0.25]))
    return scn.replace(gains=gains)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_shaped_impedance_gives_each_task_axis_the_shaped_inertia(robot):
    """J q̈ + J̇ q̇ = Eᵀ Λ_d⁻¹ (K ξ - D ẋ - n f_ff + E F) with D = 2 ζ √(K Λ_d), the measured contact
    force F fed back, an exact model: at random states in and out of contact (the law's identity,
    written here from its definition)."""
    base = df.scenario("panda_press_table") if robot == "panda" else df.scenario("ur5_push_wall").replace(
        gains=robots.as_arrays(robots.PANDA_IMPEDANCE))
    scn = _shaped(base)
    ready = robots.PANDA_READY if robot == "panda" else robots.UR5_READY
    rng = np.random.default_rng(1)

    @jax.jit
    def residual(scn, q, dq, state, t):
        contact = spatial_system.measure(scn, q, dq)
        tau, _ = laws.torque(scn.gains, scn.model, scn.reference, t, q, dq, contact, state)
        arm, g, ref = scn.plant.arm, scn.gains, scn.reference
        J = spatial.tool_jacobian(arm, q)
        ddq = spatial.forward_dynamics(arm, q, dq, tau + J[:3].T @ contact.force)
        s = op.tool_state(scn.model, ref, q, dq)
        E = ref.frame
        K, m = jnp.concatenate([g.k_t, g.k_r]), jnp.concatenate([g.m_t, g.m_r])
        D = 2 * jnp.concatenate([jnp.full(3, g.zeta_t), jnp.full(3, g.zeta_r)]) * jnp.sqrt(K * m)
        f_d = ref.force(t)
        xi = jnp.concatenate([jnp.stack([ref.position(t) - s.c[0], ref.lateral(t) - s.c[1], ref.height(t) - s.h]),
                              E @ op.orientation_error(ref.rotation, s.R)])
        rate = jnp.concatenate([jnp.stack([s.dc[0], s.dc[1], s.dh]), E @ s.omega])
        push = jnp.zeros(6).at[2].set(f_d + g.kf_p * (f_d - contact.normal_force) + g.kf_i * state)
        a_task = (K * xi - D * rate - push + jnp.concatenate([E @ contact.force, jnp.zeros(3)])) / m
        a_star = jnp.concatenate([E.T @ a_task[:3], E.T @ a_task[3:]])
        return J @ ddq + spatial.tool_jdot_qdot(arm, q, dq) - a_star, a_star

    _assert_identity_in_and_out_of_contact(residual, scn, ready, rng, 4)


@pytest.mark.slow
def test_shaped_impedance_steps_like_the_damped_oscillator_on_every_axis_and_the_plain_law_does_not():
    """Free space, a step of the set point on all three axes from rest, continuous control, exact
    model: each error follows e0 e^(-ζωt) (cos ω_d t + ζω/ω_d sin ω_d t), ω = √(K/m_d) (closed form).
    The same gains without shaping miss it (the arm's own Λ(q) couples the axes)."""
    press = df.scenario("panda_press_table", duration=1.0, control="continuous")
    free = df.vary(press, {"offset": float(press.plant.surface.offset) - 0.5}, model="follows")  # the table 0.5 m lower
    h0 = float(op.tool_state(free.model, free.reference, free.q0, free.dq0).h)
    step = np.array([0.02, -0.01, 0.015])
    ref = free.reference._replace(position=signal(step[0]), lateral=signal(step[1]), height=signal(h0 + step[2]),
                                  force=signal(0.0))
    shaped = _shaped(free.replace(reference=ref), zeta=0.7)
    traj = df.simulate(shaped)
    t = np.asarray(traj["t"])
    g = shaped.gains
    zeta = 0.7
    for axis, (key, offset) in enumerate((("c1", 0.0), ("c2", 0.0), ("h", h0))):
        w = math.sqrt(float(g.k_t[axis]) / float(g.m_t[axis]))
        wd = w * math.sqrt(1 - zeta**2)
        e = step[axis] * np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
        np.testing.assert_allclose(offset + step[axis] - np.asarray(traj[key]), e, rtol=0, atol=1e-8 * abs(step[axis]))
    plain = shaped.replace(gains=op.ImpedanceGains(*g[:8]))
    traj = df.simulate(plain)
    w = math.sqrt(float(g.k_t[0]) / float(g.m_t[0]))
    wd = w * math.sqrt(1 - zeta**2)
    e = step[0] * np.exp(-zeta * w * t) * (np.cos(wd * t) + zeta * w / wd * np.sin(wd * t))
    assert np.max(np.abs(step[0] - np.asarray(traj["c1"]) - e)) > 0.05 * step[0]
