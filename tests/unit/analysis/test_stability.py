"""Closed-loop stability against simulation and finite differences: the sampled delay boundary, the
derivatives of the spectral abscissa, of the equilibrium and of the stiffness limits, the stability
command, the pole-limit term and a sweep's margins. (The poles against the characteristic
polynomials of docs/spec.md §11: tests/reference/closed_form/test_stability_closed_form.py; the
sampled boundary against SciPy's exact discretisation: tests/reference/scipy/test_stability_scipy.py.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce.analysis import stability
from diffforce.errors import InputError


def deviation_growth(scn, q_star, seconds=3.0):
    """max |q - q*| over the last tenth of a rollout started 1e-6 m away, over the start's."""
    steps = int(round(seconds / float(scn.dt)))
    start = scn.replace(q0=jnp.asarray(q_star) + 1e-6, dq0=jnp.zeros(2), steps=steps)
    traj = df.simulate(start)
    dev = np.hypot(np.asarray(traj["q1"]) - q_star[0], np.asarray(traj["q2"]) - q_star[1])
    return dev[-steps // 10:].max() / dev[0]


@pytest.mark.slow
def test_the_sampled_delay_boundary_agrees_with_simulation():
    # sweeps/stiffness_slanted_delay.toml: 1 kHz with a 4 ms delay diverges beyond k_v ≈ 330 N s/m
    base = stability.held(df.scenario("stiffness_slanted", control="sampled", delay=4))
    radius = lambda kv: float(stability.margin(df.with_params(base, kv=kv)).value)
    lo, hi = 200.0, 500.0
    assert radius(lo) < 1 < radius(hi)
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) < 1 else (lo, mid)
    boundary = 0.5 * (lo + hi)
    assert 300 < boundary < 360
    for kv, decays in ((0.95 * boundary, True), (1.05 * boundary, False)):
        scn = df.with_params(base, kv=kv)
        growth = deviation_growth(scn, np.asarray(stability.equilibrium(scn)))
        assert (growth < 1) == decays, (kv, growth)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["kv", "k_e", "m1"])
def test_the_derivative_of_the_spectral_abscissa_matches_central_differences(name):
    base = df.scenario("stiffness_slanted")
    abscissa = lambda x: stability.margin(df.with_params(base, **{name: x})).value
    x0 = float(df.get_param(base, name))
    h = 1e-5 * x0
    fd = (abscissa(x0 + h) - abscissa(x0 - h)) / (2 * h)
    np.testing.assert_allclose(float(jax.grad(abscissa)(x0)), float(fd), rtol=1e-5, atol=1e-12)


@pytest.mark.slow
def test_the_equilibrium_derivative_is_the_implicit_one():
    # dq*/dk_e by the implicit function theorem against central differences of the Newton solve
    base = stability.held(df.scenario("stiffness_slanted"))
    q = lambda k_e: stability.equilibrium(df.with_params(base, k_e=k_e, k_e_model=1000.0))
    fd = (q(1000.0 + 1e-2) - q(1000.0 - 1e-2)) / 2e-2
    np.testing.assert_allclose(np.asarray(jax.jacfwd(q)(1000.0)), np.asarray(fd), rtol=1e-6, atol=1e-12)


@pytest.mark.slow
def test_the_stability_command_writes_poles_margins_and_figures(tmp_path):
    from diffforce import _io, cli
    assert cli.main(["stability", "stiffness_slanted", "--gains", "kv=330", "--control", "sampled", "--delay", "4",
                     "--ke", "3000:30000:7", "--out", str(tmp_path)]) == 0
    poles, table = _io.read_csv(tmp_path / "poles.csv"), _io.read_csv(tmp_path / "stability.csv")
    assert list(table)[:4] == ["k_e", "spectral_radius", "damping_ratio", "natural_frequency"]
    assert len(poles["k_e"]) == 7 * (4 + 2 * 4)  # (q, q̇) and four torques of the delay line per plant
    for k, r in zip(table["k_e"], table["spectral_radius"]):
        mine = poles["k_e"] == k
        np.testing.assert_allclose(r, np.max(np.hypot(poles["re"][mine], poles["im"][mine])), rtol=1e-12)
    # the radius crosses 1 between neighbours (stability lost near 1.1e4 N/m); beyond it the dominant
    # pole moves with k_e, and the exact derivative matches the curve's trapezoid differences
    r, d, k = table["spectral_radius"], table["d_spectral_radius_dke"], table["k_e"]
    assert r[0] < 1 < r[-1]
    beyond = np.flatnonzero(r[:-1] > 1)
    np.testing.assert_allclose(np.diff(r)[beyond], 0.5 * (d[1:] + d[:-1])[beyond] * np.diff(k)[beyond], rtol=0.05)
    for name in ("stability_poles.png", "stability_margin.png"):
        assert (tmp_path / name).stat().st_size > 10_000


@pytest.mark.slow
def test_a_pole_limit_term_makes_a_robust_design_stable_by_construction(tmp_path):
    from diffforce.studies.tuning import loop as tuning
    # Sampled stiffness control with a 4 ms delay: kv = 400 N s/m diverges on every plant. The
    # pole-limit term alone, with the dominant pole kept inside |z| <= 0.99999, pulls kv back.
    cfg = {"scenario": "stiffness_slanted", "control": "sampled", "delay": 4, "duration": 1.0,
           "batch": {"k_e": [500.0, 2000.0]},
           "loss": {"terms": [{"kind": "pole_limit", "limit": 0.99999, "softness": 1e-4, "weight": 1e6}]},
           "tune": {"gains": ["kv"], "initial": {"kv": 400.0}, "steps": 40}}
    task, _ = tuning.task_and_settings(cfg)
    before = [float(stability.margin(df.with_params(task.base, kv=400.0, k_e=k, k_e_model=1000.0)).value)
              for k in (500.0, 2000.0)]
    assert min(before) > 1
    result = tuning.tune(cfg, tmp_path, progress=False)
    kv = result.final.gains["kv"]
    after = [float(stability.margin(df.with_params(task.base, kv=kv, k_e=k, k_e_model=1000.0)).value)
             for k in (500.0, 2000.0)]
    assert max(after) < 1 and result.counts["rollouts"] == 0  # no rollout needed


@pytest.mark.slow
def test_a_sweep_reports_the_exact_margin_beside_the_simulations_verdict(tmp_path):
    from diffforce import _io
    from diffforce.studies.sweeps import definition as sweep
    from diffforce.studies.sweeps import run as sweep_run
    cfg = {"scenario": "stiffness_slanted", "control": "sampled", "delay": 4, "duration": 2.0,
           "axes": {"kv": [100.0, 250.0, 400.0, 600.0]}, "metrics": {"stability": True}}
    sweep_run.run(cfg, tmp_path, progress=False)
    table = _io.read_csv(tmp_path / "sweep.csv")
    base = sweep.sweep_from_config(cfg).base
    for kv, r in zip(table["kv"], table["spectral_radius"]):
        np.testing.assert_allclose(r, float(stability.margin(df.with_params(base, kv=kv)).value), rtol=1e-12)
    # beyond the boundary both say unstable; the diverged rows keep their margin (it says why)
    np.testing.assert_array_equal(table["stable"] == 0, table["spectral_radius"] > 1)


@pytest.mark.slow
def test_stiffness_limits_and_their_gain_derivatives_match_re_solved_boundaries():
    """The largest stable k_e with 4 periods of delay (stiffness control, 1 ms), and its derivative in
    kv by the implicit function theorem against central differences of boundaries re-solved at
    kv ± h; no delay is stable over the whole search."""
    scn = df.scenario("stiffness_slanted")
    k_e = np.geomspace(1e4, 1e6, 9)
    limits = df.stability.stiffness_limits(scn, k_e, [0, 4], ["kp", "kv"])
    assert limits[0].k_e is None and limits[1].delay == 4
    k_star = limits[1].k_e
    # the plant integrated as the study integrates it: two RK4 steps per period keep 10⁶ N/m accurate
    assert limits[1].substeps == 2
    direct = [b.value for b in df.stability.stability_curve(scn.replace(control="sampled", delay=4, substeps=2), k_e,
                                                            step_size=False).boundaries if b.lost]
    np.testing.assert_allclose(k_star, direct[0], rtol=1e-9)
    h = 1e-4 * float(scn.gains.kv)
    again = lambda kv: df.stability.stiffness_limits(df.with_params(scn, kv=kv), k_e, [4], ["kv"])[0].k_e
    fd = (again(float(scn.gains.kv) + h) - again(float(scn.gains.kv) - h)) / (2 * h)
    np.testing.assert_allclose(limits[1].derivative["kv"], fd, rtol=1e-5)


@pytest.mark.slow
def test_one_delay_line_serves_every_shorter_delay():
    """A sampled loop whose delay line is 3 periods long, measured with a lag of 0 to 3 periods, has
    each delay's own margin and dominant pole (the line's older entries never act: their poles are
    0); a lag beyond the line, or of a continuous controller, is refused in one line."""
    scn = df.scenario("stiffness_slanted").replace(control="sampled")
    k_e = np.geomspace(1e4, 1e6, 5)
    for d in range(4):
        lagged, _ = stability.measure_at(scn.replace(delay=3), k_e, lag=d)
        own = stability.margins_at(scn.replace(delay=d), k_e)
        for a, b in zip(jax.tree.leaves(lagged), jax.tree.leaves(own)):
            np.testing.assert_allclose(a, b, rtol=1e-10)
    # and so do the margin's derivatives in k_e and the gains (those of the shift chain that the
    # older entries would be, a defective pole at 0, were not: measured on the Panda)
    theta = jnp.asarray([3e4, float(scn.gains.kp), float(scn.gains.kv)])
    slopes = lambda s, lag: np.asarray(stability._margin_slopes(s, theta, lag, ("kp", "kv"), "fixed"))
    for d in (0, 1, 2):
        np.testing.assert_allclose(slopes(scn.replace(delay=3), d), slopes(scn.replace(delay=d), None), rtol=1e-9)
    with pytest.raises(InputError, match=r"lags \[4, 4, 4, 4, 4\]: .* from 0 to its delay 3"):
        stability.measure_at(scn.replace(delay=3), k_e, lag=4)
    with pytest.raises(InputError, match="control is 'continuous'"):
        stability.measure_at(scn.replace(control="continuous"), k_e, lag=0)


def test_a_wavering_margin_keeps_one_crossing_per_bracket():
    """Near a boundary a margin can waver across its level (an inaccurate integration at stiff
    plants): narrowing keeps the one sign change nearest the bracket's interpolant, so brackets
    never multiply (seven of them once exhausted the rounds)."""
    x = np.linspace(0.1, 0.9, 9)
    excess = np.array([-1.0, 0.5, -0.5, 0.4, -0.2, 0.1, 0.3, 0.6, 0.8])  # changes sign five times
    bracket = (0.0, 1.0, -1.0, 3.0)  # its interpolant: 0.25, between the second and third points
    # the narrowed bracket's ends, as indices into [lo, *x, hi]
    assert stability._narrow(bracket, x, excess) == (2, 3)  # x[1]..x[2]: 0.5 to -0.5
    no_margin = np.where(np.arange(9) == 2, np.nan, excess)  # passed over: 0.2..0.4 has no change
    assert stability._narrow(bracket, x, no_margin) == (1, 2)  # x[0]..x[1]: -1 to 0.5
    zero = np.where(np.arange(9) == 4, 0.0, -1.0)
    assert stability._narrow(bracket, x, zero) == (5, 5)  # an exact zero (at x[4]) is the root


def test_newton_starts_of_the_wrong_shape_are_refused_in_one_line():
    scn = df.scenario("stiffness_slanted", control="sampled", delay=1)
    batch = jax.vmap(lambda v: df.vary(scn, {"k_e": v}))(jnp.asarray([1e4, 2e4]))
    with pytest.raises(df.InputError, match=r"starts of shape \(3, 2\).*shape \(2, 0\)"):
        stability.measure(batch, np.zeros((3, 2)))
