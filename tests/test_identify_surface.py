"""The surface by output error: a press simulated by the project's rollout (the Panda on a table of
known stiffness, damping and height, the force logged with noise); the fit, started from the
equation-error fit, must recover k_e, b_e and the offset within their standard errors."""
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
