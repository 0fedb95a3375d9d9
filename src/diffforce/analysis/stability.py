"""Stability of the closed loop (docs/spec.md §11): equilibria, linearisations, poles and their derivatives.

The references are held at constant values (their values at the end of the horizon by default),
so a tracking scenario has an equilibrium; outputs say so. One-sided contact is piecewise smooth:
the linearisation is taken on the branch of the equilibrium, in contact.

- continuous control: x = (q, q̇), ẋ = F(x); A = ∂F/∂x at the equilibrium, stable when every
  eigenvalue has a negative real part (spectral abscissa < 0);
- sampled control (zero-order hold, `delay` periods): the one-period map of (q, q̇, the torques in
  the delay line); stable when every eigenvalue lies inside the unit circle (spectral radius < 1).

Equilibria come from a Newton solve of q̈(q, 0) = 0 (not from simulating to steady state), with
`jax.lax.custom_root`, so derivatives of the poles with respect to any parameter see the moving
equilibrium through the implicit function theorem.

Spatial arms (docs/spec.md §12.6): the state is everything the loop carries, x = (q, q̇, the delay
line, the controller's memory: force integrals, the admittance's virtual mass and joint
reference), and the loop is linearised through its one-period map Φ, continuous control
included (its poles are then s = ln(λ)/dt). The fixed point Φ(x*) = x* is found by Newton's
method from where the held loop is after the horizon (so a PI loop's integral is solved for too),
again through `custom_root`; a map with no fixed point nearby gives NaN poles, never a margin.
"""
import collections
import dataclasses
import functools
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.flatten_util import ravel_pytree

from diffforce import program_store
from diffforce.errors import InputError
from diffforce.fields import POSITIVE
from diffforce.physics import surfaces
from diffforce.physics.vec import Vec2, solve2
from diffforce.simulation.parameters import get_param, table, vary, with_params
from diffforce.simulation.rollout import poisoned
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import over_lanes, system_of
from diffforce.simulation.validation import MAX_SUBSTEPS, accurate_substeps, check_plants, valid

NEWTON_STEPS = 30
POLISH_STEPS = 3
ROUND_OFF = 64  # a residual this many eps relative to |x| ends Newton's iterations


def held(scn: Scenario, at=None) -> Scenario:
    """The scenario with both references held constant at their values at time `at` (default: the
    end of the horizon)."""
    t = scn.dt * scn.steps if at is None else jnp.asarray(at, scn.dt.dtype)
    return system_of(scn).held(scn, t)


def _guess(scn: Scenario) -> Vec2:
    """A start in contact: the model surface's point at v_d, pressed in by f_d/k_e along u."""
    v_d, f_d = scn.reference.position.offset, scn.reference.force.offset
    task = scn.model.task
    target = Vec2(task.normal_coordinate_at(v_d) + f_d / scn.plant.contact.k_e, v_d)
    q = Vec2.of(scn.q0)
    for _ in range(10):  # Newton on h(p(q)) = target from the start (exactly linear for a Cartesian arm on a plane)
        q = q + solve2(surfaces.jacobian(task, q), target - task.h(q))
    return q


def _continuous_field(scn: Scenario):
    """(t, q, q̇) -> (q̇, q̈) of the continuously controlled loop: the system's `continuous_field`
    (the planar arms'; a robot is linearised over its sampled period map instead)."""
    kind = system_of(scn)
    if not hasattr(kind, "continuous_field"):
        raise InputError(f"scenario {scn.name!r}: a {kind.NAME} arm's loop is linearised under sampled control only "
                         "(control = \"sampled\")")
    return kind.continuous_field(scn)


def _acceleration(scn: Scenario):
    field = _continuous_field(scn)
    t = scn.dt * scn.steps
    zero = Vec2(jnp.zeros((), scn.dt.dtype), jnp.zeros((), scn.dt.dtype))
    return lambda q: field(t, Vec2.of(q), zero)[1].array()


def equilibrium(scn: Scenario) -> Array:
    """(2,) joint positions q* [m] where the held closed loop rests (q̈ = 0 at q̇ = 0)."""
    accel = _acceleration(scn)

    def solve(f, q):
        def step(q, _):
            return q - jnp.linalg.solve(jax.jacfwd(f)(q), f(q)), None
        return jax.lax.scan(step, q, length=NEWTON_STEPS)[0]

    tangent_solve = lambda g, y: jnp.linalg.solve(jax.jacfwd(g)(y), y)
    return jax.lax.custom_root(accel, _guess(scn).array(), solve, tangent_solve)


def continuous_matrix(scn: Scenario) -> Array:
    """(4, 4) A = ∂F/∂x of the held, continuously controlled loop at its equilibrium, x = (q, q̇)."""
    q_star = equilibrium(scn)
    field = _continuous_field(scn)
    t = scn.dt * scn.steps

    def F(x):
        dq, ddq = field(t, Vec2(x[0], x[1]), Vec2(x[2], x[3]))
        return jnp.stack([dq[0], dq[1], ddq[0], ddq[1]])
    return jax.jacfwd(F)(jnp.concatenate([q_star, jnp.zeros(2, q_star.dtype)]))


def period_map(scn: Scenario, lag=None):
    """(x0, Φ, pack) of any system's held loop (its System's Step: the rollout's own tick and
    integration): its state at t = 0, flattened, the map x_k -> x_(k+1) over one control period
    of x = (q, q̇, the delay line, the controller's memory), and pack(q, q̇, memory) -> x with the
    delay line full of the command at that state.

    lag: the periods of delay, a traced integer from 0 to scn.delay, the line being scn.delay long
    (default: scn.delay): one program for every delay up to it. The line's entries older than the
    lag would never act; they are held at 0 (so is pack's), a block of zero rows and columns in
    the Jacobian whose poles are 0 and leave the others and their derivatives as the lag's own
    loop has them. (Left to shift along they would be a nilpotent chain: a defective eigenvalue
    whose ill-conditioned eigenvectors spoiled the dominant pole's derivative, measured.)"""
    kind = system_of(scn).step(scn)
    t = scn.dt * scn.steps
    sampled = scn.control == "sampled"
    d = scn.delay if sampled else 0
    q0, dq0 = kind.state0(scn)
    memory = kind.initial_state(scn)
    tau = kind.control(scn, t, q0, dq0, memory)[1]
    x0, unravel = ravel_pytree((q0, dq0, (tau,) * d, memory))

    def acting(line):  # the entries that will still act: line[i] is applied after i - (d - lag) periods
        return line if lag is None else tuple(jax.tree.map(lambda u: jnp.where(i >= d - lag, u, 0.0), e)
                                              for i, e in enumerate(line))

    def period(x):
        q, dq, line, memory = unravel(x)
        memory, tau, _, _ = kind.control(scn, t, q, dq, memory)
        if lag is None:
            applied = line[0] if d else tau
        else:  # the command `lag` periods old: line[d - lag], the newest one (tau) at lag 0
            applied = jax.tree.map(lambda *ages: jnp.stack(ages)[d - lag], *line, tau)
        q, dq = kind.advance(scn, t, q, dq, applied if sampled else None, memory)
        return ravel_pytree((q, dq, acting((*line[1:], tau)) if d else (), memory))[0]

    def pack(q, dq, memory):
        return ravel_pytree((q, dq, acting((kind.control(scn, t, q, dq, memory)[1],) * d), memory))[0]
    return x0, period, pack


DAMPING = tuple(2.0 ** -i for i in range(8))  # the fractions of a Newton step tried
_FRACTIONS = (*DAMPING, 0.0)  # and staying where it is, which only the polishing steps may choose


def value_and_jacobian(f, x: Array) -> tuple[Array, Array]:
    """(f(x), ∂f/∂x) in one forward pass: the tangents along the identity's columns share its primal
    (jacfwd and a call of f apart would each be a copy of f in the compiled program)."""
    return jax.vmap(lambda t: jax.jvp(f, (x,), (t,)), out_axes=(None, 1))(jnp.eye(x.shape[0], dtype=x.dtype))


def _approach(moving: Scenario, held_periods: int):
    """(q, q̇, memory) where the undelayed loop is after its horizon, its references moving as in the
    rollout, and then `held_periods` more with every reference held at its end value: one loop, its
    time held at the end after the horizon (the held loop's period map is the moving loop's at t =
    duration: the same references, the same noise keys)."""
    free = moving.replace(delay=0)
    kind = system_of(free).step(free)
    sampled = free.control == "sampled"

    def step(carry, k):
        q, dq, memory = carry
        t = jnp.minimum(k, free.steps).astype(free.dt.dtype) * free.dt
        memory, tau, _, _ = kind.control(free, t, q, dq, memory)
        return (*kind.advance(free, t, q, dq, tau if sampled else None, memory), memory), None
    init = (free.q0, free.dq0, kind.initial_state(free))
    return jax.lax.scan(step, init, jnp.arange(free.steps + held_periods))[0]


def _fixed_point(scn: Scenario, moving: Scenario | None, start: Array | None = None,
                 from_start: Array | None = None, lag=None) -> tuple[Array, Array]:
    """The fixed point of `spatial_fixed_point`, not yet checked, and the undelayed loop's (its
    Newton start's coordinates: `rest_size`). Where `from_start` (a traced bool, not batched) is
    true Newton starts at `start` instead of at the end of the approach: a fixed point already
    found nearby (continuation), which skips the approach's two horizons of periods."""
    pack = period_map(scn, lag)[2]
    # The fixed point does not depend on the delay: the line holds the constant command, so x* is
    # the undelayed loop's fixed point with the line filled. It is solved there: approached first
    # along the rollout's path, then as long again held (the moving tip comes to rest), where the
    # loop is stable at stiffer surfaces; Newton then works on a smaller state without the delay
    # line's shifts (on the delayed map it failed where this one converges: the impedance wipe at
    # 2.2e4 N/m with one period of delay). The guess carries no derivative: the root does not depend
    # on it (custom_root), and its rollout stays out of every derivative's program.
    free = scn.replace(delay=0)
    _, free_period, free_pack = period_map(free)
    approached = lambda: free_pack(*_approach(scn if moving is None else moving, scn.steps))
    guess = approached() if start is None else jax.lax.cond(from_start, lambda: start, approached)
    guess = jax.lax.stop_gradient(guess)
    n = scn.q0.shape[0]
    unravel_memory = ravel_pytree(system_of(free).step(free).initial_state(free))[1]
    residual = lambda y: free_period(y) - y

    # least squares: a state that does not act (an integral whose gain is 0) makes ∂Φ/∂x - I singular
    lstsq = lambda A, b: jnp.linalg.lstsq(A, b)[0]

    def newton(f, x):
        # NEWTON_STEPS damped steps: of the step's fractions, the one that leaves the least residual;
        # then POLISH_STEPS full steps, each kept only where it lowers the residual: the damped steps
        # can stall near a kink of the map (measured: the delayed impedance wipe at 3e-5, where two
        # full steps reach 5e-13). One loop for both, so the map is compiled into it once; it ends
        # early once the residual is within ROUND_OFF of round-off (measured: Newton's floor on the
        # robots' loops is 0.3-8 eps relative to |x|), where no step can lower it much.
        fractions = jnp.asarray(_FRACTIONS, x.dtype)
        eps = jnp.finfo(x.dtype).eps

        def step(carry):
            i, x, _ = carry
            r, J = value_and_jacobian(f, x)
            dx = lstsq(J, r)
            candidates = jnp.where(fractions[:, None] == 0, x[None], x[None] - fractions[:, None] * dx[None])
            size = jnp.sum(jax.vmap(f)(candidates) ** 2, axis=1)
            polishing = i >= NEWTON_STEPS
            allowed = jnp.where(polishing, (fractions == 0) | (fractions == 1), fractions > 0)
            size = jnp.where(allowed & ~jnp.isnan(size), size, jnp.inf)
            best = jnp.argmin(size)
            return i + 1, candidates[best], size[best]

        def going(carry):
            i, x, size = carry
            return (i < NEWTON_STEPS + POLISH_STEPS) & ~(size <= (ROUND_OFF * eps * (1.0 + jnp.linalg.norm(x))) ** 2)
        return jax.lax.while_loop(going, step, (jnp.zeros((), jnp.int32), x, jnp.asarray(jnp.inf, x.dtype)))[1]

    tangent_solve = lambda g, y: lstsq(jax.jacfwd(g)(y), y)
    y = jax.lax.custom_root(residual, guess, newton, tangent_solve)
    return pack(y[:n], y[n:2 * n], unravel_memory(y[2 * n:])), y


def _is_fixed(x: Array, mapped: Array) -> Array:
    # Newton's converged residual is at round-off (1e-15 in float64); √eps leaves room and still
    # rejects the state the horizon ended in (a slowly settling loop: 1e-5 and more). Checked on
    # the delayed map itself.
    return jnp.linalg.norm(mapped - x) <= jnp.sqrt(jnp.finfo(x.dtype).eps) * (1.0 + jnp.linalg.norm(x))


def spatial_fixed_point(scn: Scenario, moving: Scenario | None = None) -> tuple[Array, Array]:
    """(x*, whether it is one): the held spatial loop's fixed point Φ(x*) = x*, by Newton's method
    from where the loop is after its horizon, rolled out with the references of `moving` (the
    scenario that `scn` is held from at the end of its horizon, `held`; default `scn`) and then as
    long again held.

    The guess matters: a law whose force integral runs only in contact also rests hovering above
    the surface, its integral frozen after a bounce (one more fixed point, with λ = 1). Approached
    from a start with the references held at their end values, the wipe's tip jumps toward a
    point centimetres away, bounces and finds that one; the rollout's own path ends in contact."""
    x = _fixed_point(scn, moving)[0]
    return x, _is_fixed(x, period_map(scn)[1](x))


def _spatial_poles(scn: Scenario, moving: Scenario, start: Array | None = None,
                   from_start: Array | None = None, lag=None) -> tuple[Array, Array]:
    """The poles at the fixed point (with `lag` periods of delay: `period_map`), and the undelayed
    loop's fixed point (`_fixed_point`)."""
    x, rest = _fixed_point(scn, moving, start, from_start, lag)
    mapped, A = value_and_jacobian(period_map(scn, lag)[1], x)
    found = _is_fixed(x, mapped)
    # A state that nothing depends on and that keeps its value (an integral whose gain is 0) is a
    # block of its own with eigenvalue 1 that says nothing about the loop: its pole is moved to 0.
    eye = jnp.eye(A.shape[0], dtype=A.dtype)
    idle = jnp.all(A == eye, axis=0)
    lam = jnp.linalg.eigvals(jnp.where(idle[None, :] | idle[:, None], 0.0, A))
    if scn.control != "sampled":  # the poles s of the continuous loop, from λ = exp(s dt)
        lam = jnp.log(lam.astype(jnp.result_type(lam, 1j))) / scn.dt
    return jnp.where(found, lam, jnp.nan), rest


def poles(scn: Scenario) -> Array:
    """Eigenvalues of the held loop's linearisation: of A (continuous) or of the one-period map (sampled)."""
    return _poles_and_rest(scn)[0]


def _poles_and_rest(scn: Scenario, start: Array | None = None, from_start: Array | None = None,
                    lag=None) -> tuple[Array, Array]:
    """`poles` (with `lag` periods of delay: `period_map`), and a spatial loop's undelayed fixed
    point (`_fixed_point`: from `start` where `from_start`); a planar loop's rest is solved in
    closed form, and `start` passes through."""
    moving, scn = scn, held(scn)
    if system_of(scn).REST_BY_APPROACH:
        return _spatial_poles(scn, moving, start, from_start, lag)
    return _planar_poles(scn, lag), (jnp.zeros(0, scn.dt.dtype) if start is None else start)


def approach_horizons(scn: Scenario) -> float:
    """How many of the scenario's horizons a margin rolls out before Newton (its approach and as
    long again held: `_fixed_point`); 0 where the rest is solved without one (a planar loop)."""
    return 2.0 if system_of(scn).REST_BY_APPROACH else 0.0


def rest_size(batch: Scenario) -> int:
    """The length of a Newton start (the undelayed loop's state) of a batch's scenarios (leading
    axis): 0 for planar arms."""
    if not system_of(batch).REST_BY_APPROACH:
        return 0
    key = _signature(rest_size, (batch,), {})
    if key not in _rest_sizes:  # traced once per structure (half a second for a robot)
        def packed(s):
            free = held(s).replace(delay=0)
            return period_map(free)[2](free.q0, free.dq0, system_of(free).step(free).initial_state(free))
        _rest_sizes[key] = jax.eval_shape(jax.vmap(packed), batch).shape[1]  # shapes only: no program
    return _rest_sizes[key]


_rest_sizes: dict = {}


def _planar_poles(scn: Scenario, lag=None) -> Array:
    """A planar loop's equilibrium is solved in closed form's terms (q̈(q*, 0) = 0, no memory); the
    continuous loop is an ODE, linearised exactly (A), the sampled one through its period map."""
    if scn.control != "sampled":
        return jnp.linalg.eigvals(continuous_matrix(scn))
    return jnp.linalg.eigvals(jax.jacfwd(period_map(scn, lag)[1])(_planar_rest(scn, lag)))


def _planar_rest(scn: Scenario, lag=None) -> Array:
    """A planar sampled loop's fixed point of its period map (with `lag`: `period_map`): at rest at
    its equilibrium."""
    zero = Vec2(jnp.zeros((), scn.dt.dtype), jnp.zeros((), scn.dt.dtype))
    return period_map(scn, lag)[2](Vec2.of(equilibrium(scn)), zero, ())


class MarginKind(NamedTuple):
    """What a margin measures: its column name, the level where stability changes, its axis label."""

    name: str
    level: float
    label: str
    unit: str


MARGIN_KINDS = {"continuous": MarginKind("spectral_abscissa", 0.0, "max Re s [1/s]", "1/s"),
                "sampled": MarginKind("spectral_radius", 1.0, "max |z| [-]", "1")}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Margin:
    """The dominant pole's verdict on stability (docs/spec.md §11).

    value: the spectral abscissa max Re λ [1/s] of continuous control (stable below 0), or the
    spectral radius max |λ| of sampled control (stable below 1): `kind` says which. The natural
    frequency [rad/s] and damping ratio of the dominant pole, for sampled control from its
    continuous equivalent s = ln(λ)/dt. Arrays of any shape (one per plant of a curve)."""

    value: Array
    damping_ratio: Array
    natural_frequency: Array
    control: str = dataclasses.field(metadata=dict(static=True))

    @property
    def kind(self) -> MarginKind:
        return MARGIN_KINDS[self.control]

    @property
    def stable(self) -> Array:
        return self.value < self.kind.level

    def columns(self, prefix: str = "", suffix: str = "") -> dict:
        """{name: values} with the margin under its kind's name (spectral_abscissa or _radius)."""
        names = (self.kind.name, "damping_ratio", "natural_frequency")
        return {f"{prefix}{n}{suffix}": np.asarray(v) for n, v in zip(names, (self.value, self.damping_ratio, self.natural_frequency))}


def margin(scn: Scenario, eigenvalues: Array | None = None) -> Margin:
    """The dominant pole and the stability margin of the held loop (`Margin`); NaN for a plant
    that breaks a rule of `valid` (a negative payload), as a rollout is."""
    lam = poles(scn) if eigenvalues is None else eigenvalues
    if scn.control == "sampled":
        i = jnp.argmax(jnp.abs(lam))
        s = jnp.log(lam[i]) / scn.dt
        value = jnp.abs(lam[i])
    else:
        i = jnp.argmax(jnp.real(lam))
        s = lam[i]
        value = jnp.real(lam[i])
    wn = jnp.abs(s)
    return poisoned(Margin(value, -jnp.real(s) / jnp.where(wn > 0, wn, 1.0), wn, scn.control), valid(scn))


# ---------------------------------------------------------------------------------------------
# Poles and margins over a range of plant stiffness

class Boundary(NamedTuple):
    """Where stability changes along a parameter: its value, solved to `tolerance` (relative for a
    positive parameter, absolute otherwise), and whether stability is lost (True) or regained
    (False) as the parameter grows there."""

    value: float
    lost: bool
    tolerance: float


BOUNDARY_TOL = 1e-10  # tolerance of each boundary's root solve (in log k_e for positive parameters)


@dataclasses.dataclass(frozen=True)
class StabilityCurve:
    """Poles and margins of a scenario's closed loop against one plant parameter (`stability_curve`).

    parameter: the varied one (`k_e` by default); values: (n,) its values; margin: their `Margin`s
    ((n,) arrays); derivative: the margin's derivatives with respect to the parameter, as a
    `Margin` of (n,) arrays; poles: (n, n_states) complex; boundaries: each `Boundary` where
    stability is lost or regained, solved exactly between the values that bracket it; scenario
    and model: what was varied, and by which rule (`vary`)."""

    scenario: Scenario
    model: str
    parameter: str
    values: np.ndarray
    margin: Margin
    derivative: Margin
    poles: np.ndarray
    boundaries: list

    @property
    def k_e(self) -> np.ndarray:
        return self.values

    def tables(self) -> tuple[dict, dict]:
        """(poles: one row per pole and value, margins: one row per value) as columns."""
        lam, p = self.poles, self.parameter
        poles_table = {p: np.repeat(self.values, lam.shape[1]), "re": lam.real.ravel(), "im": lam.imag.ravel()}
        return poles_table, {p: self.values, **self.margin.columns(), **self.derivative.columns("d_", f"_d{p.replace('_', '')}")}

    def stable_interval(self, lo: float, hi: float) -> tuple[float | None, float | None]:
        """(low, high): the interval of the parameter around [lo, hi] over which the loop stays
        stable, from the boundaries; None where it reaches beyond the values searched. (nan, nan)
        where the loop is unstable somewhere in [lo, hi] itself. Values whose margin was not found
        (NaN: no fixed point) count as neither: `unknown_inside` tells of them."""
        inside = self.margin.value[(self.values >= lo) & (self.values <= hi)]
        if np.any(inside >= self.margin.kind.level) or any(lo <= b.value <= hi for b in self.boundaries):
            return float("nan"), float("nan")
        below = [b.value for b in self.boundaries if b.value < lo]
        above = [b.value for b in self.boundaries if b.value > hi]
        return (max(below) if below else None), (min(above) if above else None)


    def unknown_inside(self, lo: float, hi: float) -> bool:
        """Whether some value searched in [lo, hi] has no margin (no fixed point found there)."""
        return bool(np.any(np.isnan(self.margin.value[(self.values >= lo) & (self.values <= hi)])))


def _positive(scn: Scenario, parameter: str) -> bool:
    return table(scn)[parameter].rule is POSITIVE


@functools.partial(jax.jit, static_argnames=("parameter", "model"))
def margins_over(scn: Scenario, values, parameter: str = "k_e", model: str = "fixed"):
    """(Margin, its derivative with respect to the parameter, poles) at each of (n,) values of a
    plant parameter, varied on scn by the rule of `vary`; compiled once per scenario structure."""
    def at(v):
        s = vary(scn, {parameter: v}, model)
        return margin(s), poles(s)

    def with_derivative(v):
        (m, lam), (dm, _) = jax.jvp(at, (v,), (jnp.ones_like(v),))
        return m, dm, lam
    return over_lanes(scn, with_derivative, values)


def margins_at(scn: Scenario, values, parameter: str = "k_e", model: str = "fixed") -> Margin:
    """The Margin at each of (n,) values of a plant parameter, varied on scn by the rule of `vary`
    (no derivatives, no poles: the cheaper call for a search). The scenarios are varied first and
    then measured by one program for any parameter: a robot's margin takes half a minute to compile."""
    return measure_at(scn, values, parameter, model)[0]


def measure_at(scn: Scenario, values, parameter: str = "k_e", model: str = "fixed",
               starts=None, lag: int | None = None) -> tuple[Margin, np.ndarray]:
    """`margins_at`, and each value's Newton start for a nearby plant (`measure`); with `lag`
    periods of delay (`measure`'s lags) where given."""
    values = jnp.asarray(values)
    lags = None if lag is None else np.full(values.shape[0], lag)
    return measure(jax.vmap(lambda v: vary(scn, {parameter: v}, model))(values), starts, lags)


@jax.jit
def _margins_of(batch: Scenario, starts: Array, from_starts: Array, lags: Array | None = None) -> tuple[Margin, Array]:
    def one(scn, start, lag):
        lam, rest = _poles_and_rest(scn, start, from_starts, lag)
        return margin(scn, lam), rest
    return over_lanes(batch, one, batch, starts, lags)


# (program, static arguments, structure, each leaf's type) -> compiled ahead (`_prepare`); the few
# newest only: a long-lived process (the explorer's server) prepares one per scenario structure it
# meets, and a robot's program holds tens of MB
_prepared: collections.OrderedDict = collections.OrderedDict()
PREPARED_KEPT = 8
_prepared_lock = threading.Lock()  # `_prepare` stores from a thread while `_call` looks up


def _signature(jitted, args: tuple, static: dict):
    leaves, structure = jax.tree.flatten(args)
    return jitted.__name__, tuple(sorted(static.items())), structure, tuple(jax.typeof(leaf) for leaf in leaves)


def _call(jitted, args: tuple, static: dict | None = None):
    """jitted(*args, **static), by the program compiled ahead for such arguments, else compiled now
    (both by way of the traced programs kept on disk, `program_store`)."""
    key = _signature(jitted, args, static or {})
    with _prepared_lock:
        compiled = _prepared.get(key)
        if compiled is not None:
            _prepared.move_to_end(key)
    return (_prepare(jitted, args, static) if compiled is None else compiled)(*args)


def _prepare(jitted, args: tuple, static: dict | None = None):
    """Compile jitted's program for arguments like `args` now, without running it, so that `_call`
    finds it (and return it): callers compile independent programs in a thread beside other work
    (XLA compiles outside Python's lock, so two compile at once on two cores). Only compiling: two
    programs running at once from two threads stalled XLA's CPU runtime here (both waiting,
    measured)."""
    compiled = program_store.compiled(jitted, args, static)
    with _prepared_lock:
        _prepared[_signature(jitted, args, static or {})] = compiled
        while len(_prepared) > PREPARED_KEPT:
            _prepared.popitem(last=False)
    return compiled


def forget_prepared() -> None:
    """Drop the programs compiled ahead (`runtime.free_programs` calls it)."""
    with _prepared_lock:
        _prepared.clear()


def margins_of(batch: Scenario) -> Margin:
    """The Margin of each scenario of a batch (leading axis); compiled once per structure and size
    (or ahead, by `prepare_margins`)."""
    return measure(batch)[0]


def measure(batch: Scenario, starts=None, lags=None) -> tuple[Margin, np.ndarray]:
    """(Margin, rests) of each scenario of a batch: `margins_of`, and each one's undelayed fixed
    point, (lanes, rest_size) (meaningless where the margin is NaN), from which Newton finds a
    nearby plant's (continuation: a boundary's rounds, the same plant with another delay). Given
    `starts` (earlier rests, one per lane), Newton starts there instead of at the end of each
    plant's approach: both are one program (the choice is a traced flag).

    lags: each lane's periods of delay, 0 to the batch's (sampled) delay, which is then the
    delay line's length (`period_map`): every delay up to it is one program. Default: the delay."""
    given, shape = starts is not None, (_lanes(batch), rest_size(batch))
    if given and np.shape(starts) != shape:
        raise InputError(f"starts of shape {np.shape(starts)}: measure needs one rest per scenario of the batch, "
                         f"shape {shape} (the rests that measure returned for plants like these)")
    if lags is not None:
        lags = np.asarray(lags)
        fits = lags.shape == shape[:1] and np.issubdtype(lags.dtype, np.integer) and np.all((lags >= 0) & (lags <= batch.delay))
        if batch.control != "sampled" or not fits:
            raise InputError(f"lags {lags.tolist()}: measure needs one whole number of periods per scenario of the batch "
                             f"({shape[0]}), from 0 to its delay {batch.delay}, of a sampled controller (control is {batch.control!r})")
    starts = starts if given else np.zeros(shape)
    m, rests = _call(_margins_of, _margins_args(batch, starts, given, lags))
    return m, np.asarray(rests)


def _lanes(batch: Scenario) -> int:
    return jax.tree.leaves(batch)[0].shape[0]


def _margins_args(batch: Scenario, starts, given: bool, lags=None) -> tuple:
    return batch, jnp.asarray(starts, float), jnp.asarray(given), None if lags is None else jnp.asarray(lags, jnp.int32)


def prepare_margins(batch: Scenario, lags=None) -> None:
    """Compile the margins program for batches like `batch` (and lags like `lags`: `measure`) now
    (in a thread beside other work)."""
    _prepare(_margins_of, _margins_args(batch, np.zeros((_lanes(batch), rest_size(batch))), False, lags))


def stability_curve(scn: Scenario, k_e, model: str = "fixed", parameter: str = "k_e", step_size: bool = True,
                    where: str = "plant") -> StabilityCurve:
    """Poles, margin, dominant pole and the margin's derivatives for each value of a plant
    parameter (k_e [N/m] by default), varied by the rule of `vary` (model "fixed": the controller
    keeps its own model), and the exact boundaries where stability changes. Every value is checked
    first, as `check` would (an InputError names the first bad one, after `where`: what the values
    were given as; step_size=False leaves out the step-size rule, whose excess the sampled map's
    radius shows anyway)."""
    values = np.asarray(k_e, float)
    check_plants(scn, {parameter: values}, model, where, step_size)
    m, dm, lam = _call(margins_over, (scn, jnp.asarray(values)), dict(parameter=parameter, model=model))
    m, dm = jax.tree.map(np.asarray, m), jax.tree.map(np.asarray, dm)
    log = _positive(scn, parameter) and bool(np.all(values > 0))
    return StabilityCurve(scn, model, parameter, values, m, dm, np.asarray(lam),
                          boundaries(scn, model, parameter, values, m, log))


def boundaries(scn: Scenario, model: str, parameter: str, values: np.ndarray, m: Margin, log: bool = True,
               rests: np.ndarray | None = None, lag: int | None = None) -> list[Boundary]:
    """Each value of the parameter at which stability is lost or regained, solved to BOUNDARY_TOL
    (in log of the parameter when it is positive) inside the grid values that bracket it, given
    the margins `m` measured at `values` (and their rests, `measure`: the rounds then start Newton
    there; with `lag` periods of delay where they were measured with it; `boundaries_of` for
    several searches at once)."""
    return boundaries_of([Search(scn, model, parameter, np.asarray(values, float), m, log, rests, lag)])[0]


class Search(NamedTuple):
    """A margin measured along one parameter of one scenario: what `boundaries_of` refines."""

    scenario: Scenario
    model: str
    parameter: str
    values: np.ndarray
    margin: Margin
    log: bool
    rests: np.ndarray | None = None  # (values, rest_size): each value's rest (`measure`), if known
    lag: int | None = None  # the periods of delay it was measured with (`measure`'s lags), if given


def boundaries_of(searches: list[Search]) -> list[list[Boundary]]:
    """The boundaries of each search (`boundaries`), every bracket of every search narrowed at once.

    The margin is a maximum over pole branches: continuous, with kinks where the dominant branch
    changes, so no step relies on its smoothness. Each round measures as many margins as the
    longest grid has values (the program the grids were measured with, compiled once), shared out
    among the brackets: points spread evenly over each bracket, which shrink it by their number
    whatever the margin does, and points clustered around its linear interpolant at distances from
    the tolerance up to half its width, which catch the crossing within a few rounds where the
    margin is smooth. No derivative of the margin is taken (a robot's took a minute to compile).
    Where every search has its rests, each point's Newton starts at the fixed point of its nearer
    bracket end (a few iterations, not a robot's approach over two horizons). The searches'
    scenarios share one structure (plants of one batch)."""
    level = searches[0].margin.kind.level if searches else 0.0
    lanes = max((len(s.values) for s in searches), default=0)
    axis = [(np.log, np.exp) if s.log else ((lambda v: v), (lambda x: x)) for s in searches]
    continued = bool(searches) and all(s.rests is not None for s in searches)
    # brackets (search, lo, hi, excess at lo, at hi, rest at lo, at hi) in x: the parameter or its log
    brackets = []
    for j, s in enumerate(searches):
        g, x = np.asarray(s.margin.value, float) - level, axis[j][0](s.values)
        r = s.rests if continued else [None] * len(x)
        brackets += [(j, x[i], x[i + 1], g[i], g[i + 1], r[i], r[i + 1])
                     for i in np.flatnonzero(np.sign(g[1:]) * np.sign(g[:-1]) < 0)]
    out = [[] for _ in searches]
    tolerance = lambda b: BOUNDARY_TOL * (1.0 if searches[b[0]].log else max(1.0, abs(b[1]), abs(b[2])))
    for _ in range(_ROOT_ROUNDS):
        for b in brackets:
            if b[2] - b[1] <= tolerance(b):  # lost where the margin was below its level at the lower end
                out[b[0]].append(Boundary(float(axis[b[0]][1](_interpolant(*b[1:5]))), bool(b[3] < 0), BOUNDARY_TOL))
        brackets = [b for b in brackets if b[2] - b[1] > tolerance(b)]
        if not brackets:
            return [sorted(o, key=lambda b: b.value) for o in out]
        share = max(1, lanes // len(brackets))
        now, later = brackets[:lanes], brackets[lanes:]
        points = [_points(*b[1:5], share, tolerance(b)) for b in now]
        # each point's Newton start: the rest of its nearer end
        starts = [np.array([b[5] if p - b[1] <= b[2] - p else b[6] for p in pts]) for b, pts in zip(now, points)] \
            if continued else None
        excess, rests = _excess(searches, [b[0] for b in now], [axis[b[0]][1](p) for p in points], lanes, starts)
        excess = excess - level
        narrowed, start = [], 0
        for b, p in zip(now, points):
            e = excess[start:start + len(p)]
            ends = [b[5], *(rests[start:start + len(p)] if continued else [None] * len(p)), b[6]]
            i, k = _narrow(b[1:5], p, e)
            x, y = np.concatenate([[b[1]], p, [b[2]]]), np.concatenate([[b[3]], e, [b[4]]])
            # a root at a point: a bracket of zero width, its excess at lo the last one with a margin
            y_lo = y[i] if i < k else next(v for v in y[i - 1::-1] if np.isfinite(v))
            narrowed.append((b[0], x[i], x[k], y_lo, 0.0 if i == k else y[k], ends[i], ends[k]))
            start += len(p)
        brackets = narrowed + later
    raise RuntimeError("the stability boundaries in " + ", ".join(f"{searches[b[0]].parameter} near {axis[b[0]][1](b[1]):g}"
                                                                  for b in brackets) + f" did not converge in {_ROOT_ROUNDS} rounds")


_ROOT_ROUNDS = 60


def _excess(searches: list[Search], owners: list[int], values: list[np.ndarray], lanes: int,
            starts: list[np.ndarray] | None) -> tuple[np.ndarray, np.ndarray | None]:
    """The margins at each array of `values` of the parameter of search owners[i], in order, in one
    call of the grids' program (`lanes` scenarios), and their rests; Newton from `starts` (one
    array of rests per array of values) where given. Every array the program sees has the grids'
    shapes, whatever the rounds' counts: each search is varied at `lanes` values (its own, padded)
    and the lanes are picked on the host, so a run with other values compiles no program, however
    its brackets fall."""
    mine, take = {}, []  # per search: its values in order; per lane: (search, its index there)
    for j, v in zip(owners, values):
        start = sum(len(a) for a in mine.get(j, []))
        mine.setdefault(j, []).append(v)
        take += [(j, start + k) for k in range(len(v))]
    size = len(take)
    take += [take[-1]] * (lanes - size)
    varied = []
    for j, arrays in mine.items():
        at = np.concatenate(arrays)
        s = searches[j]
        batch = jax.vmap(lambda v: vary(s.scenario, {s.parameter: v}, s.model))(jnp.asarray(at[np.minimum(np.arange(lanes), len(at) - 1)]))
        varied.append(jax.tree.map(np.asarray, batch))
    where = {j: i for i, j in enumerate(mine)}
    search, lane = np.array([(where[j], k) for j, k in take]).T
    batch = jax.tree.map(lambda *leaves: np.stack(leaves)[search, lane], *varied)
    if starts is not None:
        starts = np.concatenate([a for a in starts if len(a)])
        starts = starts[np.minimum(np.arange(lanes), size - 1)]
    lags = [searches[j].lag for j, _ in take]
    m, rests = measure(jax.device_put(batch), starts, None if lags[0] is None else np.asarray(lags))
    return np.asarray(m.value, float)[:size], (rests[:size] if starts is not None else None)


def _interpolant(lo, hi, g_lo, g_hi) -> float:
    """Where the straight line through the bracket's ends crosses zero (inside it)."""
    return float(np.clip(lo - g_lo * (hi - lo) / (g_hi - g_lo), lo, hi)) if hi > lo else float(lo)


def _points(lo, hi, g_lo, g_hi, share: int, tol: float) -> np.ndarray:
    """`share` points strictly inside (lo, hi): half evenly spaced (bisection where share is 1), the
    rest at the interpolant and on both sides of it, geometrically from tol / 2 to half the width."""
    width, guess = hi - lo, _interpolant(lo, hi, g_lo, g_hi)
    n_even = share - share // 2
    even = lo + width * np.arange(1, n_even + 1) / (n_even + 1)
    side = max(share // 2 - 1, 0) // 2
    near = guess + np.outer([-1.0, 1.0], np.geomspace(tol / 2, width / 2, side)).ravel() if side else np.empty(0)
    pts = np.unique(np.concatenate([even, near, [guess] if share > 1 else []]))
    return pts[(pts > lo) & (pts < hi)]


def _narrow(bracket, points: np.ndarray, excess: np.ndarray) -> tuple[int, int]:
    """The bracket (lo, hi, excess at lo, at hi) narrowed to the sub-interval between evaluated
    points where the excess changes sign, of those the one nearest the bracket's interpolant; one
    crossing per bracket, as the grid found it (a margin that wavers across its level near a
    boundary would otherwise split it without end); points without a margin (no fixed point
    found) are passed over. Its ends as indices into [lo, *points, hi]; (i, i) where the excess is
    exactly 0 at a point (the root)."""
    lo, hi, g_lo, g_hi = bracket
    at = np.concatenate([[0], 1 + np.flatnonzero(np.isfinite(excess)), [len(points) + 1]])
    x = np.concatenate([[lo], points, [hi]])[at]
    y = np.concatenate([[g_lo], excess, [g_hi]])[at]
    found = [(i, i) for i in np.flatnonzero(y == 0)]
    found += [(i, i + 1) for i in np.flatnonzero(np.sign(y[1:]) * np.sign(y[:-1]) < 0)]
    guess = _interpolant(*bracket)
    i, k = min(found, key=lambda f: max(x[f[0]] - guess, guess - x[f[1]], 0.0))
    return int(at[i]), int(at[k])


# ---------------------------------------------------------------------------------------------
# The stiffest surface a sampled controller touches stably, against its delay

class StiffnessLimit(NamedTuple):
    """The largest plant k_e [N/m] at which the loop is stable with `delay` periods of delay (None:
    stable over all the values searched; nan: not found, `note` says why, and `at_least` is the
    largest value searched up to which it is stable, if any), and its derivative with respect to
    each gain named in `gains` (implicit function theorem on margin(k_e, θ) = level). substeps:
    the integrator steps per control period the plant was integrated in."""

    delay: int
    k_e: float | None
    derivative: dict
    note: str = ""
    at_least: float | None = None
    substeps: int = 1


def stiffness_limits(scn: Scenario, k_e, delays, gains, model: str = "fixed") -> list[StiffnessLimit]:
    """For each delay (whole periods of the sampled controller), where stability is first lost as the
    plant's k_e grows over the values `k_e` (each `boundaries` solves it exactly), and its derivative
    with respect to each gain: dk*/dθ = -(∂ρ/∂θ)/(∂ρ/∂k_e) at the boundary.

    The plant is integrated in as many steps per control period as keep the stiffest value searched
    within the integrator's accurate step (validation.accurate_substeps): the limit is the
    controller's, not an artefact of integrating a stiff spring at the controller's period (the
    Panda's hybrid wipe at 1 ms looked stable to 10⁷ N/m with one RK4 step per period)."""
    values = np.asarray(k_e, float)
    delays = [int(d) for d in delays]
    if not delays:
        return []
    for d in delays:
        check_plants(scn.replace(control="sampled", delay=d), {"k_e": values}, model, "--ke", step_size=False)
    # One loop for every delay: its line as long as the longest, each delay a traced lag
    # (`period_map`), so one margins program and one slopes program serve them all (a program per
    # delay was 4 robot programs of each, 1-3 minutes apiece to trace and compile, measured)
    s = scn.replace(control="sampled", delay=max(delays))
    s = s.replace(substeps=_bounded_substeps(s, float(values.max()), model))  # the plant's: not the delay's
    slopes_args = lambda k, d: (s, jnp.asarray([k] + [float(get_param(s, g)) for g in gains]), jnp.asarray(d, jnp.int32))
    static = dict(gains=tuple(gains), model=model)
    grid = jax.vmap(lambda v: vary(s, {"k_e": v}, model))(jnp.asarray(values))
    lags = lambda d: np.full(len(values), d)
    # the two programs compile on two threads (XLA compiles outside Python's lock, one core each)
    # while this one waits for the margins'; only compiling runs in threads
    with ThreadPoolExecutor(2) as ahead:
        margins_ready = ahead.submit(prepare_margins, grid, lags(0))
        slopes_ready = ahead.submit(_prepare, _margin_slopes, slopes_args(float(values[0]), 0), static) if gains else None
        margins_ready.result()
        limits, first = [], None
        # The fixed point does not depend on the delay (`_fixed_point`): the first delay's rests start
        # Newton for the others at the same k_e, so only the first approaches them.
        for d in delays:
            m, rests = measure(grid, first, lags(d))
            first = rests if first is None else first
            limits.append(_stiffness_limit(s, d, values, model, jax.tree.map(np.asarray, m), rests))
        out = []
        for limit in limits:
            if slopes_ready is not None and limit.k_e is not None and np.isfinite(limit.k_e):
                slopes_ready.result()
                g = np.asarray(_call(_margin_slopes, slopes_args(limit.k_e, limit.delay), static))
                limit = limit._replace(derivative={n: float(-g[1 + i] / g[0]) for i, n in enumerate(gains)})
            out.append(limit._replace(substeps=s.substeps))
    return out


def _bounded_substeps(s: Scenario, k_top: float, model: str) -> int:
    """accurate_substeps at the stiffest plant searched, refused beyond MAX_SUBSTEPS (substeps are
    compiled into the period map) with the largest k_e that the limit allows, solved by bisection."""
    needed = lambda k: accurate_substeps(vary(s, {"k_e": k}, model))
    n = needed(k_top)
    if n <= MAX_SUBSTEPS:
        return n
    lo, hi = float(get_param(s, "k_e")), k_top
    if needed(lo) > MAX_SUBSTEPS:
        lo = 0.0
    for _ in range(60):  # on log k_e while both ends are positive
        mid = np.sqrt(lo * hi) if lo > 0 else hi / 2
        lo, hi = (mid, hi) if needed(mid) <= MAX_SUBSTEPS else (lo, mid)
        if lo > 0 and hi / lo < 1 + 1e-6:
            break
    raise InputError(f"--ke up to {k_top:g} N/m needs {n} {s.integrator} steps per {1e3 * float(s.dt):g} ms control period to "
                     f"integrate the plant accurately, beyond the limit of {MAX_SUBSTEPS}: search up to at most "
                     f"{lo:.4g} N/m, or shorten dt")


def _stiffness_limit(s: Scenario, d: int, values, model: str, m: Margin, rests: np.ndarray) -> StiffnessLimit:
    """stiffness_limits for `d` periods of delay (s already sampled, its line long enough, and
    substepped) from its margins `m` at `values` and their rests (`measure`), its derivatives not
    yet taken."""
    if not m.stable[0]:
        return StiffnessLimit(d, float("nan"), {}, f"unstable at the smallest k_e = {values[0]:g} N/m")
    # a value without a margin (no fixed point, or beyond the integrator) ends the search: the
    # stable range is never extended over it
    unknown = np.flatnonzero(np.isnan(m.value))
    end = unknown[0] if unknown.size else len(values)
    # the values from there on count as without a margin: the rounds keep the grid's size, so its
    # program (a grid cut short was one more robot program to compile, measured 25 s per delay)
    cut = np.arange(len(values)) >= end
    m = dataclasses.replace(m, value=np.where(cut, np.nan, m.value))
    lost = [b.value for b in boundaries(s, model, "k_e", values, m, True, rests, d) if b.lost] if end > 1 else []
    if not lost:
        if end == len(values):
            return StiffnessLimit(d, None, {})
        return StiffnessLimit(d, float("nan"), {}, f"no fixed point found at k_e = {values[end]:g} N/m: "
                              f"stable up to {values[end - 1]:g} at least", float(values[end - 1]))
    return StiffnessLimit(d, lost[0], {})


@functools.partial(jax.jit, static_argnames=("gains", "model"))
def _margin_slopes(scn: Scenario, theta, lag, gains: tuple, model: str):
    """∂ρ/∂(k_e, gains...) at theta = (k_e, gain values), with `lag` periods of delay (`period_map`;
    None: scn.delay): forward mode, one tangent per entry, through
    the margin at the boundary (the fixed point's derivative by the implicit function theorem,
    custom_root's; none through the search for it). Measured against the alternative, on the
    Panda's impedance wipe with 12 gains: this compiles in 64 s; the same slopes from the dominant
    eigenvalue's eigenvectors and a reverse pass over the period map's forward derivative (one pass
    whatever the number of gains) compiled in 135 s, the reverse pass over the robot's dynamics
    being the costly program, for a run time that is the fixed point's either way."""
    def radius(theta):
        s = with_params(vary(scn, {"k_e": theta[0]}, model), **dict(zip(gains, theta[1:])))
        return margin(s, _poles_and_rest(s, lag=lag)[0]).value
    return jax.jacfwd(radius)(theta)
