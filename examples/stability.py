"""Closed-loop stability against plant stiffness: poles of the linearised loop, the margin and
where stability is lost, for stiffness control sampled at 1 kHz acting on 4 ms old measurements.

`diffforce stability` draws the same curves; `pole_limit` in a tuning config keeps every plant's
dominant pole left of a limit.

Run: python examples/stability.py
"""
import diffforce as df
import numpy as np

df.configure()

scn = df.with_params(df.scenario("stiffness_slanted", control="sampled", delay=4), kv=330.0)
k_e = np.geomspace(1000.0, 30000.0, 9)  # plant stiffness [N/m]
curve = df.stability.stability_curve(scn, k_e)
print(" k_e [N/m]  spectral radius  damping ratio")
for ke, r, z in zip(curve.k_e, curve.margin.value, curve.margin.damping_ratio):
    print(f"{ke:10.0f}  {r:15.4f}  {z:13.3f}" + ("  unstable" if r >= 1 else ""))
print("stability lost or regained at k_e =", ", ".join(f"{b:.4g} N/m" for b in curve.boundaries) or "nowhere in range")

# The linearisation agrees with a simulation: a stable plant's force settles, an unstable one's does not.
for ke in (k_e[0], k_e[-1]):
    traj = df.simulate(df.vary(scn, {"k_e": float(ke)}))
    tail = np.asarray(traj["f_n"][-2000:])
    print(f"k_e = {ke:.0f} N/m: f_n over the last 2 s spans {np.ptp(tail):.3g} N")
assert curve.boundaries and np.ptp(np.asarray(df.simulate(df.vary(scn, {"k_e": float(k_e[-1])}))["f_n"][-2000:])) > 1.0
