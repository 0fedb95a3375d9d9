"""Tuning efficiency (docs/spec.md §5, §8; docs/tuning.md): every method on the same loss, decision
variables, start and bounds, every evaluation counted, in one run.

Methods: `diffforce tune` with the config's defaults (L-BFGS on the exact gradient, CMA-ES where
the gradient fails: optimize.Hybrid), CMA-ES (`cma`, sigma0 = 0.5, two seeds), SciPy's Nelder-Mead,
and SciPy's L-BFGS-B on the project's gradient. Cost in loss-equivalents: loss calls + value-and-
gradient calls × their measured cost relative to a loss call (timed here). For each method: the
best J within the budget (BUDGET loss-equivalents), the best J in all it spent, and whether its best
gains are stable on every training plant (margins.plant_margins). The planar tasks also count the
value-and-gradient evaluations `diffforce tune` takes to reach their target J.

Run: python benchmarks/bench_tuning.py            (the planar tasks and the robots: an hour on 2 cores)
     python benchmarks/bench_tuning.py --small    (the planar tasks on a small budget: CI runs it)
     python benchmarks/bench_tuning.py NAME ...   (only these configs of tuning/)
Writes benchmarks/results/tuning.json (--small: tuning_small.json), from which `python
docs/generate.py` makes docs/tuning.md's table.
"""
import argparse
import json
import tempfile
import time
from pathlib import Path

import diffforce  # noqa: F401  (first: it configures XLA before JAX starts its backend)

diffforce.configure()
import cma  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from diffforce import _io  # noqa: E402
from diffforce.studies import runs  # noqa: E402
from diffforce.studies.config import reader as config  # noqa: E402
from diffforce.studies.tuning import loop as tuning  # noqa: E402
from diffforce.studies.tuning import margins

ROOT = Path(__file__).resolve().parents[1]
PLANAR = {"hybrid_slanted_robust": 0.03, "stiffness_impact": 6.40}  # config -> target J
ROBOTS = ("panda_press_robust", "panda_wipe_robust", "panda_press_franka_sensed")
BUDGET = 300  # loss-equivalents each method is judged at
SEEDS = (1, 2)
SIGMA0 = 0.5


class Counted:
    """A loss (or value and gradient) as a black box: every call's loss-equivalent cost and the
    best J so far recorded, stopped once `budget` loss-equivalents are spent."""

    def __init__(self, f, budget, cost=1.0, with_grad=False):
        self.f, self.budget, self.cost, self.with_grad = f, budget, cost, with_grad
        self.spent, self.trace, self.best, self.x = 0.0, [], np.inf, None

    def __call__(self, x):
        if self.spent + self.cost > self.budget + 1e-9:
            raise StopIteration
        out = self.f(jnp.asarray(x))
        value = float(out[0] if self.with_grad else out)
        self.spent += self.cost
        if np.isfinite(value) and value < self.best:
            self.best, self.x = value, np.asarray(x, float).copy()
        self.trace.append((self.spent, self.best))
        bad = not np.isfinite(value)
        value = 1e6 if bad else value
        return (value, np.zeros_like(x) if bad else np.asarray(out[1])) if self.with_grad else value


def run(method, f: Counted, x0, lo, hi) -> Counted:
    try:
        method(f, x0, lo, hi)
    except StopIteration:
        pass
    return f


def fastest_time(fn, x, repeats):
    """The fastest of `repeats` timed calls [s] (after one to compile): the least disturbed by other
    work on the machine, so that the loss-equivalents a value and gradient costs are not inflated
    by a neighbour (a ratio of medians measured under load read 34 for a true 10)."""
    jax.block_until_ready(fn(x))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        times.append(time.perf_counter() - t0)
    return float(np.min(times))


def best_within(trace, budget: float) -> float:
    """The best J among the calls made within `budget` loss-equivalents (trace: (spent, best) pairs)."""
    return min((b for spent, b in trace if spent <= budget + 1e-9), default=np.inf)


def tune_trace(result, ratio: float) -> list:
    """(loss-equivalents spent, best J so far) after each of a tune's evaluations: value-and-gradient
    calls at `ratio`, loss calls (CMA-ES phases and slope checks, history's loss_calls) at 1."""
    out, vg, best = [], 0, np.inf
    for h in result.history:
        vg += h.get("kind") != "search"
        if np.isfinite(h["loss"]):
            best = min(best, h["loss"])
        out.append((h["loss_calls"] + vg * ratio, best))
    return out


def bench(name: str, budget: float, seeds, target: float | None = None, stability: bool = True) -> dict:
    cfg = config.load(ROOT / "tuning" / f"{name}.toml")
    task, settings = tuning.task_and_settings(cfg)
    x0 = task.encode(task.initial)
    lo, hi = tuning.decision_box(task, settings)
    mode = tuning.gradient_mode(settings.gradient, len(task.gains))
    loss = jax.jit(task.loss)
    vg = jax.jit(tuning.value_and_grad_forward(task.loss) if mode == "forward" else jax.value_and_grad(task.loss))
    repeats = 10 if task.base.steps * task.n_plants < 10**5 else 3
    t_loss, t_vg = fastest_time(loss, jnp.asarray(x0), repeats), fastest_time(vg, jnp.asarray(x0), repeats)
    ratio = t_vg / t_loss
    rows = {}

    def row(label, trace, best, x, wall, **extra):
        rows[label] = {"best_within_budget": best_within(trace, budget), "best": best,
                       "loss_equivalents": trace[-1][0] if trace else 0.0, "wall_s": wall, "x": None if x is None else x.tolist(),
                       **extra}

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = tuning.tune(cfg, tmp, progress=False, stability=False)  # the search; the report apart
        wall = time.perf_counter() - t0 - result.compile_s
    trace = tune_trace(result, ratio)
    hit = next((h["evaluation"] for h in result.history if target is not None and h["loss"] <= target), None)
    row("diffforce tune (defaults)", trace, result.final.loss, task.encode(result.final_values), wall,
        stopped=result.stopped, evaluations_to_target=hit, value_and_grad_calls=sum(
            result.counts[k] for k in ("value_and_grad_forward", "value_and_grad_reverse")), loss_calls=result.counts["loss"])

    per_seed = []
    for seed in seeds:
        f, t0 = Counted(loss, budget), time.perf_counter()
        run(lambda f, x0, lo, hi: cma.fmin(f, x0, SIGMA0, options={"maxfevals": budget, "verbose": -9, "seed": seed,
                                                                   "verb_log": 0, "bounds": [list(lo), list(hi)]}), f, x0, lo, hi)
        per_seed.append((f, time.perf_counter() - t0))
        row(f"CMA-ES (cma, sigma0 {SIGMA0}), seed {seed}", f.trace, f.best, f.x, per_seed[-1][1])
    cma_median = float(np.median([f.best for f, _ in per_seed]))

    f, t0 = Counted(loss, budget), time.perf_counter()
    run(lambda f, x0, lo, hi: minimize(f, x0, method="Nelder-Mead", options={"maxfev": budget, "xatol": 1e-8, "fatol": 1e-10}),
        f, x0, lo, hi)
    row("SciPy Nelder-Mead", f.trace, f.best, f.x, time.perf_counter() - t0)

    f, t0 = Counted(vg, budget, cost=ratio, with_grad=True), time.perf_counter()
    run(lambda f, x0, lo, hi: minimize(f, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo, hi)),
                                       options={"maxfun": int(budget / ratio) + 1}), f, x0, lo, hi)
    row(f"SciPy L-BFGS-B on the {mode}-mode gradient", f.trace, f.best, f.x, time.perf_counter() - t0)

    if stability:  # the margin of each method's best gains on every training plant
        for r in rows.values():
            if r["x"] is not None:
                plants, _ = margins.plant_margins(task, task.decode(jnp.asarray(r["x"])))
                r["stable_on_every_plant"] = all(p["stable"] is True for p in plants)
    mine = rows["diffforce tune (defaults)"]
    return {"parameters": len(x0), "plants": task.n_plants, "steps": task.base.steps, "mode": mode, "loss_s": t_loss,
            "value_and_grad_x": ratio, "budget": budget, "target": target, "cma_median_within_budget": cma_median,
            "tune_meets_cma_median": bool(mine["best_within_budget"] <= cma_median), "methods": rows}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="configs of tuning/ (default: the planar tasks and the robots)")
    p.add_argument("--small", action="store_true", help="the planar tasks, one seed, budget 60, no stability")
    p.add_argument("--out", type=Path, help="the results' file (default: benchmarks/results/tuning.json, or "
                   "tuning_small.json with --small)")
    args = p.parse_args(argv)
    if args.small:
        plan = {name: dict(budget=60, seeds=SEEDS[:1], target=t, stability=False) for name, t in PLANAR.items()}
    else:
        names = args.names or [*PLANAR, *ROBOTS]
        plan = {name: dict(budget=BUDGET, seeds=SEEDS, target=PLANAR.get(name)) for name in names}
    out = args.out or ROOT / "benchmarks" / "results" / ("tuning_small.json" if args.small else "tuning.json")
    done = {}
    if not args.small and out.exists():  # a robot task is minutes: finished ones are kept across runs
        done = json.loads(out.read_text()).get("tasks", {})
    for name, kw in plan.items():
        done[name] = bench(name, **kw)
        if done[name]["target"] is not None and done[name]["methods"]["diffforce tune (defaults)"]["evaluations_to_target"] is None:
            print(f"{name}: diffforce tune did not reach the target J <= {done[name]['target']:g}")
        out.parent.mkdir(exist_ok=True)
        _io.write_json(out, {"tasks": done, "versions": runs.versions()})  # after each task: nothing finished is lost
        r = done[name]
        print(f"{name}: CMA-ES median within {r['budget']:g} loss-equivalents J = {r['cma_median_within_budget']:.5g}; "
              + "; ".join(f"{label}: {m['best_within_budget']:.5g}" for label, m in r["methods"].items()), flush=True)
    print("docs/tuning.md's table: python docs/generate.py")


if __name__ == "__main__":
    main()
