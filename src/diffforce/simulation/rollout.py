"""Equations of motion, integrators and the `lax.scan` rollout.

A rollout visits the samples t_k = k·dt, k = 0..N. Each sample is a flat dict of scalars named as
the CSV columns of `diffforce simulate`: t, q1, q2, dq1, dq2, u, v, f_n, f_t, tau1, tau2, v_d, f_d
(and u_d for stiffness control; manipulability for arms that can reach a singular J, such as the
revolute arm: |det J_p| over its largest value). It either stacks them into a
trajectory or feeds them to a `Reducer`, which keeps only what it accumulates (no per-step
storage): metrics and losses are reducers.
"""
import warnings
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control import controllers
from diffforce.control.signals import knot_windows
from diffforce.physics import arms, contact as contact_lib, surfaces
from diffforce.physics.vec import Vec2, inverse2, matvec, solve2
from diffforce.simulation import spatial_system
from diffforce.simulation.integrators import INTEGRATOR_STEPS
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.validation import SINGULAR, check, computable

Sample = dict[str, Array]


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


def inverse_mass(scn: Scenario):
    """M⁻¹ of the plant's arm where M is constant (the Cartesian arm: its diagonal, since its joints
    are orthogonal), else None (M(q) is solved in every stage). Computed once per rollout: a
    division by a traced value inside the time step splits XLA's fused kernel (measured 7× slower
    than multiplying by the reciprocal), and multiplying by known zeros off the diagonal cost 30 %."""
    arm = scn.plant.arm
    if not arm.constant_mass:
        return None
    M = arms.mass_matrix(arm, Vec2.of(scn.q0))
    return Vec2(1.0 / M[0][0], 1.0 / M[1][1]) if arm.diagonal_mass else inverse2(M)


def accelerations(scn: Scenario, q: Vec2, dq: Vec2, tau: Vec2, inv_mass) -> tuple[Vec2, Vec2]:
    """Joint accelerations q̈ from M q̈ + V_m q̇ + G + F(q̇) + Jᵀ f = τ, and the contact force f [N]."""
    plant = scn.plant
    f = contact_lib.contact_force(plant.contact, plant.task, q, dq, scn.spring)
    return _solve_mass(scn, q, tau - _passive(scn, q, dq, f), inv_mass), f


def _solve_mass(scn: Scenario, q, rhs, inv_mass) -> Vec2:
    if inv_mass is None:
        return solve2(arms.mass_matrix(scn.plant.arm, q), rhs)
    return rhs * inv_mass if scn.plant.arm.diagonal_mass else matvec(inv_mass, rhs)


def _passive(scn: Scenario, q, dq, f) -> Vec2:
    """V_m q̇ + G + F(q̇) + Jᵀ f of the plant."""
    arm = scn.plant.arm
    return (arms.coriolis(arm, q, dq) + arms.gravity(arm, q) + arms.friction(arm, dq)
            + surfaces.transpose_apply(scn.plant.task, q, f))


def controlled(scn: Scenario, t: Array, q: Vec2, dq: Vec2):
    """(τ, f, desired) of the controller at state (q, dq) and time t."""
    f = contact_lib.contact_force(scn.plant.contact, scn.plant.task, q, dq, scn.spring)
    tau, desired = controllers.torque(scn.gains, scn.model, scn.reference, t, q, dq, f)
    return tau, f, desired


def vector_field(scn: Scenario, held_tau, inv_mass):
    """(t, q, dq) -> (dq, q̈): continuous control when held_tau is None, else zero-order hold."""
    def field(t, q, dq):
        if held_tau is None:
            tau, f, _ = controlled(scn, t, q, dq)
            return dq, _solve_mass(scn, q, tau - _passive(scn, q, dq, f), inv_mass)
        return dq, accelerations(scn, q, dq, held_tau, inv_mass)[0]
    return field


def advance(scn: Scenario, t, q, dq, held_tau, inv_mass):
    """Integrate a planar arm over one period dt in `substeps` steps."""
    return _substeps(scn, vector_field(scn, held_tau, inv_mass), t, q, dq, as_loop=False)


def _substeps(scn: Scenario, field, t, q, dq, as_loop: bool):
    step = INTEGRATOR_STEPS[scn.integrator]
    h = scn.dt * (1 / scn.substeps)
    if as_loop and scn.substeps > 1:  # a spatial arm's step is large: one copy of it in the graph
        return jax.lax.fori_loop(0, scn.substeps, lambda i, x: step(field, t + i * h, *x, h, as_loop), (q, dq))
    for i in range(scn.substeps):  # static and small: unrolled
        q, dq = step(field, t + i * h, q, dq, h, as_loop)
    return q, dq


def _sample(scn: Scenario, t, q, dq, tau, f, desired) -> Sample:
    u, v = scn.plant.task.h(q)
    sample = {"t": t, "q1": q[0], "q2": q[1], "dq1": dq[0], "dq2": dq[1], "u": u, "v": v,
              "f_n": f[0], "f_t": f[1], "tau1": tau[0], "tau2": tau[1], **desired}
    if scn.plant.arm.can_be_singular:  # how far from a singular J_p: the rollout's own flag
        sample["manipulability"] = arms.manipulability(scn.plant.arm, q)
    return sample


class _Step(NamedTuple):
    """What the rollout's loop needs from a kind of plant (planar or spatial), as functions of the
    scenario: the controller's memory, its torque (unsaturated command, applied, the contact and
    the desired values), one period of integration and the sample's columns."""

    initial_state: Callable
    control: Callable  # (t, q, dq, state) -> (state', command, contact, desired)
    applied: Callable  # command -> what the actuators give
    advance: Callable  # (t, q, dq, held_tau | None, state) -> (q, dq)
    sample: Callable  # (t, q, dq, applied, command, contact, desired) -> Sample
    state0: Callable  # scn -> (q0, dq0)
    # Whether t_0 is observed before the loop (a second compiled copy of the controller and the
    # sample) or by a first step that keeps the initial state (one copy, a select per step): small
    # planar steps run 27 % faster peeled, a spatial arm's compile time is mostly those copies.
    peel_first: bool


def _planar_step(scn: Scenario) -> _Step:
    inv_mass = inverse_mass(scn)

    def control(s, t, q, dq, state):
        tau, f, desired = controlled(s, t, q, dq)
        return state, tau, f, desired
    return _Step(lambda s: (), control, lambda s, tau: tau,
                 lambda s, t, q, dq, held, state: advance(s, t, q, dq, held, inv_mass),
                 lambda s, t, q, dq, tau, command, f, desired: _sample(s, t, q, dq, tau, f, desired),
                 lambda s: (Vec2.of(s.q0), Vec2.of(s.dq0)), peel_first=True)


def spatial_step(scn: Scenario) -> _Step:
    def control(s, t, q, dq, state):
        contact = spatial_system.measure(s, q, dq)
        state = spatial_system.update_state(s, t, q, dq, contact, state)
        tau, desired = spatial_system.commanded(s, t, q, dq, contact, state)
        return state, tau, contact, desired

    def advance_spatial(s, t, q, dq, held, state):
        held = None if held is None else spatial_system.saturate(s, held)
        return _substeps(s, spatial_system.field(s, held, state), t, q, dq, as_loop=True)

    return _Step(spatial_system.initial_state, control, spatial_system.saturate, advance_spatial, spatial_system.sample,
                 lambda s: (s.q0, s.dq0), peel_first=False)


def rollout(scn: Scenario, reducer: Reducer | None = None):
    """Simulate the scenario over [0, steps·dt]; pure and jittable.

    Returns the trajectory (a dict of arrays with a leading axis of N + 1 samples) when reducer is
    None, else reducer.finalize of the reduction over all N + 1 samples.
    """
    sampled = scn.control == "sampled"
    dtype = scn.q0.dtype
    kind = (spatial_step if spatial_system.is_spatial(scn) else _planar_step)(scn)

    delayed = sampled and scn.delay > 0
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
        k, q, dq, command, pending, state, acc = carry
        here = _windowed(scn, window)
        first = k == 0
        moved = kind.advance(here, (k - 1).astype(dtype) * here.dt, q, dq, command if sampled else None, state)
        q, dq = moved if peel else jax.tree.map(lambda a, b: jnp.where(first, a, b), (q, dq), moved)
        command, pending, state, sample = tick(here, k, q, dq, pending, state, first)
        if reducer is not None:
            acc = reduce(acc, k, sample, first)
        return (k + 1, q, dq, command, pending, state, acc), (sample if reducer is None else None)

    k0 = jnp.zeros((), jnp.int32)
    q0, dq0 = kind.state0(scn)
    state0 = kind.initial_state(scn)
    zeros = lambda tree: jax.tree.map(lambda x: jnp.zeros(x.shape, x.dtype), tree)
    # the shapes of the command and the sample from a trace of the tick alone (nothing compiled)
    command, _, _, sample = jax.eval_shape(lambda: tick(scn, k0, q0, dq0, (), state0, True))
    carry = (k0, q0, dq0, zeros(command), (zeros(command),) * scn.delay if delayed else (), state0,
             None if reducer is None else zeros(jax.eval_shape(reducer.init, sample)))
    if peel:
        command, pending, state, first = tick(scn, k0, q0, dq0, (), state0, True)
        acc = None if reducer is None else reducer.update(reducer.init(first), first, scn.dt)  # steps >= 1
        carry = (k0 + 1, q0, dq0, command, pending, state, acc)
    else:  # step 0 takes the first window again
        windows = {part: jax.tree.map(lambda w: jnp.concatenate([w[:1], w]), w) for part, w in windows.items()}
    # Reverse mode recomputes each step from its carry instead of storing every intermediate: the
    # revolute arm's gradients 4-5x faster (and 3x quicker to compile), the Cartesian ones as fast.
    carry, out = jax.lax.scan(jax.checkpoint(step), carry, windows or None, length=scn.steps + (not peel))
    if reducer is not None:
        out = reducer.finalize(carry[-1])
    elif peel:
        out = jax.tree.map(lambda x, xs: jnp.concatenate([x[None], xs]), first, out)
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
    """Validate the scenario (docs/spec.md §9) and return its trajectory; compiled once per static setup.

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
