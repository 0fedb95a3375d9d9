"""Optimisers as ask/tell state machines on the host: every evaluation is the tuner's own.

`ask(state)` gives the point to evaluate next; `tell(state, value, grad)` takes the loss and its
gradient there and returns the new state and whether the point was accepted. Nothing else
evaluates the loss, so every evaluation is counted, none is repeated, and the state (a few small
arrays, `to_json`/`from_json`) can be checkpointed after any of them: a killed run, resumed, ends
where an uninterrupted one does, mid-line-search included.

- `Lbfgs`: projected L-BFGS with a backtracking Armijo line search, for box bounds [lo, hi] on the
  decision variables (log-gains). The line search walks the projected path P(x + α d) (Bertsekas,
  "Projected Newton methods", 1982), and variables that the gradient holds at a bound are left out
  of the quasi-Newton direction, so the bounds are part of the search, not a clip after it.
- `FirstOrder`: any optax gradient transformation (Adam, SGD, ...), one evaluation per iteration;
  a non-finite loss or gradient rejects the step and halves the step size.
"""
import dataclasses
import math
from typing import Any

import jax
import numpy as np
import optax

from diffforce.errors import InputError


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


@dataclasses.dataclass
class Lbfgs:
    """Projected L-BFGS (settings; the state is a dict of arrays and numbers)."""

    lo: np.ndarray
    hi: np.ndarray
    memory: int = 10  # curvature pairs kept
    c1: float = 1e-4  # Armijo sufficient-decrease constant
    max_backtracks: int = 30
    max_step: float = 2.0  # the largest move of any decision variable in one step (log-gain: a factor e²)

    def init(self, x0) -> dict:
        return {"phase": "start", "trial": project(np.asarray(x0, float), self.lo, self.hi), "x": None, "f": None,
                "g": None, "s": [], "y": [], "direction": None, "alpha": 1.0, "backtracks": 0, "failed": False}

    def ask(self, state) -> np.ndarray:
        return state["trial"]

    def tell(self, state, value, grad) -> tuple[dict, bool]:
        value, grad = float(value), np.asarray(grad, float)
        st = dict(state)
        if st["phase"] == "start":
            if not _finite(value, grad):
                raise InputError(f"the loss or its gradient is not finite at the initial point (J = {value}): choose other initial gains")
            st.update(x=st["trial"], f=value, g=grad, phase="search")
            return self._next_search(st), True
        x, f, g, trial = st["x"], st["f"], st["g"], st["trial"]
        if _finite(value, grad) and value <= f + self.c1 * float(g @ (trial - x)):
            s, y = trial - x, grad - g
            if s @ y > 1e-10 * np.linalg.norm(s) * np.linalg.norm(y):  # keep H positive definite
                st["s"], st["y"] = [*st["s"], s][-self.memory:], [*st["y"], y][-self.memory:]
            st.update(x=trial, f=value, g=grad, backtracks=0)
            return self._next_search(st), True
        # Backtrack: minimiser of the cubic through f and the slope at x and the trial's value and
        # slope (Nocedal & Wright eq. 3.59: the trial's gradient is paid for), or of the quadratic
        # through the first three where the cubic has no minimiser, kept within [0.1, 0.5] of the
        # step (a non-finite trial just halves it).
        alpha, slope = st["alpha"], float(g @ (trial - x)) / st["alpha"]
        new = _interpolated_step(alpha, f, slope, value, float(grad @ (trial - x)) / alpha) \
            if _finite(value, grad) else 0.5 * alpha
        st["alpha"], st["backtracks"] = float(min(max(new, 0.1 * alpha), 0.5 * alpha)), st["backtracks"] + 1
        # The projection can map a shorter step onto the rejected point itself: shorten until it does
        # not, so no evaluation is spent on a point already known.
        while np.array_equal(project(x + st["alpha"] * st["direction"], self.lo, self.hi), trial) \
                and st["backtracks"] <= self.max_backtracks:
            st["alpha"], st["backtracks"] = 0.5 * st["alpha"], st["backtracks"] + 1
        if st["backtracks"] > self.max_backtracks:
            if st["s"]:  # the quasi-Newton model misled: forget it and try steepest descent
                st.update(s=[], y=[], backtracks=0)
                return self._next_search(st), False
            st["failed"] = True  # no decrease along steepest descent either: converged to rounding
        st["trial"] = project(x + st["alpha"] * st["direction"], self.lo, self.hi)
        return st, False

    def _next_search(self, st) -> dict:
        x, g = st["x"], st["g"]
        free = ~(((x <= self.lo) & (g > 0)) | ((x >= self.hi) & (g < 0)))
        d = -self._inverse_hessian_times(np.where(free, g, 0.0), st["s"], st["y"])
        d = np.where(free, d, 0.0)
        if not d @ g < 0:  # not a descent direction: drop the memory
            st["s"], st["y"], d = [], [], np.where(free, -g, 0.0)
        # Without curvature information the first step moves the largest component by at most 1
        # (a factor e in a gain); afterwards the quasi-Newton step of length 1 is tried first, cut to
        # max_step: a model built across active bounds can ask for steps of 1e10 that the projection
        # would flatten onto a corner of the box (measured on the Panda wipe: 29 evaluations of one point).
        longest = max(float(np.max(np.abs(d))), 1e-300)
        st["alpha"] = min(1.0, (self.max_step if st["s"] else 1.0) / longest)
        st["direction"], st["trial"] = d, project(x + st["alpha"] * d, self.lo, self.hi)
        return st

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

    def current(self, state) -> tuple[np.ndarray, float, np.ndarray]:
        return state["x"], state["f"], state["g"]

    def converged(self, state) -> bool:
        return state["failed"]


@dataclasses.dataclass
class FirstOrder:
    """An optax gradient transformation as an ask/tell optimiser, within the bounds [lo, hi]."""

    transformation: optax.GradientTransformation
    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self):
        def propose(x, opt_state, grad, scale):
            updates, opt_state = self.transformation.update(grad, opt_state, x)
            return jax.numpy.clip(x + scale * updates, self.lo, self.hi), opt_state
        self._propose = jax.jit(propose)

    def init(self, x0) -> dict:
        x0 = project(np.asarray(x0, float), self.lo, self.hi)
        return {"phase": "start", "trial": x0, "x": None, "f": None, "g": None, "scale": 1.0,
                "opt_state": self.transformation.init(jax.numpy.asarray(x0)), "next_state": None}

    def ask(self, state) -> np.ndarray:
        return state["trial"]

    def tell(self, state, value, grad) -> tuple[dict, bool]:
        value, grad = float(value), np.asarray(grad, float)
        st = dict(state)
        if st["phase"] == "start" and not _finite(value, grad):
            raise InputError(f"the loss or its gradient is not finite at the initial point (J = {value}): choose other initial gains")
        accepted = _finite(value, grad)
        if accepted:
            if st["next_state"] is not None:
                st["opt_state"] = st["next_state"]
            st.update(x=st["trial"], f=value, g=grad, phase="search")
        else:
            st["scale"] *= 0.5  # reject: keep the point, halve the step
        trial, next_state = self._propose(st["x"], st["opt_state"], st["g"], st["scale"])
        st["trial"], st["next_state"] = np.asarray(trial, float), next_state
        return st, accepted

    def current(self, state):
        return state["x"], state["f"], state["g"]

    def converged(self, state) -> bool:
        return False


# ---------------------------------------------------------------------------------------------
# State to and from JSON (checkpoints): arrays as lists of floats, which JSON keeps exactly.

def to_json(state: dict) -> Any:
    def enc(v):
        if isinstance(v, dict):
            return {k: enc(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [enc(x) for x in v]
        if isinstance(v, np.ndarray | jax.Array) or hasattr(v, "dtype"):
            return {"__array__": np.asarray(v).tolist(), "dtype": str(np.asarray(v).dtype)}
        if isinstance(v, float) and not math.isfinite(v):
            return {"__float__": repr(v)}
        return v
    out = dict(state)
    for key in ("opt_state", "next_state"):  # optax states: their leaves, in tree order
        if out.get(key) is not None:
            out[key] = [enc(leaf) for leaf in jax.tree.leaves(out[key])]
    return enc(out)


def from_json(data, template: dict) -> dict:
    """The state of `to_json`, with optax states rebuilt on the structure of `template` (an init)."""
    def dec(v):
        if isinstance(v, dict) and "__array__" in v:
            return np.asarray(v["__array__"], dtype=v["dtype"])
        if isinstance(v, dict) and "__float__" in v:
            return float(v["__float__"])
        if isinstance(v, dict):
            return {k: dec(x) for k, x in v.items()}
        if isinstance(v, list):
            return [dec(x) for x in v]
        return v
    state = {k: dec(v) for k, v in data.items()}
    for key in ("opt_state", "next_state"):
        if state.get(key) is not None:
            leaves, treedef = jax.tree.flatten(template["opt_state"])
            if len(state[key]) != len(leaves):
                raise InputError(f"checkpoint: optimiser state has {len(state[key])} leaves, expected {len(leaves)}")
            state[key] = jax.tree.unflatten(treedef, [jax.numpy.asarray(a, dtype=l.dtype) for a, l in zip(state[key], leaves)])
    return state
