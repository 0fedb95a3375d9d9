"""Simulate the seed's hybrid controller and differentiate a loss through the rollout.

Run: python examples/quickstart.py
"""
import jax

import diffforce as df  # before JAX computes anything: it sets the XLA options its loops need

df.configure()  # float64, as the seed's reference values are

# 1. One rollout of Ex. 9.3-1 (v_d = sin t, f_d = 1 - e^-t): a dict of (10001,) arrays.
scn = df.scenario("hybrid_slanted")
traj = df.simulate(scn)
print(f"f_n(10 s) = {float(traj['f_n'][-1]):.6f} N, v(10 s) = {float(traj['v'][-1]):.6f} m")

# 2. The gradient of the force ISE with respect to kNp through 10⁴ RK4 steps, with the plant's k_e
#    twice what the controller assumes; a Reducer accumulates the integral, nothing is stored.
mismatch = df.with_params(scn, k_e=2000.0, k_e_model=1000.0)
force_ise = df.Reducer(lambda s0: 0.0, lambda acc, s, w: acc + w * (s["f_d"] - s["f_n"]) ** 2, lambda acc: acc)
loss = lambda kNp: df.rollout(df.with_params(mismatch, kNp=kNp), force_ise)
value, grad = jax.jit(jax.value_and_grad(loss))(10.0)
print(f"force ISE {float(value):.5f} N² s, d/dkNp = {float(grad):.3g} N² s³")
