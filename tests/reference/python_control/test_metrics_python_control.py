"""Metrics against python-control's step_info on second-order step responses (the rest of the
metrics' checks: tests/unit/analysis/test_metrics.py)."""
import control
import numpy as np
import pytest
from step_responses import DT, T, as_trajectory, second_order_step

from diffforce.analysis import metrics


@pytest.mark.parametrize("wn,zeta", [(2.0, 0.3), (3.0, 0.6), (1.5, 0.8)])
def test_metrics_agree_with_python_control(wn, zeta):
    y = second_order_step(wn, zeta)
    m = metrics.trajectory_metrics(as_trajectory(y), "position", target=1.0)
    info = control.step_info(np.asarray(y), T=np.asarray(T), yfinal=1.0)
    # python-control takes the first sample outside the band (no interpolation): within one dt
    assert abs(float(m["settling_time"]) - info["SettlingTime"]) <= DT
    assert abs(float(m["rise_time"]) - info["RiseTime"]) <= 2 * DT
    np.testing.assert_allclose(float(m["overshoot"]), info["Overshoot"], rtol=1e-6)
    np.testing.assert_allclose(float(m["peak"]), info["Peak"], rtol=1e-9)
    assert abs(float(m["peak_time"]) - info["PeakTime"]) <= DT
