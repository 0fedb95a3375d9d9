"""Transient limits (issue #39): the impact peak relative to the force set-point and the chatter of
the commanded torque, as loss terms (losses.impact_ratio, losses.chatter; terms "impact" and
"chatter") and in a tuned result's report (result.json's transients), against closed forms."""
import json

import jax
import numpy as np
import pytest

import diffforce as df
from diffforce.analysis import losses, metrics
from diffforce.studies.config import reader as config
from diffforce.studies.tuning import loop as tuning


@pytest.fixture(autouse=True)
def x64():
    df.configure()


def _signal(t, bump=5.0):
    f_n = 10 * (1 - np.exp(-5 * t)) + bump * np.exp(-((t - 0.2) / 0.01) ** 2)
    return {"t": t, "v": t, "v_d": t, "f_n": f_n, "f_d": np.full_like(t, 10.0), "q1": t, "dq1": 0 * t}


def test_impact_ratio_is_the_smooth_peak_over_the_set_point():
    t = np.linspace(0, 1, 2001)
    cols = _signal(t)
    true = cols["f_n"].max() / 10.0
    # a log-mean-exp is at most the maximum, and closes on it as the sharpness grows
    errors = [true - float(metrics.of_trajectory(cols, losses.impact_ratio(beta))) for beta in (10.0, 100.0, 1000.0)]
    assert all(e >= -1e-12 for e in errors) and errors[0] > errors[1] > errors[2] and errors[2] < 3e-3, errors


def test_chatter_is_the_power_of_the_commands_first_difference():
    t = np.linspace(0, 2, 4001)
    dt = t[1] - t[0]
    smooth = {**_signal(t), "tau1": np.sin(2 * np.pi * t), "tau2": 0 * t}
    expected = np.sum(np.diff(smooth["tau1"]) ** 2) / 2.0
    assert float(metrics.of_trajectory(smooth, losses.chatter())) == pytest.approx(expected, rel=1e-12)
    # a smooth command's chatter is dt·∫τ̇²/T: (2π)²/2·dt here; white noise's is 2σ²·n/dt
    assert expected == pytest.approx((2 * np.pi) ** 2 / 2 * dt, rel=1e-3)
    sigma = 0.1
    noisy = dict(smooth, tau1=np.random.default_rng(0).normal(0, sigma, t.size), tau2=np.random.default_rng(1).normal(0, sigma, t.size))
    assert float(metrics.of_trajectory(noisy, losses.chatter())) == pytest.approx(2 * sigma ** 2 * 2 / dt, rel=0.05)


@pytest.mark.slow
def test_the_terms_are_smooth_in_the_gains():
    """Both terms through a rollout: finite gradients, and the gradient of each agrees with central
    differences of the same term."""
    from diffforce.analysis import terms
    scn = df.scenario("hybrid_slanted", duration=0.3, control="sampled")
    for term in (terms.Impact(ratio=1.0, softness=0.05), terms.Chatter(weight=1.0)):
        f = jax.jit(lambda g: terms.plant_loss([term], df.with_params(scn, kNp=g)))
        g0 = float(df.get_param(scn, "kNp"))
        value, grad = jax.value_and_grad(lambda g: terms.plant_loss([term], df.with_params(scn, kNp=g)))(g0)
        h = 1e-3 * g0
        fd = (float(f(g0 + h)) - float(f(g0 - h))) / (2 * h)
        assert np.isfinite(float(value)) and float(grad) == pytest.approx(fd, rel=1e-4, abs=1e-10), term


SMALL = """
task = "small"
scenario = "hybrid_slanted"
duration = 0.5
control = "sampled"
[set]
k_e_model = 1000.0
[batch]
k_e = [800.0, 1200.0]
[loss]
terms = [{ kind = "ise", channel = "force", scale = 0.1 }, { kind = "impact", ratio = 1.2 },
         { kind = "chatter", weight = 1e-3 }]
[tune]
gains = ["kTp", "kNp"]
optimizer = "lbfgs"
steps = 3
"""


@pytest.mark.slow
def test_a_tuned_result_reports_its_transients_per_plant(tmp_path):
    (tmp_path / "small.toml").write_text(SMALL)
    result = tuning.tune(config.load(tmp_path / "small.toml"), tmp_path / "out", progress=False)
    saved = json.loads((tmp_path / "out" / "result.json").read_text())["transients"]
    traj = {k: np.asarray(v) for k, v in result.task.trajectories(result.final_values).items()}
    for p in range(2):  # against the tuned trajectories themselves
        assert saved["impact_ratio"][p] == pytest.approx(traj["f_n"][p].max() / np.abs(traj["f_d"][p]).max(), rel=1e-12)
        tau = np.stack([traj["tau1"][p], traj["tau2"][p]], 1)
        assert saved["chatter"][p] == pytest.approx(np.sum(np.diff(tau, axis=0) ** 2) / 0.5, rel=1e-12)
    assert saved["units"]["chatter"] == "N² m²/s"
