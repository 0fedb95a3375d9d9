"""Rollout speed (SPEC §8): one stiffness_slanted rollout, 10⁴ RK4 steps, float64, against SciPy.

Run: python benchmarks/bench_rollout.py   (writes benchmarks/results/rollout.json)
"""
import json
import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

import diffforce as df  # noqa: E402
from diffforce import metrics  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import reference_ode as ref  # noqa: E402  (the independent NumPy model of the tests)


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main():
    scn = df.scenario("stiffness_slanted")
    ise = df.Reducer(lambda s0: jnp.zeros(()), lambda acc, s, w: acc + w * (s["f_d"] - s["f_n"]) ** 2, lambda acc: acc)
    reduced = jax.jit(lambda s: df.rollout(s, ise))
    with_metrics = jax.jit(lambda s: metrics.response_metrics(s, "force", target=1.980198))
    stored = jax.jit(df.rollout)
    results = {}
    for name, fn in (("reduced (ISE in the carry)", reduced), ("step metrics in the carry", with_metrics), ("whole trajectory stored", stored)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(scn))
        compile_s = time.perf_counter() - t0
        results[name] = {"compile_s": compile_s, "median_s": median_time(lambda: fn(scn), 50)}

    system = ref.System("plane", "stiffness", [10.0, 10.0], ref.constant(3.0), ref.constant(2.0))
    y0 = np.concatenate([np.asarray(scn.q0), np.zeros(2)])
    solve = lambda: solve_ivp(system.rhs, (0, 10.0), y0, method="RK45", rtol=1e-6, atol=1e-9)
    results["SciPy solve_ivp RK45 (rtol 1e-6, atol 1e-9)"] = {"compile_s": 0.0, "median_s": median_time(solve, 5)}

    scipy_s = results["SciPy solve_ivp RK45 (rtol 1e-6, atol 1e-9)"]["median_s"]
    print("| rollout of stiffness_slanted (10⁴ steps, float64) | median | compile | SciPy / this |")
    print("|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['median_s'] * 1e3:.2f} ms | {r['compile_s']:.2f} s | {scipy_s / r['median_s']:.1f}× |")
    out = Path(__file__).parent / "results" / "rollout.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"results": results, "jax": jax.__version__, "scipy": scipy.__version__,
                               "numpy": np.__version__, "python": platform.python_version(),
                               "machine": platform.machine(), "cpus": __import__("os").cpu_count()}, indent=2))


if __name__ == "__main__":
    main()
