"""Tuning efficiency (docs/spec.md §5, §8): every evaluation counted, all methods on the same loss in one run.

For the canonical task (4 gains) and the 16-parameter impact task, each method starts from the
config's initial values on the same decision variables (log-gains, B-spline coefficients as they
are). Loss-equivalents = loss calls + value-and-gradient calls × (cost of one / cost of the loss),
both costs timed here. Also: the cost of value and gradient in forward and reverse mode against the
loss, and the peak memory of a gradient through a 10⁵-step rollout.

Run: python benchmarks/bench_tuning.py   (writes benchmarks/results/tuning.json)
     python benchmarks/bench_tuning.py robot   (the Panda wipe: writes benchmarks/results/robot_tuning.json)
"""
import json
import tempfile
import time
from pathlib import Path

import diffforce  # noqa: F401  (first: it configures XLA before JAX starts its backend)
from diffforce import _io  # noqa: E402  (strict JSON: non-finite numbers as null)
import jax

jax.config.update("jax_enable_x64", True)
import cma  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from diffforce.studies import runs  # noqa: E402
from diffforce.studies.config import reader as config  # noqa: E402
from diffforce.studies.tuning import loop as tuning  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TASKS = {"hybrid_slanted_robust": 0.03, "stiffness_impact": 6.40}  # config -> target J
SEEDS = (1, 2, 3)
# the Panda wipe's target: within 2 % of the best J that `diffforce tune` finds in its 40 evaluations
# (80.6 from 181.5, measured); the budget: loss-equivalents for every method
ROBOT_TASK, ROBOT_TARGET, ROBOT_BUDGET = "panda_wipe_robust", 82.0, 1500


def median_time(fn, x, repeats=10):
    jax.block_until_ready(fn(x))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


class Counted:
    """A loss (or value and gradient) as a black box that records calls until J <= target."""

    def __init__(self, f, target, budget, with_grad=False):
        self.f, self.target, self.budget, self.with_grad = f, target, budget, with_grad
        self.n, self.best, self.hit, self.t0 = 0, np.inf, None, time.perf_counter()

    def __call__(self, x):
        if self.n >= self.budget:
            raise StopIteration
        out = self.f(jnp.asarray(x))
        value = float(out[0] if self.with_grad else out)
        self.n += 1
        self.best = min(self.best, value)
        if self.hit is None and value <= self.target:
            self.hit = (self.n, time.perf_counter() - self.t0)
        bad = not np.isfinite(value)
        value = 1e6 if bad else value
        return (value, np.zeros_like(x) if bad else np.asarray(out[1])) if self.with_grad else value


def run_black_box(method, f, x0, lo, hi):
    try:
        method(f, x0, lo, hi)
    except StopIteration:
        pass
    return f


def bench_task(name: str, target: float, budget: int | None = None, seeds=SEEDS, everything: bool = True) -> dict:
    """Every method on one task's loss. budget: loss-equivalents each black box may spend (default
    2000, 4000 above 8 parameters); everything: also Adam, Nelder-Mead and CMA-ES on the tuner's budget."""
    cfg = config.load(ROOT / "tuning" / f"{name}.toml")
    task, settings = tuning.task_and_settings(cfg)
    x0 = task.encode(task.initial)
    box = np.array([settings["bounds"].get(g, tuning.DEFAULT_BOUNDS[bool(log)]) for g, log in zip(task.gains, task.log_scaled)])
    lo, hi = task.encode(box[:, 0]), task.encode(box[:, 1])
    mode = tuning.gradient_mode(settings["gradient"], len(task.gains))
    loss = jax.jit(task.loss)
    vg = tuning.value_and_grad(task.loss, mode)
    t_loss = median_time(loss, jnp.asarray(x0))
    # both modes timed for the planar tasks; for a robot only the one the tuner uses (each compile: minutes)
    timed = ("forward", "reverse") if everything else (mode,)
    t_mode = {m: median_time(vg if m == mode else tuning.value_and_grad(task.loss, m), jnp.asarray(x0), 5) for m in timed}
    t_fwd, t_rev = t_mode.get("forward", np.nan), t_mode.get("reverse", np.nan)
    ratio = t_mode[mode] / t_loss
    budget = budget or (4000 if len(x0) > 8 else 2000)
    rows = {}

    def row(label, loss_calls, vg_calls, hit, best, wall):
        """hit: (loss calls, value-and-gradient calls, wall) at the first J <= target, or None."""
        rows[label] = {"loss_calls": loss_calls, "value_and_grad_calls": vg_calls,
                       "loss_equivalents": loss_calls + ratio * vg_calls, "best": best, "wall_s": wall,
                       "to_target": None if hit is None else {"loss_calls": hit[0], "value_and_grad_calls": hit[1],
                                                              "loss_equivalents": hit[0] + ratio * hit[1], "wall_s": hit[2]}}

    adam = ("diffforce tune, Adam (lr 0.1)", {"optimizer": "adam", "learning_rate": 0.1, "rtol": 0.0, "patience": 100,
                                              "steps": 1500})
    for label, overrides in ((f"diffforce tune (default: L-BFGS, {mode} mode)", {}), *([adam] if everything else [])):
        c = json.loads(json.dumps(cfg))
        c["tune"] = {k: v for k, v in c["tune"].items() if k not in ("rtol",)} | overrides
        with tempfile.TemporaryDirectory() as tmp:
            result = tuning.tune(c, tmp, progress=False, stability=False)  # counted: the search, not the report
        hist = result.history
        hit = next((h for h in hist if h["loss"] <= target), None)
        per_eval = result.wall_s / len(hist)
        row(label, 0, len(hist), None if hit is None else (0, hit["evaluation"], per_eval * hit["evaluation"]),
            result.final.loss, result.wall_s)
        rows[label]["compile_s"] = result.compile_s

    f = Counted(vg, target, max(1, int(budget / ratio)), with_grad=True)  # the same loss-equivalents as the others
    t0 = time.perf_counter()
    run_black_box(lambda f, x0, lo, hi: minimize(f, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                                                 options={"maxfun": budget}), f, x0, lo, hi)
    row(f"SciPy L-BFGS-B on the {mode}-mode gradient", 0, f.n, None if f.hit is None else (0, *f.hit), f.best,
        time.perf_counter() - t0)

    cma_runs = []
    for seed in seeds:
        f = Counted(loss, target, budget)
        t0 = time.perf_counter()
        run_black_box(lambda f, x0, lo, hi: cma.fmin(f, x0, 1.0 if len(x0) < 8 else 0.5,
                                                     options={"maxfevals": budget, "verbose": -9, "seed": seed,
                                                              "bounds": [list(lo), list(hi)]}), f, x0, lo, hi)
        cma_runs.append((f, time.perf_counter() - t0))
    hits = [f.hit[0] if f.hit else np.inf for f, _ in cma_runs]
    median = float(np.median(hits))
    mid = sorted(range(len(seeds)), key=lambda i: hits[i])[len(seeds) // 2]
    f, wall = cma_runs[mid]
    label = f"CMA-ES (cma), median of seeds {seeds}" if len(seeds) > 1 else f"CMA-ES (cma), seed {seeds[0]}"
    row(label, f.n, 0, None if not np.isfinite(median) else (median, 0, f.hit[1]),
        float(np.median([g.best for g, _ in cma_runs])), wall)
    rows[label]["per_seed_to_target"] = [None if not np.isfinite(h) else h for h in hits]
    result = {"parameters": len(x0), "target": target, "loss_s": t_loss, "value_and_grad_forward_x": t_fwd / t_loss,
              "value_and_grad_reverse_x": t_rev / t_loss, "mode": mode, "budget": budget, "methods": rows}
    if not everything:
        return result

    f = Counted(loss, target, budget)
    t0 = time.perf_counter()
    run_black_box(lambda f, x0, lo, hi: minimize(f, x0, method="Nelder-Mead", options={"maxfev": budget, "xatol": 1e-8,
                                                                                       "fatol": 1e-10}), f, x0, lo, hi)
    row("SciPy Nelder-Mead", f.n, 0, None if f.hit is None else (f.hit[0], 0, f.hit[1]), f.best, time.perf_counter() - t0)

    # the same budget for CMA-ES as the default tuner spent in all: the lower final loss wins
    spent = rows[f"diffforce tune (default: L-BFGS, {mode} mode)"]["loss_equivalents"]
    same = []
    for seed in SEEDS:
        f = Counted(loss, -np.inf, max(int(spent), 1))
        run_black_box(lambda f, x0, lo, hi: cma.fmin(f, x0, 1.0 if len(x0) < 8 else 0.5,
                                                     options={"maxfevals": int(spent), "verbose": -9, "seed": seed,
                                                              "bounds": [list(lo), list(hi)]}), f, x0, lo, hi)
        same.append(f.best)
    return result | {"cma_same_budget_best": {"budget_loss_equivalents": spent, "median_best": float(np.median(same)),
                                              "per_seed": same}}


MEMORY = """
import resource, diffforce as df, jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from diffforce.analysis import losses
long = df.scenario("hybrid_slanted").replace(steps=100_000)
ise = losses.time_average([losses.tracking("force", 0.1)], 100.0)
grad = jax.jit(jax.grad(lambda g: df.rollout(df.with_params(long, kNp=g[0], kNv=g[1]), ise)))
compiled = grad.lower(jnp.array([10.0, 10.0])).compile()
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
jax.block_until_ready(compiled(jnp.array([10.0, 10.0])))
print(before / 1024, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def gradient_memory() -> dict:
    """Peak RSS of a reverse-mode gradient of one 10⁵-step rollout (the carry is stored per step),
    in a fresh process: before (compiled) and after running it."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", MEMORY], capture_output=True, text=True, check=True).stdout.split()
    return {"before_mib": float(out[-2]), "peak_mib": float(out[-1])}


def print_task(name, r):
    print(f"\n{name}: {r['parameters']} parameters, target J <= {r['target']}; loss {r['loss_s'] * 1e3:.2f} ms, "
          f"value and gradient {r['value_and_grad_forward_x']:.1f}x the loss in forward mode, "
          f"{r['value_and_grad_reverse_x']:.1f}x in reverse mode (default: {r['mode']}); budget {r['budget']} calls")
    print("| method | loss calls to target | value-and-grad calls to target | loss-equivalents to target | "
          "wall to target | best J | loss-equivalents in all | wall in all |")
    print("|---|---|---|---|---|---|---|---|")
    for label, m in r["methods"].items():
        t = m["to_target"]
        hit = ("not reached", "-", "-", "-") if t is None else (
            f"{t['loss_calls']:.0f}", f"{t['value_and_grad_calls']}", f"{t['loss_equivalents']:.0f}", f"{t['wall_s']:.2f} s")
        print(f"| {label} | {' | '.join(hit)} | {m['best']:.4f} | {m['loss_equivalents']:.0f} | {m['wall_s']:.2f} s |")
    if "cma_same_budget_best" in r:
        c = r["cma_same_budget_best"]
        print(f"CMA-ES with the default tuner's whole budget ({c['budget_loss_equivalents']:.0f} loss-equivalents): "
              f"median best J = {c['median_best']:.4f} (seeds: {', '.join(f'{v:.4f}' for v in c['per_seed'])})")


def main():
    results = {name: bench_task(name, target) for name, target in TASKS.items()}
    memory = gradient_memory()
    for name, r in results.items():
        print_task(name, r)
    print(f"\nreverse-mode gradient of one 10⁵-step rollout: peak RSS {memory['peak_mib']:.0f} MiB "
          f"(before: {memory['before_mib']:.0f} MiB)")
    out = ROOT / "benchmarks" / "results" / "tuning.json"
    out.parent.mkdir(exist_ok=True)
    _io.write_json(out, {"tasks": results, "gradient_memory": memory, "versions": runs.versions()})


def robot():
    """The Panda wipe (docs/spec.md §12.7): each rollout costs ~10⁴ times the planar one, so one CMA-ES
    seed and a budget of ROBOT_BUDGET calls; compiled programs come from the CLI's cache when there."""
    from diffforce.cli import compilation_cache_dir
    if (cache := compilation_cache_dir()) is not None:
        jax.config.update("jax_compilation_cache_dir", str(cache))
    r = bench_task(ROBOT_TASK, ROBOT_TARGET, budget=ROBOT_BUDGET, seeds=(1,), everything=False)
    out = ROOT / "benchmarks" / "results" / "robot_tuning.json"
    _io.write_json(out, {"tasks": {ROBOT_TASK: r}, "versions": runs.versions()})  # first: 40 min of work
    print_task(ROBOT_TASK, r)


if __name__ == "__main__":
    import sys
    robot() if sys.argv[1:] == ["robot"] else main()
