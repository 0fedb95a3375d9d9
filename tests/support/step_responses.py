"""Second-order step responses in closed form, as trajectories the metrics read: shared by
tests/unit/analysis/test_metrics.py and tests/reference/python_control/test_metrics_python_control.py."""
import jax.numpy as jnp

DT = 1e-3
T = jnp.arange(0, 12, DT)


def second_order_step(wn, zeta):
    """Unit step response of wn²/(s² + 2ζwn s + wn²), closed form (underdamped)."""
    wd = wn * jnp.sqrt(1 - zeta**2)
    return 1 - jnp.exp(-zeta * wn * T) * (jnp.cos(wd * T) + zeta / jnp.sqrt(1 - zeta**2) * jnp.sin(wd * T))


def as_trajectory(y):
    zeros = jnp.zeros_like(y)
    traj = {k: zeros for k in ("q1", "q2", "dq1", "dq2", "f_n", "f_d")}
    return {**traj, "t": T, "v": y, "v_d": jnp.ones_like(y)}
