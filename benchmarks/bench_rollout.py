"""Rollout speed (docs/spec.md §8): one stiffness_slanted rollout, 10⁴ RK4 steps, float64; and the
revolute arm's rollouts and gradients next to the Cartesian arm's on the same tasks (§10).

Anchors timed in the same process:
- a hand-written scalar-carry JAX rollout of the same system (the fastest this machine allows for
  the same arithmetic: four scalars in the carry, the plane's Jacobian folded in by hand);
- SciPy solve_ivp(RK45, rtol=1e-6, atol=1e-9) on a lean scalar right-hand side (no arrays).

Run: python benchmarks/bench_rollout.py   (writes benchmarks/results/rollout.json)
"""
import math
import os
import platform
import time
from pathlib import Path

import jax

import diffforce as df  # first: it configures XLA before JAX starts its backend
from diffforce import _io  # noqa: E402  (strict JSON: non-finite numbers as null)

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from report import print_table  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from diffforce.analysis import metrics  # noqa: E402

S2 = math.sqrt(2.0)
U_E, K_E, KP, KV, V_D, F_D, M1, M12 = 3 / S2, 1000.0, 10.0, 10.0, 3.0, 2.0, 1.0, 2.0
DT, STEPS = 1e-3, 10_000


def scalar_field(q1, q2, dq1, dq2):
    """Stiffness control on the 45° plane, one-sided spring, written on scalars (G cancels)."""
    u, v, du, dv = (q1 - q2) / S2, (q1 + q2) / S2, (dq1 - dq2) / S2, (dq1 + dq2) / S2
    f_n = K_E * jnp.maximum(u - U_E, 0.0)
    w0, w1 = KP * (U_E - u) + F_D - KV * du, KP * (V_D - v) - KV * dv
    return dq1, dq2, (w0 + w1 - f_n) / S2 / M1, (w1 - w0 + f_n) / S2 / M12, f_n


@jax.jit
def scalar_anchor(q0):
    """ISE of the force error over the same samples as df.rollout: the hand-written anchor."""
    def step(carry, _):
        q1, q2, dq1, dq2, ise = carry
        k1 = scalar_field(q1, q2, dq1, dq2)
        k2 = scalar_field(*(x + DT / 2 * d for x, d in zip((q1, q2, dq1, dq2), k1[:4])))
        k3 = scalar_field(*(x + DT / 2 * d for x, d in zip((q1, q2, dq1, dq2), k2[:4])))
        k4 = scalar_field(*(x + DT * d for x, d in zip((q1, q2, dq1, dq2), k3[:4])))
        new = [x + DT / 6 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip((q1, q2, dq1, dq2), k1, k2, k3, k4)]
        return (*new, ise + DT * (F_D - k1[4]) ** 2), None

    zero = jnp.zeros(())
    return jax.lax.scan(step, (q0[0], q0[1], zero, zero, zero), length=STEPS)[0][4]


def scipy_rhs(t, y):
    q1, q2, dq1, dq2 = y
    u, v, du, dv = (q1 - q2) / S2, (q1 + q2) / S2, (dq1 - dq2) / S2, (dq1 + dq2) / S2
    f_n = K_E * (u - U_E) if u > U_E else 0.0
    w0, w1 = KP * (U_E - u) + F_D - KV * du, KP * (V_D - v) - KV * dv
    return [dq1, dq2, (w0 + w1 - f_n) / S2 / M1, (w1 - w0 + f_n) / S2 / M12]


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def timed(fn, arg, repeats=100):
    t0 = time.perf_counter()
    value = jax.block_until_ready(fn(arg))
    return {"compile_s": time.perf_counter() - t0, "median_s": median_time(lambda: fn(arg), repeats)}, value


def arm_comparison(ise) -> dict:
    """One rollout (force ISE in the carry) and its reverse-mode gradient with respect to the first
    gain, for each task on both arms, timed interleaved so that the machine's drift hits both."""
    pairs = {"stiffness control, 45° plane": ("stiffness_slanted", "revolute_stiffness_slanted"),
             "hybrid control, 45° plane": ("hybrid_slanted", "revolute_hybrid_slanted"),
             "hybrid control, wall": ("hybrid_wall", "revolute_hybrid_wall")}
    out = {}
    for task, names in pairs.items():
        runs = []
        for name in names:
            scn = df.scenario(name)
            gain = type(scn.gains)._fields[0]
            f = jax.jit(lambda s: df.rollout(s, ise))
            g = jax.jit(jax.grad(lambda k, scn=scn, gain=gain: df.rollout(df.with_params(scn, **{gain: k}), ise)))
            jax.block_until_ready((f(scn), g(10.0)))
            runs.append((lambda f=f, scn=scn: f(scn), lambda g=g: g(10.0)))
        best = [[np.inf, np.inf], [np.inf, np.inf]]
        for _ in range(15):
            for i, (roll, grad) in enumerate(runs):
                for j, fn in enumerate((roll, grad)):
                    t0 = time.perf_counter()
                    jax.block_until_ready(fn())
                    best[i][j] = min(best[i][j], time.perf_counter() - t0)
        out[task] = {"cartesian_s": best[0][0], "revolute_s": best[1][0], "ratio": best[1][0] / best[0][0],
                     "cartesian_grad_s": best[0][1], "revolute_grad_s": best[1][1], "grad_ratio": best[1][1] / best[0][1]}
    return out


def main():
    scn = df.scenario("stiffness_slanted")
    ise = df.Reducer(lambda s0: jnp.zeros(()), lambda acc, s, w: acc + w * (s["f_d"] - s["f_n"]) ** 2, lambda acc: acc)
    results, values = {}, {}
    results["hand-written scalar-carry JAX (anchor)"], values["anchor"] = timed(scalar_anchor, scn.q0)
    results["df.rollout, ISE in the carry"], values["api"] = timed(jax.jit(lambda s: df.rollout(s, ise)), scn)
    results["df.rollout, step metrics in the carry"], _ = timed(
        jax.jit(lambda s: metrics.response_metrics(s, "force", target=1.980198)), scn)
    results["df.simulate, whole trajectory stored"], _ = timed(df.simulate, scn, 20)
    y0 = [float(scn.q0[0]), float(scn.q0[1]), 0.0, 0.0]
    solve = lambda: solve_ivp(scipy_rhs, (0, 10.0), y0, method="RK45", rtol=1e-6, atol=1e-9)
    results["SciPy solve_ivp RK45 (rtol 1e-6, atol 1e-9), scalar rhs"] = {"compile_s": 0.0, "median_s": median_time(solve, 5)}
    assert abs(float(values["api"]) - float(values["anchor"])) <= 1e-9 * abs(float(values["anchor"])), values

    anchor = results["hand-written scalar-carry JAX (anchor)"]["median_s"]
    scipy_s = results["SciPy solve_ivp RK45 (rtol 1e-6, atol 1e-9), scalar rhs"]["median_s"]
    print_table(f"one rollout of stiffness_slanted, 10⁴ RK4 steps, float64, {os.cpu_count()} CPUs, JAX {jax.__version__}",
                ["rollout", "median", "compile", "/ anchor", "SciPy / this"],
                [[name, f"{r['median_s'] * 1e3:.3f} ms", f"{r['compile_s']:.2f} s", f"{r['median_s'] / anchor:.2f}×",
                  f"{scipy_s / r['median_s']:.1f}×"] for name, r in results.items()])
    arms = arm_comparison(ise)
    print_table("\nthe revolute arm against the Cartesian arm, same task and controller (interleaved, best of 15)",
                ["task", "Cartesian", "revolute", "revolute / Cartesian", "reverse gradient, Cartesian",
                 "revolute", "revolute / Cartesian"],
                [[task, f"{r['cartesian_s'] * 1e3:.2f} ms", f"{r['revolute_s'] * 1e3:.2f} ms", f"{r['ratio']:.2f}×",
                  f"{r['cartesian_grad_s'] * 1e3:.1f} ms", f"{r['revolute_grad_s'] * 1e3:.1f} ms", f"{r['grad_ratio']:.1f}×"]
                 for task, r in arms.items()])
    out = Path(__file__).parent / "results" / "rollout.json"
    out.parent.mkdir(exist_ok=True)
    _io.write_json(out, {"results": results, "arms": arms, "jax": jax.__version__, "scipy": scipy.__version__,
                               "numpy": np.__version__, "python": platform.python_version(),
                               "machine": platform.machine(), "cpus": os.cpu_count(),
                               "xla_flags": os.environ.get("XLA_FLAGS", "")})


if __name__ == "__main__":
    main()
