"""A scenario: plant, controller, reference, initial state and the static rollout configuration.

`Scenario` is a pytree: its arrays (plant, gains, model, reference, initial state, dt) are traced,
so new values never recompile; its static fields (steps, integrator, control timing, spring law)
select what gets compiled.
"""
import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from . import contact as contact_lib
from . import controllers, robot, surfaces
from .controllers import HybridGains, Model, StiffnessGains
from .reference import Reference, signal
from .vec import Vec2

INTEGRATORS = ("rk4", "semi_implicit_euler")
CONTROL_TIMINGS = ("continuous", "sampled")
# Largest sqrt(stiffness/mass)·h each integrator accepts: RK4 is stable to 2.83 on the imaginary
# axis, semi-implicit Euler to 2; accuracy wants a good margin below both.
STABLE_STEP = {"rk4": 1.0, "semi_implicit_euler": 0.5}
# Beyond these the integrator itself is unstable for the stiffest mode: what it computes is not a
# solution of the equations of motion, even where one-sided contact keeps it bounded.
UNSTABLE_STEP = {"rk4": 2.8, "semi_implicit_euler": 2.0}


class Plant(NamedTuple):
    """The true system: arm, surface and spring environment."""

    arm: robot.Arm
    surface: surfaces.Surface
    contact: contact_lib.Contact


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scenario:
    """Everything one rollout needs.

    Arguments:
        plant: the true arm, surface and environment.
        gains: StiffnessGains or HybridGains; their type selects the control law.
        model: the controller's model (arm, surface, k_e), by default equal to the plant's.
        reference: desired v_d(t) [m] and f_d(t) [N].
        q0, dq0: (2,) initial joint positions [m] and velocities [m/s].
        dt: sample period [s]: one control period, and the spacing of recorded samples.
        steps: number of periods N (static); the rollout covers [0, N·dt].
        integrator: "rk4" or "semi_implicit_euler" (static).
        control: "continuous" (controller inside every integrator stage) or "sampled" (zero-order
            hold over each period) (static).
        delay: whole periods of delay of the sampled controller (static).
        substeps: integrator steps per period, for stiff environments (static).
        spring: "one_sided" (pushes only, default) or "two_sided" (the seed's eq. (1) literally).
        name: label of the scenario (static).
    """

    plant: Plant
    gains: controllers.Gains
    model: Model
    reference: Reference
    q0: Array
    dq0: Array
    dt: Array
    steps: int = dataclasses.field(metadata=dict(static=True))
    integrator: str = dataclasses.field(default="rk4", metadata=dict(static=True))
    control: str = dataclasses.field(default="continuous", metadata=dict(static=True))
    delay: int = dataclasses.field(default=0, metadata=dict(static=True))
    substeps: int = dataclasses.field(default=1, metadata=dict(static=True))
    spring: str = dataclasses.field(default="one_sided", metadata=dict(static=True))
    name: str = dataclasses.field(default="custom", metadata=dict(static=True))

    def replace(self, **changes) -> "Scenario":
        return dataclasses.replace(self, **changes)

    @property
    def duration(self) -> float:
        return float(self.dt) * self.steps

    def astype(self, dtype) -> "Scenario":
        """The same scenario with every floating-point array cast to dtype (float32 runs)."""
        return jax.tree.map(lambda x: jnp.asarray(x, dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, self)


# ---------------------------------------------------------------------------------------------
# Named scenarios (SPEC §3)

def _slanted_start(u, v):
    return jnp.array([(u + v) / math.sqrt(2), (v - u) / math.sqrt(2)])


def _make(name, surface, gains, position, force, q0, duration=10.0, dt=1e-3, **static):
    plant = Plant(robot.arm(), surface, contact_lib.environment(1000.0))
    model = Model(plant.arm, plant.surface, plant.contact.k_e)
    gains = type(gains)(*(jnp.asarray(g, dtype=float) for g in gains))
    return Scenario(
        plant=plant, gains=gains, model=model, reference=Reference(position, force),
        q0=jnp.asarray(q0, dtype=float), dq0=jnp.zeros(2), dt=jnp.asarray(dt, dtype=float),
        steps=steps_for(duration, dt), name=name, **static,
    )


def stiffness_slanted(**static) -> Scenario:
    u_e = 3 / math.sqrt(2)
    return _make("stiffness_slanted", surfaces.plane(45.0, u_e), StiffnessGains(10.0, 10.0),
                 signal(offset=3.0), signal(offset=2.0), _slanted_start(u_e, 5.0), **static)


def hybrid_slanted(**static) -> Scenario:
    u_e = 3 / math.sqrt(2)
    return _make("hybrid_slanted", surfaces.plane(45.0, u_e), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(amplitude=1.0, omega=1.0), signal(rise=1.0, rate=1.0), _slanted_start(u_e, 0.0), **static)


def hybrid_wall(**static) -> Scenario:
    return _make("hybrid_wall", surfaces.wall(3.0), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(amplitude=1.0, omega=1.0), signal(rise=1.0, rate=1.0), [3.0, 0.0], **static)


def stiffness_ellipse(**static) -> Scenario:
    surface = surfaces.ellipse(2.0, 1.0)
    v_target = surface.h(surface.point(jnp.deg2rad(20.0)))[1]  # the point at phi_d = 20°
    return _make("stiffness_ellipse", surface, StiffnessGains(10.0, 10.0),
                 signal(offset=v_target), signal(offset=2.0), [2.0, 0.0], **static)


def hybrid_ellipse(**static) -> Scenario:
    return _make("hybrid_ellipse", surfaces.ellipse(2.0, 1.0), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(amplitude=0.5, omega=1.0), signal(rise=1.0, rate=1.0), [2.0, 0.0], **static)


SCENARIOS = {
    "stiffness_slanted": (stiffness_slanted, "Ex. 9.2-3, Fig. 9.2.7: stiffness control on the 45° plane, v_d = 3 m, f_d = 2 N"),
    "hybrid_slanted": (hybrid_slanted, "Ex. 9.3-1, Fig. 9.3.2: hybrid control on the 45° plane, v_d = sin t, f_d = 1 - e^-t"),
    "hybrid_wall": (hybrid_wall, "Sec. 9.3, Fig. 9.3.1: hybrid control on the wall q1 = 3, v_d = sin t, f_d = 1 - e^-t"),
    "stiffness_ellipse": (stiffness_ellipse, "Ex. 9.2-2 + Table 9.2.1: stiffness control on the ellipse, point at 20°, 2 N"),
    "hybrid_ellipse": (hybrid_ellipse, "Ex. 9.2-2 + Table 9.3.1: hybrid control on the ellipse, v_d = 0.5 sin t, f_d = 1 - e^-t"),
}


def scenario(name: str, **static) -> Scenario:
    """The named scenario of SPEC §3; static options (integrator, control, ...) as keywords."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return SCENARIOS[name][0](**static)


def steps_for(duration: float, dt: float) -> int:
    """Number of periods dt in duration, which must be a whole multiple of dt."""
    for pname, value in (("duration", duration), ("dt", dt)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{pname}={value!r}: must be a positive finite number of seconds")
    steps = round(duration / dt)
    if steps < 1 or abs(steps * dt - duration) > 1e-9 * max(duration, 1.0):
        raise ValueError(f"duration={duration!r} must be a whole positive multiple of dt={dt!r}")
    return steps


# ---------------------------------------------------------------------------------------------
# Parameters by name: one mapping for the command line, the tuner, sweeps and sensitivities.

# name -> (part of Plant / Model, field, conversion from the user's unit)
_ARM_KEYS = {k: ("arm", k) for k in ("m1", "m2", "g", "viscous", "coulomb")}
_SURFACE_KEYS = {
    surfaces.Plane: {"angle_deg": ("surface", "tangent"), "offset": ("surface", "offset")},
    surfaces.Ellipse: {"a": ("surface", "a"), "b": ("surface", "b")},
}
_CONTACT_KEYS = {"k_e": ("contact", "k_e"), "b_e": ("contact", "damping"), "mu": ("contact", "friction")}
_CONVERT = {"angle_deg": surfaces.tangent_at}


# reference part -> prefix of its B-spline coefficients' names (f_d_knot_0, f_d_knot_1, ...)
KNOT_PREFIX = {"position": "v_d_knot_", "force": "f_d_knot_"}


def knot_names(scn: Scenario) -> list[str]:
    """Names of the B-spline coefficients of the scenario's references, where they have them."""
    return [f"{prefix}{i}" for part, prefix in KNOT_PREFIX.items()
            if getattr(scn.reference, part).knots is not None
            for i in range(getattr(scn.reference, part).knots.shape[-1])]


def with_knots(scn: Scenario, part: str, n: int, step: float) -> Scenario:
    """The scenario with n zero B-spline coefficients, h = step [s] apart, added to a reference."""
    if part not in KNOT_PREFIX:
        raise ValueError(f"reference part {part!r} is not one of {', '.join(KNOT_PREFIX)}")
    if not (isinstance(n, int) and n >= 1) or not (np.isfinite(step) and step > 0):
        raise ValueError(f"knots of {part}: n={n!r} must be a positive integer and step={step!r} a positive number of seconds")
    sig = getattr(scn.reference, part)
    sig = sig._replace(knots=jnp.zeros(n, sig.offset.dtype), knot_step=jnp.asarray(step, sig.offset.dtype))
    return scn.replace(reference=scn.reference._replace(**{part: sig}))


def parameter_names(scn: Scenario) -> list[str]:
    """Every name `with_params` accepts for this scenario."""
    gains = list(type(scn.gains)._fields)
    plant = [*_ARM_KEYS, *_SURFACE_KEYS[type(scn.plant.surface)], *_CONTACT_KEYS]
    model = [f"{k}_model" for k in (*_ARM_KEYS, *_SURFACE_KEYS[type(scn.model.surface)], "k_e")]
    return gains + plant + model + knot_names(scn)


def _knot(key: str) -> tuple[str, int] | None:
    for part, prefix in KNOT_PREFIX.items():
        if key.startswith(prefix) and key[len(prefix):].isdigit():
            return part, int(key[len(prefix):])
    return None


def _set(tree, part, field, value):
    sub = getattr(tree, part)
    dtype = jax.tree.leaves(sub)[-1].dtype  # absent terms take the dtype of their neighbours
    value = jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), value)
    return tree._replace(**{part: sub._replace(**{field: value})})


def with_params(scn: Scenario, **values) -> Scenario:
    """The scenario with parameters changed by name; works on traced values (grad, vmap).

    Gains: kp, kv (stiffness) or kTp, kTv, kNp, kNv (hybrid). Plant: m1, m2, g, viscous, coulomb
    [kg, m/s², N s/m, N], k_e [N/m], b_e [N s/m], mu, and the surface's angle_deg [deg] and offset [m]
    (plane) or a, b [m] (ellipse). A plant parameter also sets the controller's model, unless the
    same call gives `<name>_model` too (e.g. k_e=3000, k_e_model=1000). The references' B-spline
    coefficients, where the scenario has them (`with_knots`), are f_d_knot_0, ... and v_d_knot_0, ...
    """
    allowed = parameter_names(scn)
    unknown = [k for k in values if k not in allowed]
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r} for scenario {scn.name!r}; allowed: {', '.join(allowed)}")
    gains, plant, model = scn.gains, scn.plant, scn.model
    plant_keys = {**_ARM_KEYS, **_SURFACE_KEYS[type(plant.surface)], **_CONTACT_KEYS}
    model_keys = {**_ARM_KEYS, **_SURFACE_KEYS[type(model.surface)], "k_e": (None, "k_e")}
    reference = scn.reference
    for key, value in values.items():
        value = _CONVERT.get(key.removesuffix("_model"), lambda x: x)(value)
        if _knot(key):
            part, i = _knot(key)
            sig = getattr(reference, part)
            reference = reference._replace(**{part: sig._replace(knots=sig.knots.at[i].set(jnp.asarray(value, sig.knots.dtype)))})
            continue
        if key in type(gains)._fields:
            gains = gains._replace(**{key: jnp.asarray(value, dtype=getattr(gains, key).dtype)})
            continue
        base = key.removesuffix("_model")
        if key in plant_keys:
            plant = _set(plant, *plant_keys[key], value)
        if base in model_keys and (key.endswith("_model") or f"{key}_model" not in values):
            part, field = model_keys[base]
            if part is None:
                model = model._replace(k_e=jnp.asarray(value, dtype=model.k_e.dtype))
            else:
                model = _set(model, part, field, value)
    return scn.replace(gains=gains, plant=plant, model=model, reference=reference)


def get_param(scn: Scenario, key: str) -> Array:
    """Current value of a named parameter, in the unit `with_params` takes."""
    if key in type(scn.gains)._fields:
        return getattr(scn.gains, key)
    if _knot(key) and key in knot_names(scn):
        part, i = _knot(key)
        return getattr(scn.reference, part).knots[i]
    base, tree = (key.removesuffix("_model"), scn.model) if key.endswith("_model") else (key, scn.plant)
    keys = {**_ARM_KEYS, **_SURFACE_KEYS[type(tree.surface)], **_CONTACT_KEYS}
    if key not in parameter_names(scn):
        raise ValueError(f"unknown parameter {key!r} for scenario {scn.name!r}; allowed: {', '.join(parameter_names(scn))}")
    if tree is scn.model and base == "k_e":
        return scn.model.k_e
    part, field = keys[base]
    value = getattr(getattr(tree, part), field)
    return jnp.rad2deg(getattr(tree, part).angle) if base == "angle_deg" else value


# ---------------------------------------------------------------------------------------------
# Eager validation (SPEC §9): only values that are concrete here are checked.

def _concrete(x):
    try:
        return np.asarray(x)
    except jax.errors.TracerArrayConversionError:
        return None


def _require(name, value, ok, allowed):
    if value is None:  # an absent term
        return None
    v = _concrete(value)
    if v is not None and not np.all(ok(v)):
        shown = v.item() if v.size == 1 else v.tolist()
        raise ValueError(f"{name}={shown!r} is invalid: must be {allowed}")
    return v


_POSITIVE, _NONNEG = (lambda v: v > 0), (lambda v: v >= 0)


def _rules(scn: Scenario) -> list:
    """(name, value, ok, allowed) of every parameter rule of SPEC §9; ok works on NumPy and JAX
    arrays alike, so `check` (eager, with messages) and `valid` (traced) apply the same rules."""
    rules = []
    for who, arm in (("", scn.plant.arm), ("_model", scn.model.arm)):
        rules += [(f"m1{who}", arm.m1, _POSITIVE, "> 0 kg"), (f"m2{who}", arm.m2, _POSITIVE, "> 0 kg"),
                  (f"viscous{who}", arm.viscous, _NONNEG, ">= 0 N s/m"), (f"coulomb{who}", arm.coulomb, _NONNEG, ">= 0 N"),
                  (f"slip_speed{who}", arm.slip_speed, _POSITIVE, "> 0 m/s")]
    contact = scn.plant.contact
    rules += [("k_e", contact.k_e, _POSITIVE, "> 0 N/m"), ("k_e_model", scn.model.k_e, _POSITIVE, "> 0 N/m"),
              ("b_e", contact.damping, _NONNEG, ">= 0 N s/m"), ("mu", contact.friction, _NONNEG, ">= 0"),
              ("slip_speed", contact.slip_speed, _POSITIVE, "> 0 m/s"), ("dt", scn.dt, _POSITIVE, "> 0 s")]
    for who, surface in (("", scn.plant.surface), ("_model", scn.model.surface)):
        if isinstance(surface, surfaces.Ellipse):
            rules += [(f"a{who}", surface.a, _POSITIVE, "> 0 m"), (f"b{who}", surface.b, _POSITIVE, "> 0 m")]
    for name in type(scn.gains)._fields:
        rule, allowed = (_POSITIVE, "> 0 (u_d = u_e + f_d/kp)") if name == "kp" else (_NONNEG, ">= 0")
        rules.append((name, getattr(scn.gains, name), rule, allowed))
    return rules


def valid(scn: Scenario) -> Array:
    """True where every parameter obeys `check`'s rules (the step size and the start excepted);
    jittable, for traced values (vmap over plants, sweep rows), where `check` cannot see them."""
    ok = jnp.ones((), bool)
    for leaf in jax.tree.leaves(scn):
        ok = ok & jnp.all(jnp.isfinite(leaf))
    for _, value, rule, _ in _rules(scn):
        if value is not None:
            ok = ok & jnp.all(rule(value))
    for surface in (scn.plant.surface, scn.model.surface):
        if isinstance(surface, surfaces.Ellipse):
            ok = ok & (jnp.abs(surface.a - surface.b) > 1e-6 * jnp.maximum(jnp.abs(surface.a), jnp.abs(surface.b)))
    return ok


def check(scn: Scenario, step_size: bool = True) -> Scenario:
    """Raise ValueError naming the parameter, its value and what is allowed; return scn.

    step_size=False skips the step-size rule (sweeps report it per row instead, as `dt_ok`).
    """
    if scn.integrator not in INTEGRATORS:
        raise ValueError(f"integrator={scn.integrator!r} is not one of {INTEGRATORS}")
    if scn.control not in CONTROL_TIMINGS:
        raise ValueError(f"control={scn.control!r} is not one of {CONTROL_TIMINGS}")
    if scn.spring not in contact_lib.SPRING_LAWS:
        raise ValueError(f"spring={scn.spring!r} is not one of {contact_lib.SPRING_LAWS}")
    for name, value in (("steps", scn.steps), ("substeps", scn.substeps)):
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}={value!r} is invalid: must be a positive integer")
    if not isinstance(scn.delay, int) or scn.delay < 0:
        raise ValueError(f"delay={scn.delay!r} is invalid: must be a non-negative integer number of periods")
    if scn.delay and scn.control != "sampled":
        raise ValueError(f"delay={scn.delay!r} needs control='sampled', not {scn.control!r}")

    for path, leaf in jax.tree_util.tree_flatten_with_path(scn)[0]:
        _require(jax.tree_util.keystr(path).lstrip("."), leaf, np.isfinite, "finite")
    values = {}
    for name, value, ok, allowed in _rules(scn):
        values[name] = _require(name, value, ok, allowed)
    dt = values["dt"]
    for who, surface in (("", scn.plant.surface), ("_model", scn.model.surface)):
        a, b = values.get(f"a{who}"), values.get(f"b{who}")
        if a is not None and b is not None and np.any(np.isclose(a, b, rtol=1e-6)):
            raise ValueError(f"a{who}={a.item()!r}, b{who}={b.item()!r}: the semi-axes must differ (on a circle v vanishes)")

    for part in ("position", "force"):
        sig = getattr(scn.reference, part)
        if sig.knots is not None:
            step = _require(f"{part} knot_step", sig.knot_step, _POSITIVE, "> 0 s")
            if step is not None and dt is not None and np.any(step < dt * (1 - 1e-9)):
                raise ValueError(f"{part} knot_step={float(np.min(step))!r} s is shorter than dt={float(np.max(dt))!r} s: "
                                 "a reference's B-spline coefficients must be at least one control period apart")
    if step_size:
        _check_step_size(scn, dt)
    q0 = _concrete(scn.q0)
    if q0 is not None:
        for who, surface in (("plant", scn.plant.surface), ("model", scn.model.surface)):
            if not bool(surface.valid(Vec2.of(q0))):
                raise ValueError(f"q0={q0.tolist()!r} lies outside the valid region of the {who} surface "
                                 f"{type(surface).__name__} (q1 > 0 and v monotone along the surface)")
        if isinstance(scn.gains, HybridGains):
            det = float(np.linalg.det(np.asarray(surfaces.jacobian(scn.model.surface, Vec2.of(q0)))))
            if abs(det) < 1e-9:
                raise ValueError(f"q0={q0.tolist()!r}: the task Jacobian is singular (det J = {det:.3g}); the hybrid controller needs J⁻¹")
    return scn


def check_plants(scn: Scenario, k_e) -> None:
    """check() for each plant stiffness k_e the controller does not know (its model keeps its own),
    naming the k_e of the first plant that fails: for commands that vary the plant's k_e."""
    model_k_e = get_param(scn, "k_e_model")
    for ke in np.unique(np.asarray(k_e, float)):
        try:
            check(with_params(scn, k_e=float(ke), k_e_model=model_k_e))
        except ValueError as err:
            raise ValueError(f"--ke {float(ke):g}: {err}") from None


def step_rate(scn: Scenario) -> Array:
    """The stiffest closed-loop rate times the integrator step, max(sqrt(k/m), b/m)·dt/substeps; jittable.

    The step is stable and accurate while this stays below STABLE_STEP[scn.integrator]. Stiffness
    control adds k_p to the spring k_e; Table 9.3.1 closes its loops at the gains times m1, the
    force loop scaled by the model's k_e error.
    """
    k_e, b_e, arm = scn.plant.contact.k_e, scn.plant.contact.damping, scn.plant.arm
    b_e = jnp.zeros_like(k_e) if b_e is None else b_e
    g = scn.gains
    if isinstance(g, StiffnessGains):
        stiff, damp = k_e + g.kp, b_e + g.kv
    else:
        ratio = k_e / scn.model.k_e
        stiff = arm.m1 * jnp.maximum(g.kTp, ratio * g.kNp) + k_e
        damp = arm.m1 * jnp.maximum(g.kTv, ratio * g.kNv) + b_e
    m = jnp.minimum(arm.m1, arm.m1 + arm.m2)
    return jnp.maximum(jnp.sqrt(stiff / m), damp / m) * scn.dt / scn.substeps


def _check_step_size(scn: Scenario, dt):
    if dt is None:
        return
    rate = _concrete(step_rate(scn))
    limit = STABLE_STEP[scn.integrator]
    if rate is not None and np.any(rate > limit):
        worst = float(np.max(rate))
        need = scn.substeps * worst / limit
        raise ValueError(f"dt={float(np.max(dt))!r} s is too large for the stiffest mode: sqrt((k_e + k_p)/m)·dt/substeps = "
                         f"{worst:.3g} exceeds {limit} allowed for {scn.integrator}; use dt <= {float(np.max(dt)) * limit / worst:.3g} s "
                         f"or substeps >= {int(np.ceil(need)) if need < 1e6 else f'{need:.3g}'}")
