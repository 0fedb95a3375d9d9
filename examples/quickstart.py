"""Simulate the seed's hybrid controller, differentiate a loss through the rollout, and tune gains.

Run: python examples/quickstart.py
"""
import tempfile
from pathlib import Path

import diffforce as df  # first: it sets the XLA options its loops need
import jax

jax.config.update("jax_enable_x64", True)  # float64, as the seed's reference values are

from diffforce.studies import config, tuning  # noqa: E402

# 1. One rollout of Ex. 9.3-1 (v_d = sin t, f_d = 1 - e^-t), then with a model mismatch.
scn = df.scenario("hybrid_slanted")
traj = df.simulate(scn)
print(f"f_n(10 s) = {float(traj['f_n'][-1]):.6f} N, v(10 s) = {float(traj['v'][-1]):.6f} m")

# 2. The gradient of the force ISE with respect to kNp, through 10⁴ RK4 steps, nothing stored.
mismatch = df.with_params(scn, k_e=2000.0, k_e_model=1000.0)
force_ise = df.Reducer(lambda s0: 0.0, lambda acc, s, w: acc + w * (s["f_d"] - s["f_n"]) ** 2, lambda acc: acc)
loss = lambda kNp: df.rollout(df.with_params(mismatch, kNp=kNp), force_ise)
value, grad = jax.jit(jax.value_and_grad(loss))(10.0)
print(f"force ISE {float(value):.5f} N² s, d/dkNp = {float(grad):.3g}")

# 3. The canonical tuning task with the default tuner (projected L-BFGS), every evaluation counted.
cfg = config.load(Path(__file__).resolve().parents[1] / "tuning" / "hybrid_slanted_robust.toml")
with tempfile.TemporaryDirectory() as out:
    result = tuning.tune(cfg, out, progress=False)
print(f"J {result['initial']['loss']:.4f} -> {result['final']['loss']:.4f} in {result['evaluations']} evaluations "
      f"({result['counts']['value_and_grad_reverse']} reverse-mode value-and-gradient calls); gains {result['final']['gains']}")
