"""The `lax.scan` rollout, for any kind of plant (its System's Step: simulation/system.py).

A rollout visits the samples t_k = k·dt, k = 0..N. Each sample is a typed `Sample`
(simulation/samples.py: the fields every system fills, its own in `extra`). It either stacks them
into a trajectory or feeds them to a `Reducer`, which keeps only what it accumulates (no per-step
storage): metrics and losses are reducers. A stored trajectory is returned as named columns
(samples.columns), the ones `diffforce simulate` writes.
"""
import warnings
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control.signals import knot_windows
from diffforce.physics import sensors as sensors_lib
from diffforce.simulation.samples import Sample, columns
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import Switch, system_of
from diffforce.simulation.validation import SINGULAR, check, computable


class Reducer(NamedTuple):
    """A streaming reduction over samples, as a pair of pure functions plus a finaliser.

    init(sample0) -> acc; update(acc, sample, w) -> acc, where w is the sample's left-Riemann
    quadrature weight (dt for k < N, 0 for the last sample, so ∑ w·y ≈ ∫ y dt over [0, N·dt]);
    finalize(acc) -> result.
    """

    init: Callable[[Sample], Any]
    update: Callable[[Any, Sample, Array], Any]
    finalize: Callable[[Any], Any]


def combine(**reducers: Reducer) -> Reducer:
    """One reducer running several side by side in the same rollout; finalises to a dict by name."""
    return Reducer(lambda s0: {k: r.init(s0) for k, r in reducers.items()},
                   lambda acc, s, w: {k: r.update(acc[k], s, w) for k, r in reducers.items()},
                   lambda acc: {k: r.finalize(acc[k]) for k, r in reducers.items()})


def rollout(scn: Scenario, reducer: Reducer | None = None):
    """Simulate the scenario over [0, steps·dt]; pure and jittable.

    Returns the trajectory as named columns (samples.columns: a dict of arrays with a leading axis
    of N + 1 samples) when reducer is None, else reducer.finalize of the reduction over all N + 1
    typed samples.
    """
    sampled = scn.control == "sampled"
    dtype = scn.q0.dtype
    kind = system_of(scn).step(scn)

    delayed = sampled and scn.delay > 0
    # control jitter (physics/sensors.py): each period starts on the command of the period before
    jittered = sampled and scn.sensors is not None and scn.sensors.control_jitter is not None
    peel = kind.peel_first

    def tick(s: Scenario, k, q, dq, pending, state, first):
        """The controller's tick at t_k: its memory, the torque it applies over the period, the sample."""
        t = k.astype(dtype) * s.dt  # from the counter: no drift from summing dt
        state, tau, f, desired = kind.control(s, t, q, dq, state)
        if delayed:  # the delay line starts full of the torque asked for at the initial state
            full = (tau,) * scn.delay
            pending = full if first is True else jax.tree.map(lambda p, x: jnp.where(first, x, p), pending, full)
            command, pending = pending[0], (*pending[1:], tau)
        else:
            command = tau
        return command, pending, state, kind.sample(s, t, q, dq, kind.applied(s, command), command, f, desired)

    def reduce(acc, k, sample, first):
        if not peel:
            acc = jax.tree.map(lambda a, b: jnp.where(first, b, a), acc, reducer.init(sample))
        return reducer.update(acc, sample, jnp.where(k < scn.steps, scn.dt, jnp.zeros((), dtype)))

    # B-spline references: each step gets the window of coefficients it can reach (control/signals.py).
    windows = {part: w for part in ("position", "force")
               if (w := knot_windows(getattr(scn.reference, part), scn.dt, scn.steps)) is not None}

    # Step k integrates from t_(k-1) to t_k and observes t_k; t_0 is observed either before the
    # loop or by a step 0 that keeps the initial state (peel_first).
    def step(carry, window):
        k, q, dq, command, last, pending, state, acc = carry
        here = _windowed(scn, window)
        first = k == 0
        held = command if sampled else None
        if jittered:
            held = Switch(last, command, sensors_lib.lateness(here.sensors, k - 1, here.dt))
        moved = kind.advance(here, (k - 1).astype(dtype) * here.dt, q, dq, held, state)
        q, dq = moved if peel else jax.tree.map(lambda a, b: jnp.where(first, a, b), (q, dq), moved)
        new, pending, state, sample = tick(here, k, q, dq, pending, state, first)
        if jittered:  # the first period has no command before its own
            last = jax.tree.map(lambda a, b: jnp.where(first, b, a), command, new)
        if reducer is not None:
            acc = reduce(acc, k, sample, first)
        return (k + 1, q, dq, new, last, pending, state, acc), (sample if reducer is None else None)

    k0 = jnp.zeros((), jnp.int32)
    q0, dq0 = kind.state0(scn)
    state0 = kind.initial_state(scn)
    zeros = lambda tree: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), tree)
    # the shapes of the command and the sample from a trace of the tick alone (nothing compiled)
    command, _, _, sample = jax.eval_shape(lambda: tick(scn, k0, q0, dq0, (), state0, True))
    carry = (k0, q0, dq0, zeros(command), zeros(command) if jittered else (),
             (zeros(command),) * scn.delay if delayed else (), state0,
             None if reducer is None else zeros(jax.eval_shape(reducer.init, sample)))
    if peel:
        command, pending, state, first = tick(scn, k0, q0, dq0, (), state0, True)
        acc = None if reducer is None else reducer.update(reducer.init(first), first, scn.dt)  # steps >= 1
        carry = (k0 + 1, q0, dq0, command, command if jittered else (), pending, state, acc)
    else:  # step 0 takes the first window again
        windows = {part: jax.tree.map(lambda w: jnp.concatenate([w[:1], w]), w) for part, w in windows.items()}
    # Reverse mode recomputes each step from its carry instead of storing every intermediate: the
    # revolute arm's gradients 4-5x faster (and 3x quicker to compile), the Cartesian ones as fast.
    carry, out = jax.lax.scan(jax.checkpoint(step), carry, windows or None, length=scn.steps + (not peel))
    if reducer is not None:
        out = reducer.finalize(carry[-1])
    else:
        if peel:
            out = jax.tree.map(lambda x, xs: jnp.concatenate([x[None], xs]), first, out)
        out = columns(out)
    return poisoned(out, computable(scn))


def poisoned(tree, ok):
    """tree where ok, else NaN (floats) and False (flags): a traced invalid parameter, or a step the
    integrator cannot take (under jit or vmap, where `check` cannot see them), never comes out as a
    plausible number, nor does its gradient: the floats are multiplied by a factor that is NaN
    where not ok, so the cotangent is NaN there too (jnp.where alone would pass back 0)."""
    def poison(x):
        x = jnp.asarray(x)
        if jnp.issubdtype(x.dtype, jnp.floating):
            return x * jnp.where(ok, 1.0, jnp.nan).astype(x.dtype)
        return jnp.where(ok, x, False) if x.dtype == bool else x
    return jax.tree.map(poison, tree)


def _windowed(scn: Scenario, window) -> Scenario:
    """The scenario with each B-spline reference cut to this step's window of coefficients."""
    if not window:
        return scn
    ref = scn.reference
    for part, (first, knots) in window.items():
        ref = ref._replace(**{part: getattr(ref, part)._replace(knots=knots, knot_first=first)})
    return scn.replace(reference=ref)


_trajectory = jax.jit(rollout)


def simulate(scn: Scenario) -> dict[str, Array]:
    """Validate the scenario (docs/spec.md §9) and return its trajectory as named columns (t, q1..qn,
    dq1..dqn, tau1..taun, f_n, ...: samples.columns); compiled once per static setup.

    A trajectory that comes near a singular configuration of the arm (manipulability below
    validation.SINGULAR), or diverges, is returned with a warning that says when.
    """
    traj = _trajectory(check(scn))
    t = np.asarray(traj["t"])
    if "manipulability" in traj:
        reach = np.asarray(traj["manipulability"])
        near = np.flatnonzero(reach < SINGULAR)  # NaN compares False: divergence is reported below
        if near.size:
            warnings.warn(f"{scn.name}: the arm comes within manipulability {np.nanmin(reach):.3g} of a singular "
                          f"configuration (below {SINGULAR}) from t = {t[near[0]]:.4g} s; torques and forces near it "
                          "are unreliable", RuntimeWarning, stacklevel=2)
    finite = np.all([np.isfinite(np.asarray(v)) for v in traj.values()], axis=0)
    if not finite.all():
        warnings.warn(f"{scn.name}: the rollout diverges (non-finite state) at t = {t[np.argmin(finite)]:.4g} s",
                      RuntimeWarning, stacklevel=2)
    return traj
