"""The surface by output error: a press simulated by the project's rollout (the Panda on a table of
known stiffness, damping and height, the force logged with noise); the fit, started from the
equation-error fit, must recover k_e, b_e and the offset within their standard errors; a wipe
across a table with friction (the wrist force logged) must give its μ."""
import numpy as np
import pytest

import diffforce as df
from diffforce.identification import surface
from diffforce.simulation import robots

pytestmark = [pytest.mark.skipif(not robots.available(), reason="needs example-robot-data"), pytest.mark.slow]

K_E, B_E, NOISE = 1.5e4, 30.0, 0.05


@pytest.fixture(scope="module")
def press():
    df.configure()
    scn = df.scenario("panda_press_table", duration=0.4)
    table = float(scn.plant.surface.offset)  # 5 cm below the tip at the start, where the controller thinks it is
    offset = table + 0.0505  # moved up: the tip in it from the start, the force loop's rise
    scn = df.with_params(scn, k_e=K_E, b_e=B_E, offset=offset, offset_model=table)
    traj = {k: np.asarray(v)[100:] for k, v in df.simulate(scn).items()}  # after the first touch's bounce
    n = scn.plant.arm.dof
    q, dq, tau = (np.stack([traj[f"{k}{i + 1}"] for i in range(n)], 1) for k in ("q", "dq", "tau"))
    f_n = traj["f_n"] + np.random.default_rng(0).normal(0, NOISE, len(q))
    return scn, offset, traj["t"], q, dq, tau, f_n


def test_output_error_recovers_the_spring_and_the_offset(press):
    scn, offset, t, q, dq, tau, f_n = press
    arm = scn.plant.arm
    assert f_n.min() > 5.0  # in contact throughout
    start = surface.fit(arm, q, dq, f_n, threshold=1.0)
    fit = surface.output_error(arm, t, q, dq, tau, f_n, dict(start, threshold=1.0), window=50)
    se = fit["standard_errors"]
    for key, true in (("k_e", K_E), ("b_e", B_E), ("offset", offset)):
        assert abs(fit[key] - true) < 4 * se[key], (key, fit[key], true, se[key])
    assert fit["rms_force"] < 1.5 * NOISE and se["k_e"] < 0.05 * K_E


MU = 0.3


@pytest.fixture(scope="module")
def wipe():
    """The Panda wiping the table (sliding under force control) with μ = 0.3, the wrist force
    (fx, fy, fz: the force on the tool) logged with noise."""
    import jax

    from diffforce.simulation import spatial_system
    df.configure()
    scn = df.with_params(df.scenario("panda_wipe_table", duration=0.6), mu=MU, k_e=K_E, b_e=B_E)
    traj = {k: np.asarray(v)[200:] for k, v in df.simulate(scn).items()}  # after the touch
    n = scn.plant.arm.dof
    q, dq, tau = (np.stack([traj[f"{k}{i + 1}"] for i in range(n)], 1) for k in ("q", "dq", "tau"))
    force = np.asarray(jax.vmap(lambda a, b: spatial_system.measure(scn, a, b).force)(q, dq))
    force = force + np.random.default_rng(1).normal(0, NOISE, force.shape)
    return scn, traj["t"], q, dq, tau, force


def test_output_error_recovers_the_surface_friction(wipe):
    scn, t, q, dq, tau, force = wipe
    arm = scn.plant.arm
    f_n = force[:, 2]
    assert f_n.min() > 1.0  # in contact throughout
    start = surface.fit(arm, q, dq, f_n, threshold=1.0)
    fit = surface.output_error(arm, t, q, dq, tau, f_n, dict(start, threshold=1.0), window=50, force=force, mu=True)
    se = fit["standard_errors"]
    for key, true in (("mu", MU), ("k_e", K_E), ("offset", float(scn.plant.surface.offset))):
        assert abs(fit[key] - true) < 4 * se[key], (key, fit[key], true, se[key])
    assert se["mu"] < 0.01 * MU and fit["rms_force"] < 1.5 * NOISE
    # μ is measured by the tangential force: without it, a one-line error
    with pytest.raises(df.InputError, match="fx, fy, fz"):
        surface.output_error(arm, t, q, dq, tau, f_n, dict(start, threshold=1.0), window=50, mu=True)
    # and by sliding: a press that does not slide cannot give it
    still = np.zeros_like(dq)
    with pytest.raises(df.InputError, match="slides"):
        surface.sliding_friction(arm, q, still, force, (0.0, 0.0, 1.0), f_n > 1.0)
