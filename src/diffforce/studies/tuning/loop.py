"""The tuning loop: an optimiser (projected L-BFGS, or optax) around one compiled value-and-gradient
function of a Task's loss, with stopping rules, counted evaluations and resumable checkpoints.

`tune` returns a `TuneResult` (and, given a folder, writes result.json and checkpoints as it goes);
drawing it is the command line's business (plots.py).
"""
import dataclasses
import functools
import threading
import time
from pathlib import Path
from typing import Generic, NamedTuple, TypeVar

import jax
import jax.numpy as jnp
import msgspec
import numpy as np
import optax
from tqdm import tqdm

from diffforce import _io, program_store
from diffforce.errors import ConfigError, InputError
from diffforce.progress import phase, terminal
from diffforce.simulation.parameters import get_param, knot_names, table
from diffforce.simulation.validation import check_plants
from diffforce.studies import budget, records, runs
from diffforce.studies.config import reader, schema
from diffforce.studies.tuning import gradcheck, margins, optimize
from diffforce.studies.tuning.task import Task, task_from_config

DEFAULT_BOUNDS = {True: [1e-6, 1e9], False: [-1e6, 1e6]}  # log-scaled gains, coefficients
# Measured (benchmarks/bench_tuning.py, 2-core CPU, loop as one kernel): value and gradient cost
# 3.1-3.6x the loss in forward and 3.3-3.7x in reverse mode for 2 parameters, about the same for the
# canonical task's 4, and 28-32x against 4.0-4.2x for 16: reverse mode's cost does not grow with them.
FORWARD_MAX_PARAMETERS = 2


def task_and_settings(cfg: dict) -> tuple[Task, schema.TunerSettings]:
    """(Task, the tuner's settings) of a parsed TOML config; ConfigError names a bad key, its value and the rule."""
    task, decoded = task_from_config(cfg)
    return task, settings_from_config(decoded, task)


def settings_from_config(c: schema.TuneConfig, task: Task) -> schema.TunerSettings:
    """The tuner's settings from a decoded config ([tune]), checked against the task and with every
    default filled in (schema.TunerSettings.resolved): optimiser, stopping rules, bounds."""
    tune, gains, knots = c.tune, task.gains, set(knot_names(task.base))
    if not tune.first_order:
        for key in ("learning_rate", "schedule"):
            if getattr(tune, key) is not None:
                raise ConfigError(f"[tune]: key {key!r} applies to first-order optimizers; lbfgs chooses its steps "
                                  "by line search (remove the key, or pick e.g. optimizer = \"adam\")")
    settings = tune.resolved()
    _check_optimizer_args(settings.optimizer, settings.optimizer_args)
    reader.check_keys(settings.bounds, gains, "[tune.bounds]")
    for g, b in settings.bounds.items():
        if not ((g in knots or 0 < b[0]) and b[0] < b[1] and all(np.isfinite(b))):
            rule = "lo < hi" if g in knots else "0 < lo < hi (gains are positive)"
            raise ConfigError(f"[tune.bounds]: key {g!r} = {list(b)!r} must be [lo, hi] of finite numbers with {rule}")
        start = float(task.initial[gains.index(g)])
        if not b[0] <= start <= b[1]:
            raise ConfigError(f"[tune.initial]: {g} = {start:g} is outside [tune.bounds] {g} = {list(b)!r}: "
                              "start inside the bounds")
    return settings


def _check_optimizer_args(optimizer: str, args: dict) -> None:
    import inspect
    if optimizer == "lbfgs":
        allowed = {"memory": int, "c1": float, "max_backtracks": int, "max_step": "positive"}
    else:
        params = inspect.signature(getattr(optax, optimizer)).parameters
        allowed = {k: object for k in params if k != "learning_rate"}
    reader.check_keys(args, list(allowed), "[tune.optimizer_args]")
    for key, value in args.items():
        if allowed[key] is int and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise ConfigError(f"[tune.optimizer_args]: key {key!r} = {value!r} must be a positive integer")
        if allowed[key] is float and not (isinstance(value, int | float) and 0 < value < 1):
            raise ConfigError(f"[tune.optimizer_args]: key {key!r} = {value!r} must be a number in (0, 1)")
        if allowed[key] == "positive" and not (isinstance(value, int | float) and not isinstance(value, bool)
                                               and 0 < value < float("inf")):
            raise ConfigError(f"[tune.optimizer_args]: key {key!r} = {value!r} must be a positive finite number")


def decision_box(task: Task, settings: schema.TunerSettings) -> tuple[np.ndarray, np.ndarray]:
    """The bounds [lo, hi] of the decision variables (log-gains, coefficients) the tuner searches."""
    box = np.array([settings.bounds.get(g, DEFAULT_BOUNDS[bool(log)]) for g, log in zip(task.gains, task.log_scaled)])
    return task.encode(box[:, 0]), task.encode(box[:, 1])


def gradient_mode(mode: str, n_parameters: int) -> str:
    if mode == "auto":
        return "forward" if n_parameters <= FORWARD_MAX_PARAMETERS else "reverse"
    return mode


def value_and_grad_forward(f):
    """(f(x, *args), ∇ₓf(x, *args)) in one forward-mode pass."""
    def both(x, *args):
        value = f(x, *args)
        return value, value
    jac = jax.jacfwd(both, has_aux=True)
    return lambda x, *args: jac(x, *args)[::-1]


@functools.partial(jax.jit, static_argnames=("task", "mode"))
def tuning_value_and_grad(x, data, task: program_store.Static, mode: str):
    """(the loss, its gradient in x) of the task whose structure is `task` (Task.structure) at the
    task's values `data` (Task.data: arguments, not constants of the program), in "forward" or
    "reverse" mode: one top-level function, so its program is kept traced (`program_store`)."""
    f = task.value.loss_of
    both = value_and_grad_forward(f) if mode == "forward" else jax.value_and_grad(f)
    return both(x, data)


@functools.partial(jax.jit, static_argnames=("task",))
def tuning_value(x, data, task: program_store.Static):
    """The loss alone (tuning_value_and_grad's value): CMA-ES phases and gradient checks."""
    return task.value.loss_of(x, data)


class Evaluator:
    """The task's compiled value and gradient, and its value alone (compiled when first asked),
    each call counted with its rollouts and timed (TuneResult.loss_equivalents)."""

    def __init__(self, task: Task, data, mode: str, x0, counts: dict):
        self.task, self.data, self.mode, self.counts = task, data, mode, counts
        self.static = program_store.Static(task.structure)
        self.seconds = {"loss": 0.0, "value_and_grad": 0.0}
        self.calls = {"loss": 0, "value_and_grad": 0}
        self._both = program_store.compiled(tuning_value_and_grad, (jnp.asarray(x0), data),
                                            dict(task=self.static, mode=mode))
        self._value = None
        self.compile_s = 0.0  # spent compiling the value alone, once the tuning had begun

    def _count(self, kind: str, key: str, t0: float) -> None:
        self.counts[key] += 1
        self.counts["rollouts"] += self.task.n_plants * self.task.passes
        self.seconds[kind] += time.perf_counter() - t0
        self.calls[kind] += 1

    def both(self, x, count: bool = True) -> tuple[np.ndarray, np.ndarray]:
        t0 = time.perf_counter()
        value, grad = (np.asarray(v) for v in self._both(jnp.asarray(x), self.data))
        if count:
            self._count("value_and_grad", f"value_and_grad_{self.mode}", t0)
        return value, grad

    def value(self, x, count: bool = True) -> float:
        if self._value is None:
            t0 = time.perf_counter()
            self._value = program_store.compiled(tuning_value, (jnp.asarray(x), self.data), dict(task=self.static))
            self.compile_s += time.perf_counter() - t0
        t0 = time.perf_counter()
        value = float(self._value(jnp.asarray(x), self.data))
        if count:
            self._count("loss", "loss", t0)
        return value

    def cost_ratio(self) -> float | None:
        """A value and gradient's time over a loss's, as this run measured them (None: not both ran)."""
        if not (self.calls["loss"] and self.calls["value_and_grad"]):
            return None
        return (self.seconds["value_and_grad"] / self.calls["value_and_grad"]) / (self.seconds["loss"] / self.calls["loss"])


def _optimizer(settings: schema.TunerSettings, lo, hi):
    if not settings.first_order:
        lbfgs = optimize.Lbfgs(lo, hi, **settings.optimizer_args)
        if settings.search == "none" or settings.search_evaluations == 0:
            return lbfgs
        return optimize.Hybrid(lbfgs, optimize.Cma(lo, hi, settings.search_sigma), settings.search_evaluations,
                               settings.search_seed)
    lr, steps = settings.learning_rate, settings.steps
    schedule = {
        "constant": lambda: lr,
        "cosine": lambda: optax.cosine_decay_schedule(lr, steps, alpha=0.05),
        "exponential": lambda: optax.exponential_decay(lr, steps, 0.05),
    }[settings.schedule]()
    transformation = getattr(optax, settings.optimizer)(learning_rate=schedule, **settings.optimizer_args)
    return optimize.FirstOrder(transformation, lo, hi)



class Point(NamedTuple):
    """One evaluation of a tuning run: the tuned parameters by name, the loss, which evaluation."""

    gains: dict
    loss: float
    evaluation: int


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """What a tuning run found (`tune`); `to_json()` is result.json (docs/spec.md §7).

    task: the Task tuned; initial and final (the best accepted evaluation): `Point`s; stopped: why
    it stopped; counts: every evaluation by kind, and the rollouts; history: every evaluation (loss,
    parameters, accepted or a line-search trial); compile_s and wall_s apart; report_s: the report's
    time (None until it is made: result.json is written first without it), report_compile_s the part of it
    spent making its programs; stability: the tuned
    controller's margin on each plant and the interval of each varied parameter over which it stays
    stable (a margins.MarginsReport); warnings: what `simulate` would refuse about the tuned parameters on
    some plant, and where they are close to losing stability."""

    task: Task
    initial: Point
    final: Point
    stopped: str
    optimizer: dict
    gradient: str
    counts: dict
    history: list
    compile_s: float
    wall_s: float
    versions: dict
    stability: margins.MarginsReport | None
    warnings: list
    report_s: float | None = None  # the stability report's time, compile included (None: not made yet)
    report_compile_s: float | None = None  # of it, making its programs (tracing, lowering, compiling or loading them)
    transients: dict | None = None  # the tuned response's impact ratio and chatter per plant (Task.transients)
    cost_ratio: float | None = None  # a value and gradient's time over a loss's, measured in the run (None: not both ran)
    search: dict | None = None  # the CMA-ES phases' settings (None: L-BFGS alone or an optax optimiser)
    gradient_check: gradcheck.GradientCheck | None = None  # at the tuned gains, along each of them

    @property
    def smoothing(self) -> dict:
        """The loop's smoothing scales the loss was tuned with, by parameter: the force integral's
        contact gate (0: a switch, the loss jumps where a sample first sees contact) and the tanh
        scales of surface and joint friction: {name: {value, unit, meaning}}."""
        fields, base = table(self.task.base), self.task.tuned(self.final_values)
        return {name: {"value": float(get_param(base, name)), "unit": fields[name].unit, "meaning": fields[name].help}
                for name in SMOOTHING if name in fields}

    @property
    def loss_equivalents(self) -> float | None:
        """Loss calls + value-and-gradient calls × their measured cost relative to a loss call."""
        vg = sum(self.counts[k] for k in ("value_and_grad_forward", "value_and_grad_reverse"))
        if not vg or self.cost_ratio is None:
            return None if vg else float(self.counts["loss"])
        return self.counts["loss"] + vg * self.cost_ratio

    @property
    def evaluations(self) -> int:
        return len(self.history)

    @property
    def initial_values(self) -> np.ndarray:
        return np.array(list(self.initial.gains.values()))

    @property
    def final_values(self) -> np.ndarray:
        return np.array(list(self.final.gains.values()))

    def to_json(self) -> dict:
        task = self.task
        return {
            "task": task.name,
            "scenario": task.base.name,
            "initial": {"gains": self.initial.gains, "loss": self.initial.loss},
            "final": self.final._asdict(),
            "stopped": self.stopped,
            "optimizer": self.optimizer,
            "gradient": self.gradient,
            "counts": self.counts,
            "rollouts": self.counts["rollouts"],
            "rollouts_per_evaluation": {"plants": task.n_plants, "passes": task.passes},
            "evaluations": self.evaluations,
            "history": self.history,
            "compile_s": self.compile_s,
            "wall_s": self.wall_s,
            "versions": self.versions,
            "stability": None if self.stability is None else records.builtins(self.stability),
            "report_s": self.report_s,
            "report_compile_s": self.report_compile_s,
            "transients": self.transients,
            "cost_ratio": self.cost_ratio,
            "loss_equivalents": self.loss_equivalents,
            "search": self.search,
            "smoothing": self.smoothing,
            "gradient_check": None if self.gradient_check is None else records.builtins(self.gradient_check),
            "warnings": self.warnings,
        }


    def to_yaml(self) -> str:
        """gains.yaml: the tuned controller's parameters in its own units, what the model assumed,
        and where the gains stay stable: what a deployment needs, nothing of the search."""
        import msgspec
        task = self.task
        fields = table(task.base)
        doc = {"controller": type(task.base.gains).__name__, "scenario": task.base.name, "task": task.name,
               "gains": gains_document(task.base, self.final.gains),
               # what the controller's model assumes for each parameter the training plants vary
               "model": {f"{name}_model": float(get_param(task.base, f"{name}_model")) for name in task.batch
                         if f"{name}_model" in fields},
               "training_plants": [dict(zip(task.batch, (float(v[i]) for v in task.batch.values())))
                                   for i in range(task.n_plants)] if task.batch else [],
               "loss": {"initial": self.initial.loss, "final": self.final.loss}}
        if self.stability is not None:  # the report's own keys, each open end said in words
            doc["stability"] = margins.document(self.stability)
        doc["warnings"] = self.warnings
        return msgspec.yaml.encode(doc).decode()


def gains_document(base, values: dict) -> dict:
    """{name: {value, unit, meaning, tuned}} of every gain of the controller (and of every other
    parameter in `values`, e.g. reference coefficients): tuned where `values` gives it, else at the
    scenario's value. What gains.yaml lists, and what `diffforce explore` exports."""
    fields = table(base)
    names = [f.name for f in base.gains.fields()]

    def entry(name):
        value = values[name] if name in values else get_param(base, name)
        return {"value": float(value), "unit": fields[name].unit, "meaning": fields[name].help, "tuned": name in values}
    return {name: entry(name) for name in names + [n for n in values if n not in names]}


def tune(cfg: dict | str | Path, out=None, steps: int | None = None, resume: bool = False, progress: bool = True,
         stability: bool = True, on_evaluation=None, allow_large: bool = False, force: bool = False) -> TuneResult:
    """Run the tuning task of a config (a parsed TOML dict, or the path of a .toml file).

    Returns the `TuneResult`: initial and final (best) parameters and losses, why it stopped,
    counts of evaluations and rollouts, and every evaluation in `history`. Given a folder `out`, it
    also writes out/result.json and a checkpoint every `checkpoint_every` evaluations, from which
    `resume=True` continues a killed run to the same result; one run at a time owns the folder.
    `steps` caps the evaluations of value and gradient (each iteration of a first-order optimiser
    is one; L-BFGS spends one per line-search trial). stability=False leaves out the stability
    report of the tuned gains (`result.stability` is then None), for loops of many short runs.
    on_evaluation(entry, best), called after each evaluation with its history entry and the best
    so far, may return True to stop there (stopped: "caller"). A run planned beyond
    budget.LIMIT_HOURS or half the machine's memory is refused with its estimate unless allow_large.
    A folder that holds a tuning run already needs resume, or force (its run's files replaced).
    """
    if force and resume:
        raise ConfigError("--force and --resume: give one (--resume continues the run in --out, --force replaces it)")
    cfg = reader.load(cfg) if isinstance(cfg, str | Path) else cfg
    task, settings = task_and_settings(cfg)
    if steps is not None:
        if steps < 1:
            raise ConfigError(f"--steps={steps!r} must be >= 1")
        settings = msgspec.structs.replace(settings, steps=steps)
    check_size(task, settings, allow_large)
    digest = runs.digest({**cfg, "_settings": {k: v for k, v in records.builtins(settings).items() if k != "steps"}})
    if out is None:
        return _tune(task, settings, digest, None, False, progress, stability, on_evaluation)
    with runs.RunFolder(out, "tuning run", digest).owned() as folder:
        if force:
            folder.replace((CHECKPOINT, RESULT, GAINS))
        return _tune(task, settings, digest, folder, resume, progress, stability, on_evaluation)


def check_gradient(cfg: dict | str | Path, random: int = 3, seed: int = 0, progress: bool = True) -> gradcheck.GradientCheck:
    """The config's loss gradient at its initial gains ([tune.initial]) against central differences
    at gradcheck.STEPS, along each tuned parameter and `random` random directions (gradcheck.py):
    where the loss is smooth enough for the gradient to guide the tuner, and where not, at what scale."""
    cfg = reader.load(cfg) if isinstance(cfg, str | Path) else cfg
    task, settings = task_and_settings(cfg)
    check_size(task, msgspec.structs.replace(settings, steps=1))
    x = task.encode(task.initial)
    mode = gradient_mode(settings.gradient, len(task.gains))
    directions = gradcheck.directions_of(task.gains, random, seed)
    with phase(f"{task.name}: compiling the loss and its gradient ({mode} mode)", progress):
        evaluator = Evaluator(task, task.data, mode, x, dict.fromkeys(COUNTS, 0))
        value, grad = evaluator.both(x, count=False)
        evaluator.value(x, count=False)
    with phase(f"{task.name}: the gradient against central differences ({len(directions)} directions × "
               f"{2 * len(gradcheck.STEPS)} loss calls)", progress):
        return gradcheck.check(lambda x: evaluator.value(x, count=False), x, grad, directions, f0=float(value))


def check_size(task: Task, settings: schema.TunerSettings, allow_large: bool = False) -> dict:
    """The run's planned time and memory (studies/budget.py), refused beyond the limits unless
    allow_large: a horizon of 10⁹ s or a dt of 10⁻¹² s is named before anything compiles."""
    reverse = gradient_mode(settings.gradient, len(task.gains)) == "reverse"
    est = budget.tuning(task.base, settings.steps, task.n_plants * task.passes, reverse)
    memory = budget.machine_memory()
    said = (f"{settings.steps} evaluations × {task.n_plants * task.passes} rollouts × {est['steps']:,} steps "
            f"(duration {task.base.duration:g} s at dt {float(task.base.dt):g} s) take about "
            f"{budget.duration_text(est['hours'])} at {est['rate']:.3g} steps/s ({est['rate_source']}) and "
            f"{est['memory'] / 1e9:.3g} GB of memory")
    if not allow_large and est["hours"] > budget.LIMIT_HOURS:
        raise ConfigError(f"the tuning run needs {said}: beyond {budget.LIMIT_HOURS:g} h; shorten duration, lengthen "
                          "dt or lower [tune] steps, or pass --allow-large to run it anyway")
    if not allow_large and est["memory"] > 0.5 * memory:
        raise ConfigError(f"the tuning run needs {said}: beyond half of this machine's {memory / 1e9:.3g} GB; "
                          "shorten duration or lengthen dt (a reverse-mode gradient keeps a state per step), or pass "
                          "--allow-large to run it anyway")
    budget.plan(task.base, "the tuning run", resumable=True, allow_large=allow_large)  # one horizon beyond an hour
    return est


CHECKPOINT, RESULT, GAINS = "checkpoint.json", "result.json", "gains.yaml"
COUNTS = ("loss", "value_and_grad_forward", "value_and_grad_reverse", "jacobian", "rollouts")  # what a run counts


def _tune(task: Task, settings: schema.TunerSettings, digest: str, folder: runs.RunFolder | None, resume: bool, progress: bool,
          stability: bool, on_evaluation=None) -> TuneResult:
    lo, hi = decision_box(task, settings)
    opt = _optimizer(settings, lo, hi)
    mode = gradient_mode(settings.gradient, len(task.gains))
    state = opt.init(task.encode(task.initial))
    counts = dict.fromkeys(COUNTS, 0)
    history, wall = [], 0.0
    if folder is not None:
        ckpt = folder / CHECKPOINT
        saved = {}
        if resume and ckpt.exists():
            saved = folder.read_json(CHECKPOINT, ("config", "state", "counts", "history", "wall"), "remove it to start again")
        if folder.start(resume, ckpt.exists() or (folder / RESULT).exists(), saved.get("config"), ckpt):
            state, counts, history, wall = _restore(saved, state, ckpt)
        elif resume:
            print(f"no checkpoint in {folder.path}: starting from the initial gains")

    t0 = time.perf_counter()
    # the report's margins program does not depend on the gains' values: compiled beside the loss,
    # on the other core (the robot press: both in 88 s, one after the other 110 s)
    ahead = threading.Thread(target=_prepare_report, args=(task,), daemon=True) if stability else None
    with phase(f"{task.name}: compiling the loss's value and gradient ({mode} mode, {task.n_plants} plant(s))"
               + (" and, beside it, the stability report's margins" if stability else ""), progress):
        if ahead is not None:
            ahead.start()
        data = task.data
        evaluator = Evaluator(task, data, mode, opt.ask(state), counts)
    compile_s = time.perf_counter() - t0
    t_start = time.perf_counter() - wall
    finite = [h for h in history if "rejected" not in h]
    best = min(finite, key=lambda h: h["loss"]) if finite else None
    bar = tqdm(total=max(settings.steps, len(history)), initial=len(history), desc=f"{task.name}: evaluations", disable=not progress,
               unit="eval", file=terminal())
    gradient_key = f"value_and_grad_{mode}"
    stop_reason = _should_stop(history, state, opt, settings) if history else None
    while stop_reason is None:
        wants_gradient = opt.needs_gradient(state)
        if wants_gradient and counts[gradient_key] >= settings.steps:
            stop_reason = "steps"
            break
        x = opt.ask(state)
        value, grad = evaluator.both(x) if wants_gradient else (evaluator.value(x), None)
        state, accepted = opt.tell(state, value, grad)
        history.append({"evaluation": len(history) + 1, "loss": float(value), "gains": np.asarray(task.decode(x)).tolist(),
                        "accepted": accepted, "loss_calls": counts["loss"]} | ({} if wants_gradient else {"kind": "search"}))
        if not np.isfinite(value) or (grad is not None and not np.all(np.isfinite(grad))):
            history[-1]["rejected"] = "non-finite loss" + (" or gradient" if grad is not None else "")
            bar.write(f"evaluation {len(history)}: {history[-1]['rejected']} at "
                      f"{np.asarray(task.decode(x)).round(4).tolist()}; rejected")
        elif best is None or value < best["loss"]:
            best = history[-1]
        stop_reason = _should_stop(history, state, opt, settings)
        if isinstance(opt, optimize.Hybrid):
            searching = state.phase == "search"
            # --steps bounds the whole run: a search's loss calls count at the system's planned cost
            left = int((settings.steps - counts[gradient_key]) * budget.gradient_cost(task.base))
            state, stop_reason = _hand_over(evaluator, opt, state, stop_reason, len(history), bar.write, left)
            if state.phase == "search" and not searching:  # the bar counts the search's loss calls too
                bar.total += state.cma.budget
        if on_evaluation is not None and on_evaluation(history[-1], best) and stop_reason is None:
            stop_reason = "caller"
        bar.update(1)
        bar.set_postfix(loss=f"{float(value):.5g}", best=f"{best['loss']:.5g}")
        if folder is not None and (len(history) % settings.checkpoint_every == 0 or stop_reason):
            folder.write_json(CHECKPOINT, _checkpoint(digest, state, counts, history, time.perf_counter() - t_start))
    if folder is not None and stop_reason == "steps":
        folder.write_json(CHECKPOINT, _checkpoint(digest, state, counts, history, time.perf_counter() - t_start))
    bar.close()
    notes = list(getattr(state, "notes", ()))
    if notes:
        stop_reason = f"{stop_reason}, after: " + "; ".join(notes)

    # the tuning itself, less compiling the value alone mid-run; the report below is apart
    wall_s = time.perf_counter() - t_start - evaluator.compile_s
    compile_s += evaluator.compile_s
    best_values = np.asarray(best["gains"])
    result = TuneResult(
        task=task,
        initial=Point(dict(zip(task.gains, task.initial.tolist())), history[0]["loss"], 1),
        final=Point(dict(zip(task.gains, best["gains"])), best["loss"], best["evaluation"]),
        stopped=stop_reason or "steps",
        optimizer={k: getattr(settings, k) for k in ("optimizer", "steps", "gtol", "rtol", "window")}
                  | ({"learning_rate": settings.learning_rate, "schedule": settings.schedule}
                     if settings.first_order else {}),
        gradient=f"{mode} mode of the loss in log-gains",
        counts=counts, history=history, compile_s=compile_s, wall_s=wall_s,
        versions=runs.versions(), stability=None, report_s=None, warnings=_final_checks(task, best_values),
        cost_ratio=evaluator.cost_ratio(), search=_search_settings(opt))
    # the tuned gains are on disk before the report starts: an interrupted report loses nothing of them
    _write(folder, result)
    if settings.check_gradient and stability:
        with phase(f"{task.name}: the gradient at the tuned gains against central differences "
                   f"({2 * len(FINAL_CHECK_STEPS) * len(task.gains)} loss calls)", progress):
            check = _final_check(evaluator, task, best_values, best["loss"])
        result = dataclasses.replace(result, gradient_check=check, warnings=result.warnings + (
            [] if not check.rough else [f"the loss is not smooth at the tuned gains: {check.summary()}"]))
        _write(folder, result)
    if stability:
        t0 = time.perf_counter()
        ahead.join()  # the report's program compiled (or failed: the report compiles it, and says why)
        with program_store.CompileClock() as clock, phase(
                f"{task.name}: stability report (margins on {task.n_plants} plant(s), the stable range of "
                f"{', '.join(p for p in task.batch if p not in margins.UNSEEN) or 'k_e'}; compiling, then solving)", progress):
            report = margins.report(task, best_values)
            transients = task.transients(best_values)
        result = dataclasses.replace(result, stability=report, report_s=time.perf_counter() - t0,
                                     report_compile_s=clock.seconds, transients=transients,
                                     warnings=result.warnings + margins.warnings_of(report))
        _write(folder, result)
    return result


FINAL_CHECK_STEPS = gradcheck.STEPS[1:]  # the check at the tuned gains: 1e-3 down to 1e-6


def _final_check(evaluator: Evaluator, task: Task, values, loss: float) -> gradcheck.GradientCheck:
    """The gradient at the tuned gains along each of them: a diagnosis of the result, whose calls
    are the check's, not the tuning's (not counted)."""
    x = task.encode(values)
    return gradcheck.check(lambda x: evaluator.value(x, count=False), x, evaluator.both(x, count=False)[1],
                           gradcheck.directions_of(task.gains), FINAL_CHECK_STEPS, f0=loss)


def _hand_over(evaluator: Evaluator, opt: optimize.Hybrid, state, stop_reason: str | None, evaluation: int, say,
               left: int | None = None):
    """(state, stop reason) after the slope check, where L-BFGS stops making progress (a stopping
    rule other than FINAL) or its line search has rejected CHECK_AT_BACKTRACK trials: CMA-ES takes
    over where the gradient does not predict the loss, with at most `left` loss calls (what the
    run's --steps leaves); else the run goes on, or stops as it would, the check's finding in its
    reason. A loss merely curved at L-BFGS's first steps is not checked:
    its line search shortens them."""
    failing = stop_reason is not None and stop_reason not in FINAL
    backtracking = stop_reason is None and opt.needs_gradient(state) and state.lbfgs.backtracks == CHECK_AT_BACKTRACK
    if not (failing or backtracking):
        return state, stop_reason
    smooth, said = _slope_check(evaluator, opt, state)
    what = stop_reason.split(":")[0] if failing else f"line search rejected {CHECK_AT_BACKTRACK} trials"
    why = f"evaluation {evaluation}: L-BFGS {what} ({said})"
    handed = None if smooth else opt.search(state, why, left)
    if handed is not None:
        say(why + "; CMA-ES on loss values takes over from the best point")
        return handed, None
    return state, stop_reason + f" ({said})" if failing else stop_reason


def _search_settings(opt) -> dict | None:
    if not isinstance(opt, optimize.Hybrid):
        return None
    return {"method": "CMA-ES (cma)", "evaluations": opt.budget, "sigma0": opt.cma.sigma0, "seed": opt.seed,
            "when": "L-BFGS stops making progress or its line search rejects 2 trials, and its search direction's "
                    "slope by the gradient disagrees with central differences of the loss"}


def _prepare_report(task: Task) -> None:
    try:
        margins.prepare(task, task.initial)
    except Exception:  # noqa: BLE001 - only a head start: the report compiles its program itself and raises there
        pass


def _write(folder: runs.RunFolder | None, result: TuneResult) -> None:
    if folder is not None:
        folder.write_json(RESULT, result.to_json())
        _io.atomic_write_text(folder / GAINS, result.to_yaml())
        # a deployed law's own parameter file beside gains.yaml (control/deployed.py, docs/deployed.md)
        from diffforce.control import deployed
        from diffforce.simulation.parameters import with_params
        for name, text in (deployed.ros_parameters(with_params(result.task.base, **result.final.gains)) or {}).items():
            _io.atomic_write_text(folder / name, text)


def _final_checks(task: Task, values: np.ndarray) -> list[str]:
    """What `simulate` would refuse about the tuned gains on any plant (the loss does not check the
    step-size rule while it searches): a result to use with care, said next to it."""
    try:
        check_plants(task.tuned(values), task.batch, task.model, "[batch]")
    except InputError as err:
        return [f"the tuned parameters fail a check on some plant: {err}"]
    return []


SMOOTHING = ("f_gate", "slip_speed", "joint_slip_speed")  # the plant's and law's smoothing scales (TuneResult.smoothing)
FINAL = ("target", "gradient")  # stopping reasons that end a run; at the others the default tuner searches on


def _slope_check(evaluator: Evaluator, opt: "optimize.Hybrid", state) -> tuple[bool, str]:
    """Where L-BFGS stops making progress: whether its search direction's slope by the gradient
    agrees with central differences of the loss (gradcheck.py), and that in words. Agreeing, L-BFGS
    has stopped at a minimum of a smooth loss; not, the gradient no longer predicts the loss."""
    x, f, g = opt.current(state)
    d = state.lbfgs.direction
    if x is None or d is None or not np.any(d):
        return True, "no search direction to check"
    check = gradcheck.check(evaluator.value, x, g, [("search direction", d / np.linalg.norm(d))], STEPS_AT_FAILURE, f0=f)
    along = check.directions[0]
    if along.smooth and along.agrees_at < SEARCH_SCALE:
        return False, f"along its search direction the gradient agrees with central differences only below h = {SEARCH_SCALE:g}"
    return along.smooth, f"along its search direction {along.verdict()}"


STEPS_AT_FAILURE = gradcheck.STEPS[:4]  # the slope check where L-BFGS stops: 8 loss calls
# The gradient guides L-BFGS where it predicts the loss at the scale of its steps: a slope that
# central differences confirm only at smaller steps says nothing about the points it tries.
SEARCH_SCALE = 1e-3
# A line search that has rejected this many trials has its direction's slope checked: a gradient
# that does not predict the loss is found before the stall rule's window has run out.
CHECK_AT_BACKTRACK = 2


def _should_stop(history, state, opt, settings: schema.TunerSettings) -> str | None:
    """Why to stop after the latest evaluation, or None. The rules other than the target watch the
    current phase's evaluations (the default tuner's phases: optimize.Hybrid); a CMA-ES phase ends
    by itself."""
    finite = [h for h in history if "rejected" not in h]
    best = min((h["loss"] for h in finite), default=np.inf)
    if settings.target is not None and best <= settings.target:
        return "target"
    if getattr(state, "phase", None) == "search":
        return None
    since = getattr(state, "since", 0)
    history = [dict(h, evaluation=h["evaluation"] - since) for h in history[since:]]
    finite = [h for h in history if "rejected" not in h]
    best = min((h["loss"] for h in finite), default=np.inf)
    if opt.converged(state):
        return "line search found no decrease (converged to rounding)"
    x, f, g = opt.current(state)
    if x is not None and optimize.projected_gradient_norm(x, g, opt.lo, opt.hi) <= settings.gtol:
        return "gradient"
    accepted = [h["loss"] for h in finite if h["accepted"]]
    w, rtol = settings.window, settings.rtol
    if rtol and len(accepted) > w and accepted[-w - 1] - accepted[-1] <= rtol * abs(accepted[-1]):
        return "converged"
    if rtol and len(history) > w:  # the best so far, over every evaluation (line-search trials too)
        best_then = min((h["loss"] for h in finite if h["evaluation"] <= len(history) - w), default=np.inf)
        if np.isfinite(best_then) and best_then - best <= rtol * abs(best):
            return (f"stalled: the best loss fell by at most rtol = {rtol:g} of itself over the last {w} evaluations, "
                    "line-search trials included")
    patience = settings.patience
    if patience and finite:
        best_at = min(finite, key=lambda h: h["loss"])["evaluation"]
        if history[-1]["evaluation"] - best_at >= patience:
            return "patience"
    return None


class _Evaluation(msgspec.Struct, forbid_unknown_fields=False, omit_defaults=True):
    """One entry of a checkpoint's history, as `_tune` writes it (a NaN loss is written as null)."""

    evaluation: int
    loss: float | None
    gains: list[float]
    accepted: bool
    rejected: str | None = None  # why, for a non-finite loss or gradient (absent otherwise)
    kind: str | None = None  # "search": a loss value of a CMA-ES phase (absent: a value and gradient)
    loss_calls: int | None = None  # loss calls so far, this one and the slope checks' included (counts["loss"])


State = TypeVar("State", optimize.LbfgsState, optimize.FirstOrderState, optimize.HybridState)


class _Checkpoint(msgspec.Struct, Generic[State]):
    """checkpoint.json: what a resume needs, checked whole before any of it is used."""

    config: str  # the digest of the config and settings (runs.digest)
    state: State  # the optimiser's state after the last evaluation
    counts: dict[str, int]  # evaluations by kind, and rollouts (COUNTS)
    history: list[_Evaluation]
    wall: float  # seconds of tuning so far


def _checkpoint(digest: str, state, counts: dict, history: list, wall: float) -> dict:
    """checkpoint.json's contents (what `_restore` reads back)."""
    ckpt = _Checkpoint(config=digest, state=state, counts=counts, history=msgspec.convert(history, list[_Evaluation]),
                       wall=wall)
    return records.builtins(ckpt, optimize.encode_array)


def _restore(saved: dict, template, path):
    """(optimiser state, counts, history, wall time) of a checkpoint; a damaged one is named."""
    remedy = "remove it to start again"
    try:
        ckpt = records.decode(saved, _Checkpoint[type(template)], optimize.decode_array)
        optimize.check_like(ckpt.state, template)
    except (msgspec.ValidationError, InputError) as err:
        what = f"{type(err).__name__}: {err}"
        if "`$.state" in str(err) or isinstance(err, InputError):
            what = f"its optimiser state is not this optimiser's {type(template).__name__} ({err})"
        raise ConfigError(f"{path} is damaged ({what}); {remedy}") from None
    state = ckpt.state
    missing = [k for k in COUNTS if k not in ckpt.counts]
    if missing or not ckpt.history or [h.evaluation for h in ckpt.history] != list(range(1, len(ckpt.history) + 1)):
        what = f"its counts lack {missing[0]!r}" if missing else "its history is not evaluations 1, 2, ... in order"
        raise ConfigError(f"{path} is damaged ({what}); {remedy}")
    history = []
    for h in ckpt.history:
        entry = {k: v for k, v in msgspec.structs.asdict(h).items() if k != "rejected" or v is not None}
        entry["loss"] = float("nan") if h.loss is None else h.loss
        history.append(entry)
    return state, dict(ckpt.counts), history, ckpt.wall
