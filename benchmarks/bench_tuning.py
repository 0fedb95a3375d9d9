"""Gradient cost and tuning efficiency on the canonical task (SPEC §5, §8).

Run: python benchmarks/bench_tuning.py   (writes benchmarks/results/tuning.json)
Measures value+gradient against the loss alone (forward and reverse mode), the peak memory of a
forward-mode gradient of a 10⁵-step rollout, and evaluations / wall time to reach J <= 0.03 for the
optax tuner (the config's defaults), SciPy Nelder-Mead and CMA-ES, all on log-gains from the book gains.
"""
import json
import resource
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import cma  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

import diffforce as df  # noqa: E402
from diffforce import config, losses, tuning  # noqa: E402

TARGET = 0.03
ROOT = Path(__file__).resolve().parents[1]


def median_time(fn, x, repeats=10):
    jax.block_until_ready(fn(x))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


class Counted:
    """The loss as a black box that records evaluations until J <= TARGET."""

    def __init__(self, f):
        self.f, self.n, self.best, self.hit, self.t0 = f, 0, np.inf, None, time.perf_counter()

    def __call__(self, x):
        value = float(self.f(jnp.asarray(x)))
        self.n += 1
        self.best = min(self.best, value)
        if self.hit is None and value <= TARGET:
            self.hit = (self.n, time.perf_counter() - self.t0)
        return value if np.isfinite(value) else 1e6


def main():
    cfg = config.load(ROOT / "tuning" / "hybrid_slanted_robust.toml")
    task, _ = tuning.task_from_config(cfg)
    x0 = jnp.log(jnp.asarray(task.initial))
    loss = jax.jit(task.loss)
    t_loss = median_time(loss, x0)
    t_fwd = median_time(jax.jit(tuning.value_and_grad_forward(task.loss)), x0)
    t_rev = median_time(jax.jit(jax.value_and_grad(task.loss)), x0)

    # forward-mode gradient of one 10⁵-step rollout: memory independent of the horizon
    long = df.scenario("hybrid_slanted").replace(steps=100_000)
    ise = losses.time_average([losses.tracking("force", 0.1)], 100.0)
    grad_long = jax.jit(jax.jacfwd(lambda g: df.rollout(df.with_params(long, kNp=g[0], kNv=g[1]), ise)))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    jax.block_until_ready(grad_long(jnp.array([10.0, 10.0])))
    rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    rows = {}
    t0 = time.perf_counter()
    result = tuning.tune(cfg, "/tmp/diffforce_bench_tune", progress=False)
    hit = next((h for h in result["history"] if h["loss"] <= TARGET), None)
    rows["optax Adam (forward-mode gradients)"] = {
        "evaluations_to_target": None if hit is None else hit["step"] + 1,
        "wall_s_to_target": None if hit is None else result["wall_s"] * (hit["step"] + 1) / result["evaluations"],
        "best": result["final"]["loss"], "evaluations": result["evaluations"], "wall_s": time.perf_counter() - t0}
    for name, run in (
        ("SciPy Nelder-Mead", lambda f: minimize(f, np.asarray(x0), method="Nelder-Mead", options={"maxfev": 3000, "xatol": 1e-6, "fatol": 1e-8})),
        ("CMA-ES (cma, sigma0 = 1)", lambda f: cma.fmin(f, np.asarray(x0), 1.0, options={"maxfevals": 3000, "verbose": -9, "seed": 1})),
    ):
        f = Counted(loss)
        t0 = time.perf_counter()
        run(f)
        rows[name] = {"evaluations_to_target": None if f.hit is None else f.hit[0],
                      "wall_s_to_target": None if f.hit is None else f.hit[1], "best": f.best, "evaluations": f.n,
                      "wall_s": time.perf_counter() - t0}

    print(f"loss alone {t_loss * 1e3:.2f} ms; value+grad forward {t_fwd / t_loss:.1f}x, reverse {t_rev / t_loss:.1f}x; "
          f"peak RSS with a 10^5-step forward-mode gradient: {rss_mib:.0f} MiB (before: {rss0 / 1024:.0f} MiB)\n")
    print("| method | evaluations to J <= 0.03 | wall to J <= 0.03 | best J | evaluations | wall |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        e = r["evaluations_to_target"]
        w = r["wall_s_to_target"]
        print(f"| {name} | {e if e else 'not reached'} | {f'{w:.1f} s' if w else '-'} | {r['best']:.4f} | {r['evaluations']} | {r['wall_s']:.1f} s |")
    out = ROOT / "benchmarks" / "results" / "tuning.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps({"loss_s": t_loss, "value_grad_forward_s": t_fwd, "value_grad_reverse_s": t_rev,
                               "peak_rss_mib": rss_mib, "methods": rows, "versions": tuning.versions()}, indent=2))


if __name__ == "__main__":
    main()
