"""Arms from their Lagrangian (docs/spec.md §10) against the closed forms of the revolute two-link
arm and of the Cartesian arm, and the structure any Lagrangian arm must have."""
import jax
import jax.numpy as jnp
import numpy as np
import oracle as ref
import pytest

import diffforce as df
from diffforce.errors import InputError
from diffforce.physics import arms
from diffforce.physics.vec import Vec2
from diffforce.simulation.integrators import INTEGRATOR_STEPS

RNG = np.random.default_rng(7)


def as_array(rows):
    return np.array([[float(x) for x in row] for row in rows])


def random_revolute():
    m1, m2, a1, a2 = RNG.uniform(0.5, 2.0, 4)
    return (m1, m2, a1, a2), arms.revolute_arm((m1, m2), (a1, a2))


@pytest.mark.parametrize("trial", range(5))
def test_revolute_terms_equal_the_closed_forms(trial):
    (m1, m2, a1, a2), arm = random_revolute()
    q, dq = RNG.uniform(-np.pi, np.pi, 2), RNG.uniform(-3.0, 3.0, 2)
    qv, dqv = Vec2(*map(jnp.asarray, q)), Vec2(*map(jnp.asarray, dq))
    np.testing.assert_allclose(as_array(arms.mass_matrix(arm, qv)), ref.revolute_M(q, m1, m2, a1, a2), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.array(arms.coriolis(arm, qv, dqv)), ref.revolute_Vm_qdot(q, dq, m2, a1, a2), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.array(arms.gravity(arm, qv)), ref.revolute_G(q, m1, m2, a1, a2), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.array(arm.tip(qv)), ref.revolute_tip(q, a1, a2), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(as_array(arms.tip_jacobian(arm, qv)), ref.revolute_Jp(q, a1, a2), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(float(arms.manipulability(arm, qv)), abs(np.sin(q[1])), rtol=1e-12, atol=1e-12)


def test_cartesian_terms_equal_the_seeds_closed_forms():
    arm = arms.arm(1.7, 0.6)
    q, dq = Vec2(jnp.asarray(0.3), jnp.asarray(-1.2)), Vec2(jnp.asarray(2.0), jnp.asarray(0.5))
    np.testing.assert_array_equal(as_array(arms.mass_matrix(arm, q)), [[1.7, 0.0], [0.0, 1.7 + 0.6]])
    np.testing.assert_array_equal(np.array(arms.gravity(arm, q)), [0.0, (1.7 + 0.6) * 9.81])
    np.testing.assert_array_equal(np.array(arms.coriolis(arm, q, dq)), [0.0, 0.0])
    assert float(arms.manipulability(arm, q)) == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("links", [2, 3])
def test_mass_matrix_is_symmetric_positive_definite_and_mdot_minus_2c_is_skew(links):
    arm = arms.revolute_arm(tuple(RNG.uniform(0.5, 2.0, links)), tuple(RNG.uniform(0.5, 1.5, links)))
    for _ in range(5):
        q = tuple(jnp.asarray(x) for x in RNG.uniform(-np.pi, np.pi, links))
        dq = tuple(jnp.asarray(x) for x in RNG.uniform(-2.0, 2.0, links))
        M = as_array(arms.mass_matrix(arm, q))
        # the point-mass form the rollouts use equals the Lagrangian's Hessian and Euler-Lagrange terms
        np.testing.assert_allclose(M, as_array(arms.lagrangian_mass_matrix(arm, q)), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(arms.coriolis(arm, q, dq)), np.array(arms.lagrangian_coriolis(arm, q, dq)),
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(M, M.T, atol=1e-14)
        assert np.linalg.eigvalsh(M).min() > 0
        Mdot = as_array(jax.jvp(lambda q_: arms.mass_matrix(arm, q_), (q,), (dq,))[1])
        C = as_array(arms.coriolis_matrix(arm, q, dq))
        N = Mdot - 2 * C
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-12)
        np.testing.assert_allclose(C @ np.array(dq), np.array(arms.coriolis(arm, q, dq)), atol=1e-12)


def energy_drift(arm, q0, dt, duration=2.0):
    """Largest |E(t) - E(0)| of the unforced, frictionless arm under the rollouts' RK4 step."""
    def field(t, q, dq):  # q, dq: (n,) arrays
        rhs = -arms.coriolis(arm, q, dq) - arms.gravity(arm, q)
        return dq, jnp.linalg.solve(arms.mass_matrix(arm, q), rhs)

    def step(carry, _):
        q, dq = INTEGRATOR_STEPS["rk4"](field, 0.0, *carry, dt)
        return (q, dq), arms.energy(arm, q, dq)

    q0, dq0 = jnp.asarray(q0), jnp.zeros(len(q0))
    _, energies = jax.lax.scan(step, (q0, dq0), length=round(duration / dt))
    return float(jnp.max(jnp.abs(energies - arms.energy(arm, q0, dq0))))


@pytest.mark.slow
@pytest.mark.parametrize("links", [2, 3])
def test_energy_is_conserved_to_the_order_of_rk4(links):
    arm = arms.revolute_arm((1.0,) * links, (1.0,) * links)
    q0 = (0.3, 1.1, -0.7)[:links]  # swings through large angles
    drifts = [energy_drift(arm, q0, dt) for dt in (0.01, 0.005, 0.0025)]
    orders = np.log2(np.array(drifts[:-1]) / np.array(drifts[1:]))
    assert drifts[-1] < 2e-5  # J, for an arm whose energy swings by ~30 J
    assert np.all(orders > 3.5), (drifts, orders)


def test_inverse_kinematics_puts_the_tip_where_asked():
    arm = arms.revolute_arm((1.0, 1.0), (0.8, 1.1))
    for point in ([1.2, 0.3], [0.5, -1.1], [-0.3, 1.4]):
        for elbow in (1, -1):
            q = arms.inverse_kinematics(arm, jnp.array(point), elbow)
            np.testing.assert_allclose(np.array(arm.tip(Vec2.of(q))), point, atol=1e-12)
            assert np.sign(float(q[1])) == elbow


def test_a_start_near_a_singular_configuration_is_refused():
    scn = df.scenario("revolute_hybrid_wall")
    stretched = scn.replace(q0=jnp.array([0.0, 0.01]))
    with pytest.raises(InputError, match="from a singular configuration of the plant arm"):
        df.check(stretched)
    with pytest.raises(InputError, match="from a singular configuration"):
        df.check(df.scenario("revolute_stiffness_slanted").replace(q0=jnp.array([0.5, np.pi - 0.02])))


@pytest.mark.slow
def test_a_rollout_that_reaches_a_singular_configuration_is_flagged():
    scn = df.scenario("revolute_hybrid_wall", duration=3.0)
    far = scn.replace(reference=scn.reference._replace(position=df.signal(offset=0.3, amplitude=2.0, omega=1.0)))
    with pytest.warns(RuntimeWarning, match="comes within manipulability") as caught:
        traj = df.simulate(far)  # asked to slide up the wall beyond the arm's reach
    assert float(np.nanmin(traj["manipulability"])) < 0.05
    assert any("diverges" in str(w.message) for w in caught)  # the hybrid law's J⁻¹ blows up past it
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert float(np.min(df.simulate(scn)["manipulability"])) > 0.5


def test_models_of_another_kind_or_length_are_refused():
    scn = df.scenario("revolute_hybrid_wall")
    with pytest.raises(InputError, match="model arm is a CartesianArm, the plant's a RevoluteArm"):
        df.check(scn.replace(model=scn.model._replace(arm=arms.arm())))
    three = arms.revolute_arm((1.0,) * 3, (1.0,) * 3)
    with pytest.raises(InputError, match="has 3 links: rollouts and controllers need two"):
        df.check(scn.replace(plant=scn.plant._replace(arm=three), model=scn.model._replace(arm=three)))


def test_link_parameters_by_name():
    scn = df.scenario("revolute_hybrid_slanted")
    names = df.parameter_names(scn)
    assert {"m1", "m2", "a1", "a2", "a1_model", "m2_model"} <= set(names)
    changed = df.with_params(scn, a2=0.9, m1_model=1.2)
    assert float(df.get_param(changed, "a2")) == 0.9 and float(df.get_param(changed, "a2_model")) == 0.9
    assert float(df.get_param(changed, "m1")) == 1.0 and float(df.get_param(changed, "m1_model")) == 1.2
    with pytest.raises(InputError, match="a1=-1.0 is invalid: must be > 0 m"):
        df.check(df.with_params(scn, a1=-1.0))


def revolute_loss(duration=0.5):
    base = df.with_params(df.scenario("revolute_hybrid_wall", duration=duration), m2=1.2, m2_model=1.0, k_e=1500.0,
                          k_e_model=1000.0)
    terms = [df.losses.tracking("position", 0.01), df.losses.tracking("force", 0.1)]
    return jax.jit(lambda **p: df.rollout(df.with_params(base, **p), df.losses.time_average(terms, duration)))


@pytest.mark.slow
def test_gradients_through_the_revolute_arm_match_finite_differences():
    """Gains, plant and model masses, plant and model link lengths: one reverse-mode gradient."""
    loss = revolute_loss()
    at = {"kTp": 12.0, "kNv": 9.0, "m1": 1.1, "m2_model": 0.9, "a2": 1.02, "a1_model": 0.98}
    grad = jax.grad(lambda p: loss(**p))(at)
    for name, value in at.items():
        h = 1e-5 * value
        fd = (float(loss(**{**at, name: value + h})) - float(loss(**{**at, name: value - h}))) / (2 * h)
        assert abs(float(grad[name])) > 1e-8, f"the loss depends on {name}"
        np.testing.assert_allclose(float(grad[name]), fd, rtol=2e-5, err_msg=name)


@pytest.mark.slow
def test_revolute_scenarios_tune_sweep_and_settle_like_the_cartesian_ones(tmp_path):
    config = {"task": "revolute", "scenario": "revolute_hybrid_wall", "duration": 0.5, "batch": {"m2": [0.8, 1.2]},
              "loss": {"terms": [{"kind": "ise", "channel": "position", "scale": 0.01},
                                 {"kind": "ise", "channel": "force", "scale": 0.1}]},
              "tune": {"gains": ["kTp", "kNp"], "steps": 8}}
    result = df.tune(config, tmp_path / "tune", progress=False, stability=False)
    assert result.final.loss < 0.5 * result.initial.loss

    # a B-spline added to v_d: a coefficient of 1.5 asks the arm to slide up the wall beyond its reach
    sweep = {"scenario": "revolute_hybrid_wall", "duration": 3.0, "knots": {"position": {"n": 4, "step": 1.0}},
             "axes": {"v_d_knot_2": [0.0, 1.5]}}
    summary = df.sweep(sweep, tmp_path / "sweep", progress=False).summary
    from diffforce import _io
    rows = _io.read_csv(tmp_path / "sweep" / "sweep.csv")  # the second row is marked, its metrics NaN
    np.testing.assert_array_equal(rows["singular"], [0, 1])
    assert np.isfinite(rows["force_ise"][0]) and np.isnan(rows["force_ise"][1]) and summary["complete"]

    scn = df.scenario("revolute_stiffness_slanted", duration=3.0)
    curve = df.settling_curve(scn, "force", np.array([800.0, 1200.0]))
    t_s = lambda ke: float(df.metrics.response_metrics(df.vary(scn, {"k_e": ke}), "force")["settling_time"])
    for ke, d in zip(curve.k_e, curve.dts_dke):
        fd = (t_s(ke * (1 + 1e-5)) - t_s(ke * (1 - 1e-5))) / (2e-5 * ke)
        np.testing.assert_allclose(d, fd, rtol=1e-3)


@pytest.mark.slow
def test_the_command_line_says_when_a_trajectory_reaches_a_singular_configuration(tmp_path, capsys):
    from diffforce import cli
    args = ["simulate", "revolute_hybrid_wall", "--set", "a1=0.3", "--duration", "1", "--out", str(tmp_path / "t.csv")]
    assert cli.main(args) == 0  # the trajectory is written, with its manipulability column
    err = capsys.readouterr().err.splitlines()
    assert any(line.startswith("diffforce simulate: warning: revolute_hybrid_wall: the arm comes within manipulability")
               for line in err), err
    assert "manipulability" in (tmp_path / "t.csv").read_text().splitlines()[0]
