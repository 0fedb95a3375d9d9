"""Gain tuning by gradient descent through the rollout, with optax (issue: auto-tuning).

Gains are optimised as log-gains (so they stay positive), optionally clipped to bounds. The gradient
is taken in forward mode (`jax.jacfwd`): for a handful of gains it costs ~4× the loss on this CPU,
against ~17× for reverse mode through the scan (benchmarks/bench_gradients.py).
"""
import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from . import _io, config as cfglib, losses, metrics, optimize, schema, stability
from .config import ConfigError
from .rollouts import combine, rollout
from .scenarios import Scenario, check, get_param, knot_names, parameter_names, with_params

INTEGRAL_KINDS = ("ise", "iae", "itae", "effort", "torque_limit")  # time averages, summed in one reducer
METRIC_KINDS = ("settling", "overshoot")  # measured against y_final: the last sample unless a target is given


@dataclass(frozen=True)
class Task:
    """A tuning task: a batch of plants, a loss, and the gains to tune."""

    name: str
    base: Scenario
    batch: dict[str, np.ndarray]  # parameter -> (n_plants,) values, zipped
    terms: tuple[dict, ...]
    aggregate: str
    alpha: float
    gains: tuple[str, ...]  # the tuned parameters: gains, and B-spline coefficients of references
    initial: np.ndarray  # (n_gains,) initial values

    @property
    def log_scaled(self) -> np.ndarray:
        """Which parameters are tuned as logarithms (gains: positive) rather than as themselves
        (B-spline coefficients, which take either sign)."""
        knots = set(knot_names(self.base))
        return np.array([g not in knots for g in self.gains])

    def decode(self, theta):
        """Parameter values from the decision variables (log-gains, coefficients as they are)."""
        return jnp.where(self.log_scaled, jnp.exp(theta), theta)

    def encode(self, values) -> np.ndarray:
        return np.where(self.log_scaled, np.log(np.where(self.log_scaled, values, 1.0)), values)

    @property
    def passes(self) -> int:
        """Rollouts of each plant per loss evaluation (see plant_loss)."""
        rolled = any(t["kind"] != "pole_limit" for t in self.terms)
        return int(rolled) + any(t["kind"] in METRIC_KINDS and t.get("target") is None for t in self.terms)

    @property
    def n_plants(self) -> int:
        return len(next(iter(self.batch.values()))) if self.batch else 1

    def plants(self, gains) -> Scenario:
        """The batch of scenarios (leading axis n_plants) for gains: (n_gains,).

        The batch varies the plant only: the controller's model keeps the base scenario's values
        unless the batch names `<parameter>_model` too.
        """
        values = {k: jnp.asarray(v) for k, v in self.batch.items()}
        names = parameter_names(self.base)
        for key in self.batch:
            if f"{key}_model" in names and f"{key}_model" not in values:
                values[f"{key}_model"] = jnp.full(len(self.batch[key]), get_param(self.base, f"{key}_model"))
        make = lambda vals: with_params(self.base, **dict(zip(self.gains, gains)), **vals)
        return jax.vmap(make)(values) if values else jax.tree.map(lambda x: x[None], make({}))

    def plant_loss(self, scn: Scenario):
        """Loss of one scenario, in at most two rollouts: a first one for the final values that
        metric terms without a target need (their band is around the last sample), then one that
        reduces every term side by side."""
        untargeted = {t["channel"] for t in self.terms if t["kind"] in METRIC_KINDS and t.get("target") is None}
        finals = rollout(scn, combine(**{c: metrics.final_value(c) for c in untargeted})) if untargeted else {}
        integral = [_integrand(t, scn) for t in self.terms if t["kind"] in INTEGRAL_KINDS]
        reducers = {"integral": losses.time_average(integral, scn.dt * scn.steps)} if integral else {}
        for i, t in enumerate(self.terms):
            target = t.get("target", finals.get(t.get("channel")))
            threshold = t.get("threshold", 0.02)
            if t["kind"] == "peak":
                reducers[f"term{i}"] = losses.smooth_peak(t["channel"], t.get("sharpness", 10.0))
            elif t["kind"] == "settling":
                reducers[f"term{i}"] = metrics.smooth_settling(t["channel"], target, threshold, t.get("sharpness", 20.0))
            elif t["kind"] == "overshoot":
                reducers[f"term{i}"] = metrics.step_metrics(t["channel"], metrics.spec(target, threshold, like=scn.q0))
        reduced = rollout(scn, combine(**reducers)) if reducers else {}
        total = reduced.get("integral", 0.0)
        for i, t in enumerate(self.terms):
            weight = t.get("weight", 1.0)
            if t["kind"] in ("peak", "settling"):
                total = total + weight * reduced[f"term{i}"]
            elif t["kind"] == "overshoot":  # smooth hinge on the overshoot above its limit [%]
                total = total + weight * jax.nn.softplus(reduced[f"term{i}"]["overshoot"] - t["limit"]) ** 2
            elif t["kind"] == "pole_limit":  # stable by construction: the linearisation, not a rollout
                m = stability.margin(scn)
                value = m.get("spectral_abscissa", m.get("spectral_radius"))
                soft = t.get("softness", 0.05)
                total = total + weight * (soft * jax.nn.softplus((value - t["limit"]) / soft)) ** 2
        return total

    def loss(self, theta):
        per_plant = jax.vmap(self.plant_loss)(self.plants(self.decode(theta)))
        return losses.aggregate(per_plant, self.aggregate, self.alpha)


def _integrand(t: dict, scn: Scenario):
    if t["kind"] in losses.ERRORS:
        term, weight = losses.tracking(t["channel"], t.get("scale", 1.0), t["kind"]), t.get("weight", 1.0)
        return term if weight == 1.0 else (lambda s: weight * term(s))
    if t["kind"] == "effort":
        return losses.effort(t["weight"], losses.plant_gravity(scn))
    return losses.torque_limit(t["limit"], t.get("weight", 1.0), t.get("softness", 0.1))


def task_from_config(cfg: dict) -> tuple[Task, dict]:
    """(Task, tuner settings) from a parsed TOML config; ConfigError names a bad key, its value and the rule."""
    c = schema.decode(cfg, schema.TuneConfig)
    base = cfglib.base_scenario(c)
    cfglib.check_keys(c.batch, parameter_names(base), "[batch]")
    batch = {k: cfglib.values_of(v, f"[batch] {k}") for k, v in c.batch.items()}
    if len({len(v) for v in batch.values()}) > 1:
        raise ConfigError("[batch]: all lists must have the same length (plants are zipped, not crossed)")

    tune = c.tune
    gains = _expand(tune.gains, base)
    cfglib.check_keys(tune.initial, gains, "[tune.initial]")
    initial = np.array([tune.initial.get(g, float(get_param(base, g))) for g in gains])
    knots = set(knot_names(base))
    if any(v <= 0 for g, v in zip(gains, initial) if g not in knots):
        raise ConfigError(f"[tune.initial]: gains must be > 0 (they are tuned as log-gains), got {initial.tolist()}")
    first_order = tune.optimizer != "lbfgs"
    if not first_order:
        for key in ("learning_rate", "schedule"):
            if getattr(tune, key) is not None:
                raise ConfigError(f"[tune]: key {key!r} applies to first-order optimizers; lbfgs chooses its steps "
                                  "by line search (remove the key, or pick e.g. optimizer = \"adam\")")
    settings = {
        "optimizer": tune.optimizer,
        "learning_rate": 0.05 if tune.learning_rate is None else tune.learning_rate,
        "steps": tune.steps,
        "schedule": tune.schedule or "constant",
        "bounds": {k: list(v) for k, v in tune.bounds.items()},
        "target": tune.target,
        "patience": tune.patience,
        "checkpoint_every": tune.checkpoint_every,
        "optimizer_args": tune.optimizer_args,
        "gradient": tune.gradient,
        "gtol": tune.gtol,
        # relative decrease of the loss over `window` accepted steps below which a run has converged
        "rtol": (0.0 if first_order else 1e-4) if tune.rtol is None else tune.rtol,
        "window": tune.window,
    }
    _check_optimizer_args(tune.optimizer, settings["optimizer_args"])
    cfglib.check_keys(settings["bounds"], gains, "[tune.bounds]")
    for g, b in settings["bounds"].items():
        if not ((g in knots or 0 < b[0]) and b[0] < b[1] and all(np.isfinite(b))):
            rule = "lo < hi" if g in knots else "0 < lo < hi (gains are positive)"
            raise ConfigError(f"[tune.bounds]: key {g!r} = {b!r} must be [lo, hi] of finite numbers with {rule}")
    task = Task(c.task, base, batch, tuple(schema.as_dict(t) for t in c.loss.terms), c.loss.aggregate, c.loss.alpha,
                tuple(gains), initial)
    for plant in _unbatch(task.plants(jnp.asarray(initial))):
        check(plant)
    return task, settings


def _expand(names: list, base: Scenario) -> list[str]:
    """The tuned parameters: gain names and knot names, where "f_d_knot_*" stands for all of them."""
    allowed = [*type(base.gains)._fields, *knot_names(base)]
    out = []
    for g in names:
        if not isinstance(g, str):
            raise ConfigError(f"[tune]: {g!r} in key 'gains' must be a name (string)")
        matches = [a for a in allowed if a.startswith(g[:-1])] if g.endswith("*") else [g] if g in allowed else []
        if not matches:
            raise ConfigError(f"[tune]: gain {g!r} in key 'gains' is not one of {', '.join(allowed)}")
        out += matches
    if not out:
        raise ConfigError("[tune]: key 'gains' must name at least one parameter to tune")
    if len(set(out)) != len(out):
        dup = next(g for g in out if out.count(g) > 1)
        raise ConfigError(f"[tune]: {dup!r} appears more than once in key 'gains'")
    return out


def _check_optimizer_args(optimizer: str, args: dict) -> None:
    import inspect
    if optimizer == "lbfgs":
        allowed = {"memory": int, "c1": float, "max_backtracks": int}
    else:
        params = inspect.signature(getattr(optax, optimizer)).parameters
        allowed = {k: object for k in params if k != "learning_rate"}
    cfglib.check_keys(args, list(allowed), "[tune.optimizer_args]")
    for key, value in args.items():
        if allowed[key] is int and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ConfigError(f"[tune.optimizer_args]: key {key!r} = {value!r} must be a positive integer")
        if allowed[key] is float and not (isinstance(value, int | float) and 0 < value < 1):
            raise ConfigError(f"[tune.optimizer_args]: key {key!r} = {value!r} must be a number in (0, 1)")


def _unbatch(batch: Scenario):
    n = jax.tree.leaves(batch)[0].shape[0]
    return [jax.tree.map(lambda x: x[i], batch) for i in range(n)]


DEFAULT_BOUNDS = {True: [1e-6, 1e9], False: [-1e6, 1e6]}  # log-scaled gains, coefficients
# Measured (benchmarks/bench_tuning.py, 2-core CPU, loop as one kernel): value and gradient cost
# 3.1-3.6x the loss in forward mode and 3.3-3.7x in reverse mode for 2 parameters, 7.2x and 3.0x
# for the canonical task's 4; reverse mode's cost does not grow with the number of parameters.
FORWARD_MAX_PARAMETERS = 2


def gradient_mode(mode: str, n_parameters: int) -> str:
    if mode == "auto":
        return "forward" if n_parameters <= FORWARD_MAX_PARAMETERS else "reverse"
    return mode


def value_and_grad_forward(f):
    """(f(x), ∇f(x)) in one forward-mode pass."""
    def both(x):
        value = f(x)
        return value, value
    jac = jax.jacfwd(both, has_aux=True)
    return lambda x: jac(x)[::-1]


def value_and_grad(f, mode: str):
    """jit of (f(x), ∇f(x)) in "forward" or "reverse" mode, named for the compile log."""
    both = value_and_grad_forward(f) if mode == "forward" else jax.value_and_grad(f)

    def tuning_value_and_grad(x):
        return both(x)
    return jax.jit(tuning_value_and_grad)


def _optimizer(settings, lo, hi):
    if settings["optimizer"] == "lbfgs":
        return optimize.Lbfgs(lo, hi, **settings["optimizer_args"])
    lr, steps = settings["learning_rate"], settings["steps"]
    schedule = {
        "constant": lambda: lr,
        "cosine": lambda: optax.cosine_decay_schedule(lr, steps, alpha=0.05),
        "exponential": lambda: optax.exponential_decay(lr, steps, 0.05),
    }[settings["schedule"]]()
    transformation = getattr(optax, settings["optimizer"])(learning_rate=schedule, **settings["optimizer_args"])
    return optimize.FirstOrder(transformation, lo, hi)


def _config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def versions() -> dict:
    import platform
    return {"jax": jax.__version__, "optax": optax.__version__, "numpy": np.__version__, "python": platform.python_version()}


def tune(cfg: dict, out, steps: int | None = None, resume: bool = False, progress: bool = True) -> dict:
    """Run the tuning task of a config; write DIR/result.json, checkpoints and figures; return the result.

    `steps` caps the evaluations of value and gradient (each iteration of a first-order optimiser
    is one; L-BFGS spends one per line-search trial).
    """
    task, settings = task_from_config(cfg)
    if steps is not None:
        if steps < 1:
            raise ConfigError(f"--steps={steps!r} must be >= 1")
        settings["steps"] = steps
    with _io.owned(out):
        return _tune(task, settings, cfg, Path(out), resume, progress)


def _tune(task: Task, settings: dict, cfg: dict, out: Path, resume: bool, progress: bool) -> dict:
    ckpt, result_path = out / "checkpoint.json", out / "result.json"
    if not resume and (ckpt.exists() or result_path.exists()):
        raise ConfigError(f"{out} holds a tuning run already: pass --resume to continue it, or choose another --out")
    box = np.array([settings["bounds"].get(g, DEFAULT_BOUNDS[bool(log)]) for g, log in zip(task.gains, task.log_scaled)])
    lo, hi = task.encode(box[:, 0]), task.encode(box[:, 1])
    opt = _optimizer(settings, lo, hi)
    mode = gradient_mode(settings["gradient"], len(task.gains))
    digest = _config_hash({**cfg, "_settings": {k: v for k, v in settings.items() if k != "steps"}})
    state = opt.init(task.encode(task.initial))
    counts = {"loss": 0, "value_and_grad_forward": 0, "value_and_grad_reverse": 0, "jacobian": 0, "rollouts": 0}
    history, wall = [], 0.0
    if resume and ckpt.exists():
        state, counts, history, wall = _load_checkpoint(ckpt, state, digest)
    elif resume:
        print(f"no checkpoint in {out}: starting from the initial gains")

    t0 = time.perf_counter()
    evaluate = value_and_grad(task.loss, mode).lower(jnp.asarray(opt.ask(state))).compile()
    compile_s = time.perf_counter() - t0
    t_start = time.perf_counter() - wall
    best = min(history, key=lambda h: h["loss"]) if history else None
    bar = tqdm(total=settings["steps"], initial=len(history), desc=task.name, disable=not progress, unit="eval")
    stop_reason = _should_stop(history, state, opt, settings) if history else None
    while stop_reason is None and len(history) < settings["steps"]:
        x = opt.ask(state)
        value, grad = (np.asarray(v) for v in evaluate(jnp.asarray(x)))
        counts[f"value_and_grad_{mode}"] += 1
        counts["rollouts"] += task.n_plants * task.passes
        state, accepted = opt.tell(state, value, grad)
        history.append({"evaluation": len(history) + 1, "loss": float(value), "gains": np.asarray(task.decode(x)).tolist(),
                        "accepted": accepted})
        if not np.isfinite(value) or not np.all(np.isfinite(grad)):
            history[-1]["rejected"] = "non-finite loss or gradient"
            bar.write(f"evaluation {len(history)}: non-finite loss or gradient at {np.asarray(task.decode(x)).round(4).tolist()}; rejected")
        elif best is None or value < best["loss"]:
            best = history[-1]
        stop_reason = _should_stop(history, state, opt, settings)
        bar.update(1)
        bar.set_postfix(loss=f"{float(value):.5g}", best=f"{best['loss']:.5g}")
        if len(history) % settings["checkpoint_every"] == 0 or stop_reason or len(history) == settings["steps"]:
            _save_checkpoint(ckpt, state, counts, history, time.perf_counter() - t_start, digest)
    bar.close()

    result = {
        "task": task.name,
        "scenario": task.base.name,
        "initial": {"gains": dict(zip(task.gains, task.initial.tolist())), "loss": history[0]["loss"]},
        "final": {"gains": dict(zip(task.gains, best["gains"])), "loss": best["loss"], "evaluation": best["evaluation"]},
        "stopped": stop_reason or "steps",
        "optimizer": {k: settings[k] for k in ("optimizer", "steps", "gtol", "rtol", "window")}
                     | ({"learning_rate": settings["learning_rate"], "schedule": settings["schedule"]}
                        if settings["optimizer"] != "lbfgs" else {}),
        "gradient": f"{mode} mode of the loss in log-gains",
        "counts": counts,
        "rollouts": counts["rollouts"],
        "rollouts_per_evaluation": {"plants": task.n_plants, "passes": task.passes},
        "evaluations": len(history),
        "history": history,
        "compile_s": compile_s,
        "wall_s": time.perf_counter() - t_start,
        "versions": versions(),
    }
    _io.write_json(result_path, result)
    from . import plots
    plots.plot_loss_history(history, task.name, out / f"tuning_{task.name}_loss.png")
    plots.plot_tuning_responses(task, jnp.asarray(task.initial), jnp.asarray(best["gains"]), out / f"tuning_{task.name}.png")
    return result


def _should_stop(history, state, opt, settings) -> str | None:
    """Why to stop after the latest evaluation, or None."""
    finite = [h for h in history if "rejected" not in h]
    best = min((h["loss"] for h in finite), default=np.inf)
    if settings["target"] is not None and best <= settings["target"]:
        return "target"
    if opt.converged(state):
        return "line search found no decrease (converged to rounding)"
    x, f, g = opt.current(state)
    if x is not None and optimize.projected_gradient_norm(x, g, opt.lo, opt.hi) <= settings["gtol"]:
        return "gradient"
    accepted = [h["loss"] for h in finite if h["accepted"]]
    w = settings["window"]
    if settings["rtol"] and len(accepted) > w and accepted[-w - 1] - accepted[-1] <= settings["rtol"] * abs(accepted[-1]):
        return "converged"
    patience = settings["patience"]
    if patience and finite:
        best_at = min(finite, key=lambda h: h["loss"])["evaluation"]
        if history[-1]["evaluation"] - best_at >= patience:
            return "patience"
    return None


def _save_checkpoint(path, state, counts, history, wall, digest):
    _io.write_json(path, {"config": digest, "state": optimize.to_json(state), "counts": counts, "history": history, "wall": wall})


def _load_checkpoint(path, template, digest):
    try:
        data = json.loads(Path(path).read_text())
        if data["config"] != digest:
            raise ConfigError(f"{path} was written for another config or settings: run without --resume into another --out")
        return optimize.from_json(data["state"], template), data["counts"], data["history"], data["wall"]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, UnicodeDecodeError) as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(f"{path} is damaged ({type(err).__name__}: {err}); remove it to start again") from None
