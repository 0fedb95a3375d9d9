"""The derivative of the settling time with respect to the environment stiffness, d t_s / d k_e.

The settling time is the last entry into the 2 % band, interpolated between samples, so it is
differentiable where it does not jump; `df.settling_curve` evaluates it and its forward-mode
derivative over a range of plant stiffnesses (the controller keeps its own k_e) and reports the
crossings that tell where t_s jumps. `diffforce settling` does the same from the command line.

Run: python examples/settling_sensitivity.py
"""
import jax
import numpy as np

import diffforce as df

df.configure()

scn = df.scenario("stiffness_slanted", duration=6.0)
k_e = np.geomspace(300.0, 3000.0, 6)  # [N/m]
curve = df.settling_curve(scn, "force", k_e)
print(" k_e [N/m]   t_s [s]   dt_s/dk_e [s m/N]   central difference")
for ke, t, d in zip(curve.k_e, curve.t_s, curve.dts_dke):
    # an independent check: central finite differences of the plain metric
    t_s = lambda x: float(df.metrics.response_metrics(df.vary(scn, {"k_e": x}), "force")["settling_time"])
    fd = (t_s(ke * (1 + 1e-5)) - t_s(ke * (1 - 1e-5))) / (2e-5 * ke)
    print(f"{ke:10.1f}  {t:8.4f}  {d:18.3e}  {fd:18.3e}")
    assert np.isclose(d, fd, rtol=1e-3, atol=1e-9), (ke, d, fd)

# The same derivative by hand, for any parameter: jax.jvp through the rollout.
t_s, dts = jax.jvp(lambda ke: df.metrics.response_metrics(df.vary(scn, {"k_e": ke}), "force")["settling_time"],
                   (1000.0,), (1.0,))
print(f"at k_e = 1000 N/m: t_s = {float(t_s):.4f} s, dt_s/dk_e = {float(dts):.3e} s m/N")
