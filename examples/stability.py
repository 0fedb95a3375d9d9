"""Closed-loop stability against plant stiffness: poles of the linearised loop, the margin and
where stability is lost, for stiffness control sampled at 1 kHz acting on 4 ms old measurements.

`diffforce stability` draws the same curves; `pole_limit` in a tuning config keeps every plant's
dominant pole left of a limit.

Run: python examples/stability.py
"""
import numpy as np

import diffforce as df

df.configure()

scn = df.with_params(df.scenario("stiffness_slanted", control="sampled", delay=4), kv=330.0)
k_e = np.geomspace(1000.0, 30000.0, 9)  # plant stiffness [N/m]
curve = df.stability.stability_curve(scn, k_e)
# a radius just below 1 is stable: 1 - radius in scientific notation tells 0.99999 from 1
print(" k_e [N/m]  spectral radius  1 - radius  damping ratio")
for ke, r, z in zip(curve.k_e, curve.margin.value, curve.margin.damping_ratio):
    print(f"{ke:10.0f}  {r:15.8f}  {1 - r:10.2e}  {z:13.3f}" + ("  unstable" if r >= 1 else ""))
for b in curve.boundaries:  # each solved exactly between the grid points that bracket it
    print(f"stability {'lost' if b.lost else 'regained'} at k_e = {b.value:.8g} N/m (to {b.tolerance:.0e} relative)")
(b,) = curve.boundaries
assert b.lost and abs(b.value - 11683.87) < 0.01  # the same for any grid that brackets it

# The linearisation agrees with a simulation: 1 % below the boundary the force's oscillation decays,
# 1 % above it grows (its span over the last 2 s against that over 4-6 s).
growth = []
for ke in (0.99 * b.value, 1.01 * b.value):
    f_n = np.asarray(df.simulate(df.vary(scn, {"k_e": ke}))["f_n"])
    growth.append(np.ptp(f_n[-2000:]) / np.ptp(f_n[4000:6000]))
    print(f"k_e = {ke:.0f} N/m: the oscillation of f_n changes by {growth[-1]:.3g}x from 4-6 s to 8-10 s")
assert growth[0] < 1.0 < growth[1]
