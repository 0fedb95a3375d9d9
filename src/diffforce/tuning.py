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

from . import _io, config as cfglib, losses, metrics
from .config import ConfigError, take
from .rollouts import rollout
from .scenarios import Scenario, check, get_param, parameter_names, with_params

TERM_KINDS = ("ise", "iae", "itae", "effort", "torque_limit", "settling", "overshoot")
OPTIMIZERS = ("adam", "adamw", "sgd", "rmsprop", "adabelief", "lbfgs")


@dataclass(frozen=True)
class Task:
    """A tuning task: a batch of plants, a loss, and the gains to tune."""

    name: str
    base: Scenario
    batch: dict[str, np.ndarray]  # parameter -> (n_plants,) values, zipped
    terms: tuple[dict, ...]
    aggregate: str
    alpha: float
    gains: tuple[str, ...]
    initial: np.ndarray  # (n_gains,) initial gains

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
        """Loss of one scenario: time-averaged integral terms plus metric terms."""
        integral = [t for t in self.terms if t["kind"] in ("ise", "iae", "itae", "effort", "torque_limit")]
        pieces = [_integrand(t, scn) for t in integral]
        total = rollout(scn, losses.time_average(pieces, scn.dt * scn.steps)) if pieces else 0.0
        for t in self.terms:
            threshold = t.get("threshold", 0.02)
            if t["kind"] == "settling":
                value = metrics.smooth_settling_time(scn, t["channel"], t.get("target"), threshold, t.get("sharpness", 20.0))
                total = total + t.get("weight", 1.0) * value
            elif t["kind"] == "overshoot":  # smooth hinge on the overshoot above its limit [%]
                m = metrics.response_metrics(scn, t["channel"], target=t.get("target"), threshold=threshold)
                total = total + t.get("weight", 1.0) * jax.nn.softplus(m["overshoot"] - t["limit"]) ** 2
        return total

    def loss(self, log_gains):
        per_plant = jax.vmap(self.plant_loss)(self.plants(jnp.exp(log_gains)))
        return losses.aggregate(per_plant, self.aggregate, self.alpha)


def _integrand(t: dict, scn: Scenario):
    if t["kind"] in losses.ERRORS:
        return losses.tracking(t["channel"], t.get("scale", 1.0), t["kind"])
    if t["kind"] == "effort":
        return losses.effort(t["weight"], losses.plant_gravity(scn))
    return losses.torque_limit(t["limit"], t.get("weight", 1.0), t.get("softness", 0.1))


def task_from_config(cfg: dict) -> tuple[Task, dict]:
    """(Task, tuner settings) from a parsed TOML config; ConfigError names a bad key."""
    cfglib.check_keys(cfg, ("task", "scenario", "duration", "dt", "control", "delay", "substeps", "set", "batch", "loss", "tune"), "config")
    base = cfglib.base_scenario(cfg)
    batch_cfg = take(cfg, "batch", dict, {})
    cfglib.check_keys(batch_cfg, parameter_names(base), "[batch]")
    batch = {k: cfglib.values_of(v, f"[batch] {k}") for k, v in batch_cfg.items()}
    if len({len(v) for v in batch.values()}) > 1:
        raise ConfigError("[batch]: all lists must have the same length (plants are zipped, not crossed)")

    loss_cfg = take(cfg, "loss", dict)
    cfglib.check_keys(loss_cfg, ("terms", "aggregate", "alpha"), "[loss]")
    terms = take(loss_cfg, "terms", list, where="[loss]")
    if not terms:
        raise ConfigError("[loss]: key 'terms' must list at least one term")
    for i, term in enumerate(terms):
        where = f"[[loss.terms]] #{i + 1}"
        kind = take(term, "kind", str, where=where)
        if kind not in TERM_KINDS:
            raise ConfigError(f"{where}: key 'kind' = {kind!r} is not one of {', '.join(TERM_KINDS)}")
        if kind in ("ise", "iae", "itae", "settling", "overshoot"):
            channel = take(term, "channel", str, where=where)
            if channel not in metrics.CHANNELS:
                raise ConfigError(f"{where}: key 'channel' = {channel!r} is not one of {', '.join(metrics.CHANNELS)}")
        for key in ("scale", "weight", "limit", "softness", "threshold", "sharpness", "target"):
            if key in term:
                value = take(term, key, float, where=where)
                if not value > 0 and key != "target":
                    raise ConfigError(f"{where}: key {key!r} = {value!r} must be > 0")
        required = {"effort": ("weight",), "torque_limit": ("limit",), "overshoot": ("limit",)}.get(kind, ())
        for key in required:
            take(term, key, float, where=where)
    aggregate = take(loss_cfg, "aggregate", str, "mean", where="[loss]")
    if aggregate not in losses.AGGREGATES:
        raise ConfigError(f"[loss]: key 'aggregate' = {aggregate!r} is not one of {', '.join(losses.AGGREGATES)}")

    tune = take(cfg, "tune", dict)
    cfglib.check_keys(tune, ("gains", "initial", "optimizer", "learning_rate", "steps", "schedule", "bounds",
                             "target", "patience", "checkpoint_every", "optimizer_args"), "[tune]")
    gains = take(tune, "gains", list, where="[tune]")
    allowed = type(base.gains)._fields
    for g in gains:
        if g not in allowed:
            raise ConfigError(f"[tune]: gain {g!r} in key 'gains' is not one of {', '.join(allowed)}")
    initial_cfg = take(tune, "initial", dict, {}, where="[tune]")
    cfglib.check_keys(initial_cfg, gains, "[tune.initial]")
    initial = np.array([take(initial_cfg, g, float, float(get_param(base, g)), "[tune.initial]") for g in gains])
    if np.any(initial <= 0):
        raise ConfigError(f"[tune.initial]: gains must be > 0 (they are tuned as log-gains), got {initial.tolist()}")
    settings = {
        "optimizer": take(tune, "optimizer", str, "adam", "[tune]"),
        "learning_rate": take(tune, "learning_rate", float, 0.05, "[tune]"),
        "steps": take(tune, "steps", int, 300, "[tune]"),
        "schedule": take(tune, "schedule", str, "constant", "[tune]"),
        "bounds": take(tune, "bounds", dict, {}, "[tune]"),
        "target": take(tune, "target", float, None, "[tune]") if "target" in tune else None,
        "patience": take(tune, "patience", int, 0, "[tune]"),
        "checkpoint_every": take(tune, "checkpoint_every", int, 10, "[tune]"),
        "optimizer_args": take(tune, "optimizer_args", dict, {}, "[tune]"),
    }
    if settings["optimizer"] not in OPTIMIZERS:
        raise ConfigError(f"[tune]: key 'optimizer' = {settings['optimizer']!r} is not one of {', '.join(OPTIMIZERS)}")
    if settings["schedule"] not in ("constant", "cosine", "exponential"):
        raise ConfigError(f"[tune]: key 'schedule' = {settings['schedule']!r} must be constant, cosine or exponential")
    if not settings["learning_rate"] > 0 or settings["steps"] < 1 or settings["checkpoint_every"] < 1:
        raise ConfigError("[tune]: 'learning_rate' must be > 0, 'steps' and 'checkpoint_every' >= 1")
    cfglib.check_keys(settings["bounds"], gains, "[tune.bounds]")
    for g, b in settings["bounds"].items():
        if not (isinstance(b, list) and len(b) == 2 and 0 < b[0] < b[1]):
            raise ConfigError(f"[tune.bounds]: key {g!r} = {b!r} must be [lo, hi] with 0 < lo < hi")
    task = Task(take(cfg, "task", str, "task"), base, batch, tuple(terms), aggregate,
                take(loss_cfg, "alpha", float, 0.5, "[loss]"), tuple(gains), initial)
    for plant in _unbatch(task.plants(jnp.asarray(initial))):
        check(plant)
    return task, settings


def _unbatch(batch: Scenario):
    n = jax.tree.leaves(batch)[0].shape[0]
    return [jax.tree.map(lambda x: x[i], batch) for i in range(n)]


def _optimizer(settings) -> optax.GradientTransformation:
    lr, steps = settings["learning_rate"], settings["steps"]
    schedule = {
        "constant": lambda: lr,
        "cosine": lambda: optax.cosine_decay_schedule(lr, steps, alpha=0.05),
        "exponential": lambda: optax.exponential_decay(lr, steps, 0.05),
    }[settings["schedule"]]()
    if settings["optimizer"] == "lbfgs":
        return optax.lbfgs(**settings["optimizer_args"])
    return getattr(optax, settings["optimizer"])(learning_rate=schedule, **settings["optimizer_args"])


def value_and_grad_forward(f):
    """(f(x), ∇f(x)) in one forward-mode pass."""
    def both(x):
        value = f(x)
        return value, value
    jac = jax.jacfwd(both, has_aux=True)
    return lambda x: jac(x)[::-1]


def _config_hash(cfg: dict) -> str:
    return hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]


def versions() -> dict:
    import platform
    return {"jax": jax.__version__, "optax": optax.__version__, "numpy": np.__version__, "python": platform.python_version()}


def tune(cfg: dict, out, steps: int | None = None, resume: bool = False, progress: bool = True) -> dict:
    """Run the tuning task of a config; write DIR/result.json, checkpoints and figures; return the result."""
    task, settings = task_from_config(cfg)
    if steps is not None:
        if steps < 1:
            raise ConfigError(f"--steps={steps!r} must be >= 1")
        settings["steps"] = steps
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    opt = _optimizer(settings)
    lo = np.log([settings["bounds"].get(g, [1e-6, 1e9])[0] for g in task.gains])
    hi = np.log([settings["bounds"].get(g, [1e-6, 1e9])[1] for g in task.gains])
    value_grad = jax.jit(value_and_grad_forward(task.loss))

    @jax.jit
    def propose(theta, state, grad, value, scale):
        if settings["optimizer"] == "lbfgs":
            updates, state = opt.update(grad, state, theta, value=value, grad=grad, value_fn=task.loss)
        else:
            updates, state = opt.update(grad, state, theta)
        return jnp.clip(theta + scale * updates, lo, hi), state

    theta = jnp.log(jnp.asarray(task.initial))
    state = opt.init(theta)
    history, step, scale, rollouts, wall = [], 0, 1.0, 0, 0.0
    ckpt = out / "checkpoint.npz"
    digest = _config_hash({**cfg, "_settings": {k: v for k, v in settings.items() if k != "steps"}})
    if resume and ckpt.exists():
        theta, state, step, scale, rollouts, wall, history = _load_checkpoint(ckpt, state, digest)
    elif resume:
        print(f"no checkpoint in {out}: starting from the initial gains")

    t_start = time.perf_counter() - wall
    value, grad = value_grad(theta)
    rollouts += task.n_plants
    initial_loss = history[0]["loss"] if history else float(value)
    if not history:
        history.append(_record(0, value, theta, scale, task))
    best = min(history, key=lambda h: h["loss"])
    bar = tqdm(total=settings["steps"], initial=step, desc=task.name, disable=not progress, unit="it")
    stop_reason = "steps"
    while step < settings["steps"]:
        candidate, new_state = propose(theta, state, grad, value, scale)
        c_value, c_grad = value_grad(candidate)
        rollouts += task.n_plants
        step += 1
        if not (np.isfinite(float(c_value)) and np.all(np.isfinite(np.asarray(c_grad)))):
            scale *= 0.5  # reject: keep the gains, halve the step
            history.append({**_record(step, value, theta, scale, task), "rejected": True})
            bar.write(f"step {step}: non-finite loss or gradient at gains {np.exp(np.asarray(candidate)).round(4).tolist()}; "
                      f"step rejected, learning rate scaled to {scale:g}")
        else:
            theta, state, value, grad = candidate, new_state, c_value, c_grad
            history.append(_record(step, value, theta, scale, task))
            if history[-1]["loss"] < best["loss"]:
                best = history[-1]
        bar.update(1)
        bar.set_postfix(loss=f"{float(value):.5g}", best=f"{best['loss']:.5g}")
        done = _should_stop(history, best, settings)
        if step % settings["checkpoint_every"] == 0 or done or step == settings["steps"]:
            _save_checkpoint(ckpt, theta, state, step, scale, rollouts, time.perf_counter() - t_start, history, digest)
        if done:
            stop_reason = done
            break
    bar.close()

    final_gains = dict(zip(task.gains, best["gains"]))
    result = {
        "task": task.name,
        "scenario": task.base.name,
        "initial": {"gains": dict(zip(task.gains, task.initial.tolist())), "loss": initial_loss},
        "final": {"gains": final_gains, "loss": best["loss"], "step": best["step"]},
        "stopped": stop_reason,
        "optimizer": {k: settings[k] for k in ("optimizer", "learning_rate", "schedule", "steps")},
        "gradient": "forward mode (jax.jacfwd) of the loss in log-gains",
        "history": history,
        "rollouts": rollouts,
        "evaluations": len(history),
        "wall_s": time.perf_counter() - t_start,
        "versions": versions(),
    }
    _io.write_json(out / "result.json", result)
    from . import plots
    plots.plot_loss_history(history, task.name, out / f"tuning_{task.name}_loss.png")
    plots.plot_tuning_responses(task, jnp.asarray(task.initial), jnp.asarray(best["gains"]), out / f"tuning_{task.name}.png")
    return result


def _record(step, value, theta, scale, task):
    return {"step": step, "loss": float(value), "gains": np.exp(np.asarray(theta)).tolist(), "lr_scale": scale}


def _should_stop(history, best, settings):
    if settings["target"] is not None and best["loss"] <= settings["target"]:
        return "target"
    patience = settings["patience"]
    if patience and history[-1]["step"] - best["step"] >= patience:
        return "patience"
    return None


def _save_checkpoint(path, theta, state, step, scale, rollouts, wall, history, digest):
    leaves = jax.tree.leaves(state)
    arrays = {f"state_{i}": np.asarray(x) for i, x in enumerate(leaves)}
    meta = json.dumps({"step": step, "scale": scale, "rollouts": rollouts, "wall": wall, "history": history, "config": digest})
    import io
    buf = io.BytesIO()
    np.savez(buf, theta=np.asarray(theta), meta=np.array(meta), **arrays)
    _io.atomic_write_bytes(path, buf.getvalue())


def _load_checkpoint(path, state_template, digest):
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        if meta["config"] != digest:
            raise ConfigError(f"{path} was written for another config or settings; remove it or run without --resume")
        leaves, treedef = jax.tree.flatten(state_template)
        state = jax.tree.unflatten(treedef, [jnp.asarray(data[f"state_{i}"], dtype=l.dtype) for i, l in enumerate(leaves)])
        theta = jnp.asarray(data["theta"])
    return theta, state, meta["step"], meta["scale"], meta["rollouts"], meta["wall"], meta["history"]
