"""Validation of a scenario (docs/spec.md §9): eager with messages (`check`), traced (`valid`), and the
integrator's step-size rule. What is common to every kind of plant is here; what is particular to
one (its sizes, its start, its step rate, its bodies' physical rules) is its System's
(simulation/system.py), which `check`, `valid` and `step_rate` ask."""
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.errors import InputError
from diffforce.fields import POSITIVE
from diffforce.physics import contact as contact_lib
from diffforce.physics import surfaces
from diffforce.simulation.parameters import table, value_of, vary
from diffforce.simulation.scenario import CONTROL_TIMINGS, INTEGRATORS, Scenario

# Largest static sizes: substeps are unrolled into the compiled step and the delay line is carried
# (and linearised) as 2·delay scalars, so both set compile time and memory, not just run time.
MAX_SUBSTEPS = 256
MAX_DELAY = 1000
# How far inside the plant's surface a start may be [m]: a start pressed in (near the equilibrium
# force) is fine, but further in the spring starts with a force nobody asked for (k_e·depth) and the
# response says more about the start than about the controller.
START_DEPTH = 0.1

# Smallest manipulability (arms.manipulability: |det J_p| over its largest value, |sin q2| for the
# revolute pair) a start may have; a rollout that comes closer is flagged singular.
SINGULAR = 0.05
# Largest sqrt(stiffness/mass)·h each integrator accepts: RK4 is stable to 2.83 on the imaginary
# axis, semi-implicit Euler to 2; accuracy wants a good margin below both.
STABLE_STEP = {"rk4": 1.0, "semi_implicit_euler": 0.5}
# Beyond these the integrator itself is unstable for the stiffest mode: what it computes is not a
# solution of the equations of motion, even where one-sided contact keeps it bounded.
UNSTABLE_STEP = {"rk4": 2.8, "semi_implicit_euler": 2.0}


def concrete(x):
    try:
        return np.asarray(x)
    except jax.errors.TracerArrayConversionError:
        return None


def require(name, value, ok, allowed):
    if value is None:  # an absent term
        return None
    v = concrete(value)
    if v is not None and not np.all(ok(v)):
        shown = v.item() if v.size == 1 else v.tolist()
        raise InputError(f"{name}={shown!r} is invalid: must be {allowed}")
    return v


def _rules(scn: Scenario) -> list:
    """(name, value, ok, allowed) of every rule of the parameter table (docs/spec.md §2.5) and of dt;
    ok works on NumPy and JAX arrays alike, so `check` (eager, with messages) and `valid` (traced)
    apply the same rules."""
    rows = [(f.name, value_of(scn, f), f.rule.ok, f.allowed) for f in table(scn).values() if f.rule is not None]
    return rows + [("dt", scn.dt, POSITIVE.ok, "> 0 s")]


def _must_be_finite(scn: Scenario):
    """(path, leaf) of every array of the scenario but the joint limits, which may be infinite (a
    continuous joint, a URDF without <limit>)."""
    for path, leaf in jax.tree_util.tree_flatten_with_path(scn)[0]:
        name = jax.tree_util.keystr(path).lstrip(".")
        if not name.endswith(("lower", "upper", "velocity_limit", "effort_limit")):
            yield name, leaf


def valid(scn: Scenario) -> Array:
    """True where every parameter obeys `check`'s rules (the step size and the start excepted);
    jittable, for traced values (vmap over plants, sweep rows), where `check` cannot see them."""
    ok = jnp.ones((), bool)
    for _, leaf in _must_be_finite(scn):
        ok = ok & jnp.all(jnp.isfinite(leaf))
    for _, value, rule, _ in _rules(scn):
        if value is not None:
            ok = ok & jnp.all(rule(value))
    from diffforce.simulation.system import system_of
    ok = ok & system_of(scn).valid_bodies(scn)
    for surface in (scn.plant.surface, scn.model.surface):
        if isinstance(surface, surfaces.Ellipse):  # a circle has no tangent coordinate
            ok = ok & (jnp.abs(surface.a - surface.b) > 1e-6 * jnp.maximum(jnp.abs(surface.a), jnp.abs(surface.b)))
    return ok


def computable(scn: Scenario) -> Array:
    """`valid`, and the step within the integrator's own stability bound (UNSTABLE_STEP): where it
    is not, what the integrator computes is no solution of the equations of motion; jittable."""
    return valid(scn) & (step_rate(scn) <= UNSTABLE_STEP[scn.integrator])


def check(scn: Scenario, step_size: bool = True) -> Scenario:
    """Raise InputError naming the parameter, its value and what is allowed; return scn.

    step_size=False skips the step-size rule (sweeps report it per row instead, as `dt_ok`).
    """
    if scn.integrator not in INTEGRATORS:
        raise InputError(f"integrator={scn.integrator!r} is not one of {INTEGRATORS}")
    if scn.control not in CONTROL_TIMINGS:
        raise InputError(f"control={scn.control!r} is not one of {CONTROL_TIMINGS}")
    if scn.spring not in contact_lib.SPRING_LAWS:
        raise InputError(f"spring={scn.spring!r} is not one of {contact_lib.SPRING_LAWS}")
    for name, value in (("steps", scn.steps), ("substeps", scn.substeps)):
        if not isinstance(value, int) or value < 1:
            raise InputError(f"{name}={value!r} is invalid: must be a positive integer")
    if type(scn.plant.arm) is not type(scn.model.arm):
        raise InputError(f"the controller's model arm is a {type(scn.model.arm).__name__}, the plant's a "
                         f"{type(scn.plant.arm).__name__}: a model differs from the plant in its parameters, not its kind")
    from diffforce.simulation.system import system_of
    return system_of(scn).check(scn, step_size)


def check_static(scn: Scenario) -> None:
    if scn.substeps > MAX_SUBSTEPS:
        raise InputError(f"substeps={scn.substeps!r} is invalid: at most {MAX_SUBSTEPS} (each is unrolled into the compiled "
                         "step, so compile time grows with them); use a smaller dt instead")
    # the controller's delay and the force sensor's: one rule for both (each line is carried and
    # linearised per period, and a delay as long as the horizon leaves nothing to see)
    delays = [("delay", scn.delay)] + ([("force_delay", scn.sensors.force_delay)] if scn.sensors is not None else [])
    for name, delay in delays:
        if not isinstance(delay, int) or isinstance(delay, bool) or delay < 0:
            raise InputError(f"{name}={delay!r} is invalid: must be a non-negative integer number of periods")
        if delay > MAX_DELAY:
            raise InputError(f"{name}={delay!r} is invalid: at most {MAX_DELAY} periods (the delay line is carried "
                             f"and linearised as 2·delay states)")
        if delay and delay >= scn.steps:
            raise InputError(f"{name}={delay!r} periods is invalid: must be shorter than the horizon, {scn.steps} "
                             f"periods (what it delays would arrive after the end)")
    if scn.delay and scn.control != "sampled":
        raise InputError(f"delay={scn.delay!r} needs control='sampled', not {scn.control!r}")


def check_values(scn: Scenario) -> dict:
    """Every parameter finite and within its rule; returns the concrete values by name."""
    named = [(f.name, value_of(scn, f)) for f in table(scn).values()] + [("dt", scn.dt)]
    for name, value in named:  # named by the parameter first, then every other leaf by its path
        require(name, value, np.isfinite, "finite")
    for path, leaf in _must_be_finite(scn):
        require(path, leaf, np.isfinite, "finite")
    return {name: require(name, value, ok, allowed) for name, value, ok, allowed in _rules(scn)}


# How far inside the surface a spatial arm's tip may start [m] (k_e = 2·10⁴ N/m: 200 N).
SPATIAL_START_DEPTH = 0.01


def check_plants(scn: Scenario, plants: dict, model: str = "fixed", where: str = "plant", step_size: bool = True) -> None:
    """check() for each plant of a study: plants = {parameter: (n,) values}, zipped, varied by the
    rule of `vary`. The first plant that fails is named with its values."""
    if not plants:
        check(scn, step_size)
        return
    rows = np.unique(np.stack([np.asarray(v, float) for v in plants.values()], axis=1), axis=0)
    if list(plants) == ["k_e"] and np.all(np.isfinite(rows)):
        # k_e enters the rules only through k_e > 0 and the step rate, which grows with it: its
        # extremes decide for every value between them (a curve's hundreds of plants in two checks)
        rows = rows[[0, -1]]
    for row in rows:
        values = dict(zip(plants, map(float, row)))
        try:
            check(vary(scn, values, model), step_size)
        except InputError as err:
            raise InputError(f"{where} {', '.join(f'{k}={v:g}' for k, v in values.items())}: {err}") from None


@jax.jit  # one program for the eager checks (op by op, a robot's mass matrix was some 40 programs)
def step_rate(scn: Scenario) -> Array:
    """The stiffest closed-loop rate times the integrator step (each system's rule: planar_system,
    spatial_system); jittable. The step is stable and accurate while this stays below
    STABLE_STEP[scn.integrator]."""
    from diffforce.simulation.system import system_of
    return system_of(scn).step_rate(scn)


def accurate_substeps(scn: Scenario) -> int:
    """The fewest integrator steps per control period (at least the scenario's) that keep step_rate
    within STABLE_STEP for every plant of scn (any leading axes): where a study asks about the
    controller, the plant must be integrated accurately, not at the controller's period."""
    rate = float(np.max(np.asarray(step_rate(scn)))) * scn.substeps
    return max(int(scn.substeps), int(np.ceil(rate / STABLE_STEP[scn.integrator] - 1e-12)))


def check_step_size(scn: Scenario, dt):
    if dt is None:
        return
    rate = concrete(step_rate(scn))
    limit = STABLE_STEP[scn.integrator]
    if rate is not None and np.any(rate > limit):
        worst = float(np.max(rate))
        need = scn.substeps * worst / limit
        raise InputError(f"dt={float(np.max(dt))!r} s is too large for the stiffest mode: sqrt((k_e + k_p)/m)·dt/substeps = "
                         f"{worst:.3g} exceeds {limit} allowed for {scn.integrator}; use dt <= {float(np.max(dt)) * limit / worst:.3g} s "
                         f"or substeps >= {int(np.ceil(need)) if need < 1e6 else f'{need:.3g}'}")
