"""Metrics on second-order step responses: a response that never settles, the exact settling-time
derivative against finite differences, the settling curve and command. (The metrics against
python-control's step_info: tests/reference/python_control/test_metrics_python_control.py.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from step_responses import DT, T, as_trajectory, second_order_step

import diffforce as df
from diffforce.analysis import metrics
from diffforce.cli import commands
from diffforce.errors import InputError
from diffforce.studies import settling


def test_never_settling_is_reported():
    y = 1 + 0.5 * jnp.sin(5 * T)  # keeps oscillating beyond the band
    m = metrics.trajectory_metrics(as_trajectory(y), "position", target=1.0)
    assert not bool(m["settled"]) and np.isinf(float(m["settling_time"]))


@pytest.mark.slow
def test_exact_derivative_matches_finite_differences_where_smooth():
    def t_s(wn):
        return metrics.trajectory_metrics(as_trajectory(second_order_step(wn, 0.45)), "position", target=1.0)["settling_time"]

    grad = jax.jit(jax.grad(t_s))
    f = jax.jit(t_s)
    checked = 0
    for wn in np.linspace(1.5, 4.0, 25):
        h = 1e-6 * wn
        lo, hi, mid = float(f(wn - h)), float(f(wn + h)), float(f(wn))
        # compare only where the last band entry stays between the same two samples
        if int(lo / DT) != int(hi / DT) or int(mid / DT) != int(lo / DT):
            continue
        np.testing.assert_allclose(float(grad(wn)), (hi - lo) / (2 * h), rtol=1e-4)
        checked += 1
    assert checked >= 15


@pytest.mark.slow
def test_analytic_envelope_settling_time_scales_as_one_over_wn():
    # For a fixed ζ the response is a function of wn·t, so t_s = c/wn and dt_s/dwn = -t_s/wn exactly
    # (up to the sampling of the band entry).
    def t_s(wn):
        return metrics.trajectory_metrics(as_trajectory(second_order_step(wn, 0.45)), "position", target=1.0)["settling_time"]

    for wn in (2.0, 3.0):
        value, deriv = jax.jvp(t_s, (wn,), (1.0,))
        np.testing.assert_allclose(float(deriv), -float(value) / wn, rtol=2e-3)


@pytest.mark.slow
def test_settling_curve_of_stiffness_slanted():
    scn = df.scenario("stiffness_slanted")
    k_e = np.array([500.0, 1000.0, 2000.0])
    curve = settling.settling_curve(scn, "position", k_e)
    np.testing.assert_allclose(curve.t_s[1], 3.401, atol=1e-3)  # docs/spec.md §4
    fd = curve.finite_differences()
    np.testing.assert_allclose(curve.dts_dke, fd, rtol=1e-3, atol=1e-9)
    assert not curve.jumps().any()


def test_parse_ke():
    np.testing.assert_allclose(commands.parse_ke("100:100000:4"), [100, 1000, 10000, 100000])
    np.testing.assert_allclose(commands.parse_ke("500,1000"), [500, 1000])
    with pytest.raises(InputError, match="--ke='1:0:3'"):
        commands.parse_ke("1:0:3")


def test_settling_jumps_are_flagged_only_where_t_s_is_discontinuous():
    # t_s = 1 + 0.001 k with its exact slope, a jump of 0.3 s between points 4 and 5 where a peak
    # leaves the band (crossings 3 -> 1), a change of crossings at 8 -> 9 without a jump (a peak
    # touching the band edge tangentially), and settling lost at the last point.
    k = np.arange(12.0) * 10
    t = 1 + 0.001 * k + np.where(np.arange(12) >= 5, -0.3, 0.0)
    crossings = np.array([3, 3, 3, 3, 3, 1, 1, 1, 1, 3, 3, 3])
    settled = np.arange(12) < 11
    curve = df.SettlingCurve(df.scenario("stiffness_slanted"), "force", "step", 0.02, 0.01, "fixed", k,
                             np.where(settled, t, np.inf), np.full(12, 0.001), settled, crossings, np.zeros(12))
    np.testing.assert_array_equal(np.flatnonzero(curve.jumps()), [4, 10])


@pytest.mark.slow
def test_the_settling_command_writes_its_curve_and_figure(tmp_path):
    from diffforce import _io, cli
    assert cli.main(["settling", "stiffness_slanted", "--channel", "force", "--ke", "500,1000,2000", "--duration", "6",
                     "--check-fd", "--out", str(tmp_path)]) == 0
    table = _io.read_csv(tmp_path / "settling.csv")
    assert {"k_e", "t_s", "dts_dke", "dts_dke_fd", "settled", "jump_to_next"} <= set(table)
    np.testing.assert_allclose(table["dts_dke"], table["dts_dke_fd"], rtol=1e-3, atol=1e-9)
    assert (tmp_path / "settling.png").stat().st_size > 10_000
