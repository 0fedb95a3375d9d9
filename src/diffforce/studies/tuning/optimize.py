"""Optimisers as ask/tell state machines on the host: every evaluation is the tuner's own.

`ask(state)` gives the point to evaluate next; `tell(state, value, grad)` takes the loss and its
gradient there and returns the new state and whether the point was accepted. Nothing else
evaluates the loss, so every evaluation is counted, none is repeated, and the state (a few small
arrays: `LbfgsState`, `FirstOrderState`; `to_json`/`from_json`) can be checkpointed after any of them: a killed run, resumed, ends
where an uninterrupted one does, mid-line-search included.

- `Lbfgs`: projected L-BFGS with a backtracking Armijo line search, for box bounds [lo, hi] on the
  decision variables (log-gains). The line search walks the projected path P(x + α d) (Bertsekas,
  "Projected Newton methods", 1982), and variables that the gradient holds at a bound are left out
  of the quasi-Newton direction, so the bounds are part of the search, not a clip after it.
- `FirstOrder`: any optax gradient transformation (Adam, SGD, ...), one evaluation per iteration;
  a non-finite loss or gradient rejects the step and halves the step size.
"""
import dataclasses
from typing import Literal

import jax
import msgspec
import numpy as np
import optax

from diffforce.errors import InputError
from diffforce.studies import records

replace = msgspec.structs.replace


def project(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)


def projected_gradient_norm(x, g, lo, hi) -> float:
    """‖P(x − g) − x‖_∞: zero exactly at a stationary point of the box-constrained problem."""
    return float(np.max(np.abs(project(x - g, lo, hi) - x))) if x.size else 0.0


def _finite(value, grad) -> bool:
    return bool(np.isfinite(value) and np.all(np.isfinite(grad)))


def _interpolated_step(alpha, f0, slope0, f1, slope1) -> float:
    """The minimiser in (0, alpha) of the cubic matching value and slope at 0 and alpha, else of the
    quadratic through f0, slope0 and f1, else alpha / 2."""
    d1 = slope0 + slope1 - 3 * (f1 - f0) / alpha
    disc = d1 * d1 - slope0 * slope1
    if disc >= 0 and (den := slope1 - slope0 + 2 * (d2 := np.sqrt(disc))) != 0:
        new = alpha - alpha * (slope1 + d2 - d1) / den
        if np.isfinite(new) and 0 < new < alpha:
            return float(new)
    curvature = f1 - f0 - slope0 * alpha
    return float(-slope0 * alpha**2 / (2 * curvature)) if curvature > 0 else 0.5 * alpha


Phase = Literal["start", "search"]  # start: the initial point is asked; search: a point has been accepted


class LbfgsState(records.Record, frozen=True, eq=False):
    """Where a projected L-BFGS run stands (arrays (n,) of decision variables); its JSON is the
    checkpoint's `state`, arrays as {"__array__": values, "dtype"}."""

    phase: Phase
    trial: np.ndarray  # the point asked next
    x: np.ndarray | None  # the last accepted point, its loss and gradient (None before the first)
    f: float | None
    g: np.ndarray | None
    s: tuple[np.ndarray, ...]  # curvature pairs: steps and gradient changes, oldest first
    y: tuple[np.ndarray, ...]
    direction: np.ndarray | None  # the line search's direction and step length along it
    alpha: float
    backtracks: int  # backtracking steps of the current line search
    failed: bool  # no decrease along steepest descent either: converged to rounding


class FirstOrderState(records.Record, frozen=True, eq=False):
    """Where an optax optimiser stands; its JSON is the checkpoint's `state`. The optax states are
    kept as their leaves in tree order (the optimiser knows their structure)."""

    phase: Phase
    trial: np.ndarray  # the point asked next
    x: np.ndarray | None  # the last accepted point, its loss and gradient (None before the first)
    f: float | None
    g: np.ndarray | None
    scale: float  # of the step: halved at each rejected (non-finite) point
    opt_state: tuple[np.ndarray, ...]  # the optax state at x
    next_state: tuple[np.ndarray, ...] | None  # the optax state once the trial is accepted


@dataclasses.dataclass
class Lbfgs:
    """Projected L-BFGS (settings; the state is an `LbfgsState`)."""

    lo: np.ndarray
    hi: np.ndarray
    memory: int = 10  # curvature pairs kept
    c1: float = 1e-4  # Armijo sufficient-decrease constant
    max_backtracks: int = 30
    max_step: float = 2.0  # the largest move of any decision variable in one step (log-gain: a factor e²)

    State = LbfgsState

    def init(self, x0) -> LbfgsState:
        return LbfgsState(phase="start", trial=project(np.asarray(x0, float), self.lo, self.hi), x=None, f=None, g=None,
                          s=(), y=(), direction=None, alpha=1.0, backtracks=0, failed=False)

    def ask(self, state: LbfgsState) -> np.ndarray:
        return state.trial

    def needs_gradient(self, state) -> bool:
        return True

    def tell(self, state: LbfgsState, value, grad) -> tuple[LbfgsState, bool]:
        value, grad = float(value), np.asarray(grad, float)
        if state.phase == "start":
            if not _finite(value, grad):
                raise InputError(f"the loss or its gradient is not finite at the initial point (J = {value}): choose other initial gains")
            return self._next_search(replace(state, x=state.trial, f=value, g=grad, phase="search")), True
        x, f, g, trial = state.x, state.f, state.g, state.trial
        if _finite(value, grad) and value <= f + self.c1 * float(g @ (trial - x)):
            s, y, pairs = trial - x, grad - g, {}
            if s @ y > 1e-10 * np.linalg.norm(s) * np.linalg.norm(y):  # keep H positive definite
                pairs = {"s": (*state.s, s)[-self.memory:], "y": (*state.y, y)[-self.memory:]}
            return self._next_search(replace(state, x=trial, f=value, g=grad, backtracks=0, **pairs)), True
        # Backtrack: minimiser of the cubic through f and the slope at x and the trial's value and
        # slope (Nocedal & Wright eq. 3.59: the trial's gradient is paid for), or of the quadratic
        # through the first three where the cubic has no minimiser, kept within [0.1, 0.5] of the
        # step (a non-finite trial just halves it).
        alpha, slope = state.alpha, float(g @ (trial - x)) / state.alpha
        new = _interpolated_step(alpha, f, slope, value, float(grad @ (trial - x)) / alpha) \
            if _finite(value, grad) else 0.5 * alpha
        alpha, backtracks = float(min(max(new, 0.1 * alpha), 0.5 * alpha)), state.backtracks + 1
        # The projection can map a shorter step onto the rejected point itself: shorten until it does
        # not, so no evaluation is spent on a point already known.
        while np.array_equal(project(x + alpha * state.direction, self.lo, self.hi), trial) \
                and backtracks <= self.max_backtracks:
            alpha, backtracks = 0.5 * alpha, backtracks + 1
        failed = state.failed
        if backtracks > self.max_backtracks:
            if state.s:  # the quasi-Newton model misled: forget it and try steepest descent
                return self._next_search(replace(state, s=(), y=(), alpha=alpha, backtracks=0)), False
            failed = True  # no decrease along steepest descent either: converged to rounding
        trial = project(x + alpha * state.direction, self.lo, self.hi)
        return replace(state, alpha=alpha, backtracks=backtracks, failed=failed, trial=trial), False

    def _next_search(self, state: LbfgsState) -> LbfgsState:
        x, g, s, y = state.x, state.g, state.s, state.y
        free = ~(((x <= self.lo) & (g > 0)) | ((x >= self.hi) & (g < 0)))
        d = -self._inverse_hessian_times(np.where(free, g, 0.0), s, y)
        d = np.where(free, d, 0.0)
        if not d @ g < 0:  # not a descent direction: drop the memory
            s, y, d = (), (), np.where(free, -g, 0.0)
        # Without curvature information the first step moves the largest component by at most 1
        # (a factor e in a gain); afterwards the quasi-Newton step of length 1 is tried first, cut to
        # max_step: a model built across active bounds can ask for steps of 1e10 that the projection
        # would flatten onto a corner of the box (measured on the Panda wipe: 29 evaluations of one point).
        longest = max(float(np.max(np.abs(d))), 1e-300)
        alpha = min(1.0, (self.max_step if s else 1.0) / longest)
        return replace(state, s=s, y=y, alpha=alpha, direction=d, trial=project(x + alpha * d, self.lo, self.hi))

    @staticmethod
    def _inverse_hessian_times(q, s_list, y_list):
        """Two-loop recursion (Nocedal & Wright, Algorithm 7.4)."""
        q = q.copy()
        rhos = [1.0 / float(y @ s) for s, y in zip(s_list, y_list)]
        alphas = []
        for s, y, rho in reversed(list(zip(s_list, y_list, rhos))):
            a = rho * float(s @ q)
            alphas.append(a)
            q -= a * y
        if s_list:
            s, y = s_list[-1], y_list[-1]
            q *= float(s @ y) / float(y @ y)
        for (s, y, rho), a in zip(zip(s_list, y_list, rhos), reversed(alphas)):
            q += (a - rho * float(y @ q)) * s
        return q

    def current(self, state: LbfgsState) -> tuple[np.ndarray, float, np.ndarray]:
        return state.x, state.f, state.g

    def converged(self, state: LbfgsState) -> bool:
        return state.failed


@dataclasses.dataclass
class FirstOrder:
    """An optax gradient transformation as an ask/tell optimiser, within the bounds [lo, hi]
    (the state is a `FirstOrderState`)."""

    transformation: optax.GradientTransformation
    lo: np.ndarray
    hi: np.ndarray

    State = FirstOrderState

    def __post_init__(self):
        # the optax state's tree structure, which the state's leaves are put back into
        self._tree = jax.tree.structure(self.transformation.init(jax.numpy.zeros_like(jax.numpy.asarray(self.lo, float))))

        def propose(x, leaves, grad, scale):
            updates, opt_state = self.transformation.update(grad, jax.tree.unflatten(self._tree, leaves), x)
            return jax.numpy.clip(x + scale * updates, self.lo, self.hi), jax.tree.leaves(opt_state)
        self._propose = jax.jit(propose)

    def init(self, x0) -> FirstOrderState:
        x0 = project(np.asarray(x0, float), self.lo, self.hi)
        return FirstOrderState(phase="start", trial=x0, x=None, f=None, g=None, scale=1.0, next_state=None,
                               opt_state=_host(jax.tree.leaves(self.transformation.init(jax.numpy.asarray(x0)))))

    def ask(self, state: FirstOrderState) -> np.ndarray:
        return state.trial

    def needs_gradient(self, state) -> bool:
        return True

    def tell(self, state: FirstOrderState, value, grad) -> tuple[FirstOrderState, bool]:
        value, grad = float(value), np.asarray(grad, float)
        if state.phase == "start" and not _finite(value, grad):
            raise InputError(f"the loss or its gradient is not finite at the initial point (J = {value}): choose other initial gains")
        accepted = _finite(value, grad)
        if accepted:
            state = replace(state, x=state.trial, f=value, g=grad, phase="search",
                            opt_state=state.opt_state if state.next_state is None else state.next_state)
        else:
            state = replace(state, scale=state.scale * 0.5)  # reject: keep the point, halve the step
        trial, next_state = self._propose(state.x, state.opt_state, state.g, state.scale)
        return replace(state, trial=np.asarray(trial, float), next_state=_host(next_state)), accepted

    def current(self, state: FirstOrderState):
        return state.x, state.f, state.g

    def converged(self, state: FirstOrderState) -> bool:
        return False


def _host(leaves) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(leaf) for leaf in leaves)


# ---------------------------------------------------------------------------------------------
# State to and from JSON (checkpoints): arrays as {"__array__": values, "dtype"}, whose float
# values JSON keeps exactly (shortest round-trip decimals); a NaN among them is written as null.

def encode_array(obj):
    """msgspec's enc_hook for a state: arrays tagged with their dtype, NumPy scalars as numbers."""
    if isinstance(obj, np.ndarray) or (hasattr(obj, "__array__") and not isinstance(obj, np.generic)):
        arr = np.asarray(obj)
        return {"__array__": arr.tolist(), "dtype": str(arr.dtype)}
    return records.encode_hook(obj)


def decode_array(kind, obj):
    """msgspec's dec_hook for a state: an encoded array back, of its dtype."""
    if kind is not np.ndarray:
        raise NotImplementedError(f"cannot read {kind!r} from JSON")
    if not (isinstance(obj, dict) and set(obj) == {"__array__", "dtype"} and obj["dtype"] in DTYPES):
        raise ValueError(f"Expected an array as {{\"__array__\": values, \"dtype\": one of {', '.join(DTYPES)}}}")
    try:  # null (a NaN written as strict JSON) is NaN again
        return np.asarray(obj["__array__"], dtype=obj["dtype"])
    except (TypeError, ValueError) as err:
        raise ValueError(f"Expected an array of {obj['dtype']}: {err}") from None


DTYPES = ("float64", "float32", "int32", "int64", "bool")  # of optimiser states' arrays


def to_json(state: "LbfgsState | FirstOrderState | HybridState") -> dict:
    """The state as dicts, lists and numbers (write_json writes it)."""
    return records.builtins(state, encode_array)


def from_json(data, template: LbfgsState | FirstOrderState) -> LbfgsState | FirstOrderState:
    """The state of `to_json`, as the type of `template` (an init of the same optimiser), strictly
    (msgspec.ValidationError naming the key path of what is wrong; InputError: `check_like`)."""
    state = records.decode(data, type(template), decode_array)
    check_like(state, template)
    return state


def check_like(state: LbfgsState | FirstOrderState, template: LbfgsState | FirstOrderState) -> None:
    """InputError unless the state's arrays have the template's shapes (and its optax leaves their
    dtypes): a state read back must belong to this optimiser on this many parameters."""
    if isinstance(state, HybridState):
        check_like(state.lbfgs, template.lbfgs)
        n = template.lbfgs.trial.shape
        for name, a in ([("cma.mean0", state.cma.mean0), *((f"cma.points[{i}]", p[0]) for i, p in enumerate(state.cma.points)),
                         ("cma.asked", state.cma.asked[0])] if state.cma is not None else []):
            if a.shape != n:
                raise InputError(f"checkpoint: the optimiser state's {name} has points of shape {a.shape}, this optimiser's {n}")
        return
    shape = template.trial.shape
    arrays = [("trial", state.trial), ("x", state.x), ("g", state.g), ("direction", getattr(state, "direction", None))] + [
        (f"{k}[{i}]", a) for k in ("s", "y") for i, a in enumerate(getattr(state, k, ()))]
    for name, a in arrays:
        if a is not None and a.shape != shape:
            raise InputError(f"checkpoint: the optimiser state's {name} has shape {a.shape}, this optimiser's {shape}")
    for key in ("opt_state", "next_state"):
        leaves, like = getattr(state, key, None), getattr(template, "opt_state", None)
        if leaves is not None and [(a.shape, a.dtype) for a in leaves] != [(a.shape, a.dtype) for a in like]:
            raise InputError(f"checkpoint: the optimiser state's {key} has leaves of shapes and dtypes "
                             f"{[(a.shape, str(a.dtype)) for a in leaves]}, this optimiser's are "
                             f"{[(a.shape, str(a.dtype)) for a in like]}")


# ---------------------------------------------------------------------------------------------
# Where the gradient fails: CMA-ES (the `cma` package) on function values, and the default tuner
# that hands over to it.

class CmaState(records.Record, frozen=True, eq=False):
    """Where a CMA-ES phase stands. The search itself (`cma.CMAEvolutionStrategy`) is not kept: it
    is replayed from its start, seed and the values of its finished generations (every draw comes
    from its own generator, so the replay asks the same points, which `Cma` checks)."""

    mean0: np.ndarray  # (n,) where the phase started
    sigma0: float
    seed: int
    budget: int  # loss calls this phase may spend
    points: tuple[np.ndarray, ...]  # (λ, n) of each finished generation, oldest first
    values: tuple[np.ndarray, ...]  # (λ,) their losses
    asked: np.ndarray  # (λ, n) the generation being evaluated
    told: tuple[float, ...]  # its losses so far

    @property
    def spent(self) -> int:
        return sum(len(v) for v in self.values) + len(self.told)


@dataclasses.dataclass
class Cma:
    """CMA-ES within the box [lo, hi] (cma's BoundTransform), one point at a time: `start`, then
    `ask`/`tell` until `done`. sigma0: the initial step in the decision variables (log-gains)."""

    lo: np.ndarray
    hi: np.ndarray
    sigma0: float = 0.5
    popsize: int | None = None  # None: cma's default 4 + 3 ln n

    def __post_init__(self):
        self._es, self._key = None, None

    def _new(self, mean0, sigma0: float, seed: int):
        import cma
        rng = np.random.default_rng(seed)
        opts = {"bounds": [self.lo.tolist(), self.hi.tolist()], "seed": np.nan, "verbose": -10, "verb_log": 0,
                "verb_disp": 0, "randn": lambda *shape: rng.standard_normal(shape)}
        if self.popsize is not None:
            opts["popsize"] = self.popsize
        return cma.CMAEvolutionStrategy(np.asarray(mean0, float).tolist(), sigma0, opts)

    def start(self, x0, budget: int, seed: int) -> CmaState:
        es = self._new(x0, self.sigma0, seed)
        asked = np.array(es.ask())
        self._es, self._key = es, (seed, np.asarray(x0, float).tobytes(), 0)
        return CmaState(mean0=np.asarray(x0, float), sigma0=self.sigma0, seed=seed, budget=budget, points=(), values=(),
                        asked=asked, told=())

    def _search(self, state: CmaState):
        """The search after the state's finished generations, replayed if it is not the one kept."""
        key = (state.seed, state.mean0.tobytes(), len(state.values))
        if self._key != key:
            es = self._new(state.mean0, state.sigma0, state.seed)
            for points, values in zip(state.points, state.values):
                if not np.array_equal(np.array(es.ask()), points):
                    raise InputError("checkpoint: the CMA-ES phase does not replay to the points it evaluated "
                                     "(another version of cma?); remove the checkpoint to start again")
                es.tell(list(points), _ranked(values).tolist())
            if not np.array_equal(np.array(es.ask()), state.asked):
                raise InputError("checkpoint: the CMA-ES phase does not replay to the points it evaluated; "
                                 "remove the checkpoint to start again")
            self._es, self._key = es, key
        return self._es

    def ask(self, state: CmaState) -> np.ndarray:
        return state.asked[len(state.told)]

    def tell(self, state: CmaState, value) -> CmaState:
        told = (*state.told, float(value))
        if len(told) < len(state.asked):
            return replace(state, told=told)
        es = self._search(state)
        values = np.array(told)
        es.tell(list(state.asked), _ranked(values).tolist())
        state = replace(state, points=(*state.points, state.asked), values=(*state.values, values), told=())
        asked = np.array(es.ask())
        self._key = (state.seed, state.mean0.tobytes(), len(state.values))
        return replace(state, asked=asked)

    def done(self, state: CmaState) -> bool:
        """Its budget would be passed by another generation, or the search has converged."""
        if state.told:
            return False
        if state.spent + len(state.asked) > state.budget:
            return True
        return bool(self._search(state).stop())

    def best(self, state: CmaState) -> tuple[np.ndarray, float] | None:
        if not state.values:
            return None
        points, values = np.concatenate(state.points), np.concatenate(state.values)
        finite = np.where(np.isfinite(values), values, np.inf)
        i = int(np.argmin(finite))
        return (points[i], float(values[i])) if np.isfinite(finite[i]) else None


def _ranked(values: np.ndarray) -> np.ndarray:
    """The losses as CMA-ES ranks them: a non-finite one behind every finite one of its generation."""
    finite = values[np.isfinite(values)]
    worst = float(np.max(finite)) if finite.size else 0.0
    return np.where(np.isfinite(values), values, worst + 1.0 + abs(worst))


Phase2 = Literal["gradient", "search"]  # the hybrid's phases: L-BFGS on the gradient, CMA-ES on values


class HybridState(records.Record, frozen=True, eq=False):
    """Where the default tuner stands: which phase, each phase's state, what the searches spent."""

    phase: Phase2
    lbfgs: LbfgsState
    cma: CmaState | None
    evaluations: int  # told so far
    since: int  # evaluations before the current phase began (the stopping rules watch this phase's)
    spent: int  # loss calls of the finished CMA-ES phases
    searches: int  # CMA-ES phases started
    notes: tuple[str, ...]  # why each phase was left, in order


@dataclasses.dataclass
class Hybrid:
    """The default tuner: projected L-BFGS on the exact gradient while it makes progress; where it
    stops making progress (rejected line searches, no decrease: the gradient does not predict the
    loss a step away), CMA-ES on function values from the best point, for at most `budget` loss
    calls in all; when a search has spent its share or converged, L-BFGS again from its best point.

    Each search gets what is left of the budget; the i-th search is seeded with seed + i."""

    lbfgs: Lbfgs
    cma: Cma
    budget: int  # loss calls all searches together may spend
    seed: int = 0

    @property
    def lo(self):
        return self.lbfgs.lo

    @property
    def hi(self):
        return self.lbfgs.hi

    State = HybridState

    def init(self, x0) -> HybridState:
        return HybridState(phase="gradient", lbfgs=self.lbfgs.init(x0), cma=None, evaluations=0, since=0, spent=0,
                           searches=0, notes=())

    def needs_gradient(self, state: HybridState) -> bool:
        return state.phase == "gradient"

    def ask(self, state: HybridState) -> np.ndarray:
        return self.lbfgs.ask(state.lbfgs) if state.phase == "gradient" else self.cma.ask(state.cma)

    def tell(self, state: HybridState, value, grad) -> tuple[HybridState, bool]:
        state = replace(state, evaluations=state.evaluations + 1)
        if state.phase == "gradient":
            inner, accepted = self.lbfgs.tell(state.lbfgs, value, grad)
            return replace(state, lbfgs=inner), accepted
        search = self.cma.tell(state.cma, value)
        state = replace(state, cma=search)
        if self.cma.done(search):
            best = self.cma.best(search)
            x, f, _ = self.lbfgs.current(state.lbfgs)
            start = best[0] if best is not None and best[1] < f else x
            how = "converged" if search.spent + len(search.asked) <= search.budget else "reached its budget"
            note = (f"CMA-ES {how} after {search.spent} loss calls (best J = {best[1] if best else float('nan'):.6g}); "
                    "L-BFGS again from the best point")
            state = replace(state, phase="gradient", lbfgs=self.lbfgs.init(start), cma=None, since=state.evaluations,
                            spent=state.spent + search.spent, notes=(*state.notes, note))
        return state, False  # a search's points are samples, not steps: the best of them is the next start

    def search(self, state: HybridState, why: str, cap: int | None = None) -> HybridState | None:
        """The state that hands over to CMA-ES from L-BFGS's best point, or None where the budget
        (at most `cap` loss calls: what the run's own limit leaves) does not allow one more generation."""
        left = self.budget - state.spent if cap is None else min(self.budget - state.spent, cap)
        lam = self.cma.popsize or 4 + int(3 * np.log(max(len(self.lo), 1)))
        x, _, _ = self.lbfgs.current(state.lbfgs)
        if x is None or left < lam:
            return None
        search = self.cma.start(x, left, self.seed + state.searches)
        return replace(state, phase="search", cma=search, since=state.evaluations, searches=state.searches + 1,
                       notes=(*state.notes, f"{why}: CMA-ES from the best point (sigma0 = {self.cma.sigma0:g}, "
                                            f"{left} loss calls left)"))

    def current(self, state: HybridState):
        return self.lbfgs.current(state.lbfgs)

    def converged(self, state: HybridState) -> bool:
        return state.phase == "gradient" and self.lbfgs.converged(state.lbfgs)
