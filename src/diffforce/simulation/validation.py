"""Validation of a scenario (docs/spec.md §9): eager with messages (`check`), traced (`valid`), and the
integrator's step-size rule."""
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control import operational
from diffforce.control import controllers
from diffforce.errors import InputError
from diffforce.fields import POSITIVE
from diffforce.physics import arms, contact as contact_lib, spatial, surfaces
from diffforce.physics.spatial import SpatialArm
from diffforce.physics.vec import Vec2, inverse2, matvec
from diffforce.simulation import spatial_system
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
    for _, arm in _spatial_arms(scn):
        ok = ok & jnp.all(jnp.stack([jnp.all(part) for part in spatial.consistent_bodies(arm)]))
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
    if isinstance(scn.plant.arm, SpatialArm):
        return _check_spatial(scn, step_size)
    for who, arm in (("plant", scn.plant.arm), ("model", scn.model.arm)):
        if len(arm.masses) != 2:
            raise InputError(f"the {who} arm has {len(arm.masses)} links: rollouts and controllers need two "
                             "(a planar task has two coordinates; redundant arms are not implemented)")
    _check_static(scn)
    values = _check_values(scn)
    dt = values["dt"]
    for who, surface in (("", scn.plant.surface), ("_model", scn.model.surface)):
        a, b = values.get(f"a{who}"), values.get(f"b{who}")
        if a is not None and b is not None and np.any(np.isclose(a, b, rtol=1e-6)):
            raise InputError(f"a{who}={a.item()!r}, b{who}={b.item()!r}: the semi-axes must differ (on a circle v vanishes)")

    for part in ("position", "force"):
        sig = getattr(scn.reference, part)
        if sig.knots is not None:
            step = _require(f"{part} knot_step", sig.knot_step, POSITIVE.ok, "> 0 s")
            if step is not None and dt is not None and np.any(step < dt * (1 - 1e-9)):
                raise InputError(f"{part} knot_step={float(np.min(step))!r} s is shorter than dt={float(np.max(dt))!r} s: "
                                 "a reference's B-spline coefficients must be at least one control period apart")
    if step_size:
        _check_step_size(scn, dt)
    q0 = _concrete(scn.q0)
    if q0 is not None:
        for who, part in (("plant", scn.plant), ("model", scn.model)):
            if not bool(part.task.valid(Vec2.of(q0))):
                raise InputError(f"q0={q0.tolist()!r} puts the end effector at {np.asarray(part.arm.tip(Vec2.of(q0))).round(6).tolist()}, "
                                 f"outside the valid region of the {who} surface {type(part.surface).__name__} "
                                 "(x > 0 and v monotone along the surface)")
            reach = float(arms.manipulability(part.arm, Vec2.of(q0)))
            if reach < SINGULAR:
                raise InputError(f"q0={q0.tolist()!r} is {reach:.3g} from a singular configuration of the {who} arm "
                                 f"(|det J_p| over its largest value; at least {SINGULAR} needed): the arm is nearly "
                                 "stretched out or folded; start away from it")
            if who == "plant":
                depth = float(part.task.depth(Vec2.of(q0)))
                if depth > START_DEPTH:
                    raise InputError(f"q0={q0.tolist()!r} starts {depth:.4g} m inside the plant surface (an initial spring "
                                     f"force of {float(part.contact.k_e) * depth:.4g} N): start on or outside it (at most "
                                     f"{START_DEPTH} m inside)")
        controllers.law_of(scn.gains).check_start(scn.gains, scn.model, q0)
    return scn


def _check_static(scn: Scenario) -> None:
    if scn.substeps > MAX_SUBSTEPS:
        raise InputError(f"substeps={scn.substeps!r} is invalid: at most {MAX_SUBSTEPS} (each is unrolled into the compiled "
                         "step, so compile time grows with them); use a smaller dt instead")
    if not isinstance(scn.delay, int) or scn.delay < 0:
        raise InputError(f"delay={scn.delay!r} is invalid: must be a non-negative integer number of periods")
    if scn.delay > MAX_DELAY:
        raise InputError(f"delay={scn.delay!r} is invalid: at most {MAX_DELAY} periods (the delay line is carried and "
                         f"linearised as 2·delay states)")
    if scn.delay and scn.control != "sampled":
        raise InputError(f"delay={scn.delay!r} needs control='sampled', not {scn.control!r}")


def _check_values(scn: Scenario) -> dict:
    """Every parameter finite and within its rule; returns the concrete values by name."""
    named = [(f.name, value_of(scn, f)) for f in table(scn).values()] + [("dt", scn.dt)]
    for name, value in named:  # named by the parameter first, then every other leaf by its path
        _require(name, value, np.isfinite, "finite")
    for path, leaf in _must_be_finite(scn):
        _require(path, leaf, np.isfinite, "finite")
    return {name: _require(name, value, ok, allowed) for name, value, ok, allowed in _rules(scn)}


def _spatial_arms(scn: Scenario):
    """(suffix, arm) of the plant's and the model's spatial arms (none for a planar scenario)."""
    if isinstance(scn.plant.arm, SpatialArm):
        yield "", scn.plant.arm
    if isinstance(scn.model.arm, SpatialArm):
        yield "_model", scn.model.arm


def _check_consistency(scn: Scenario) -> None:
    """The physical-consistency rule (spatial.consistent_bodies) on concrete arms, with a message
    naming the parameter or the link that breaks it (valid() applies the same rule traced)."""
    for who, arm in _spatial_arms(scn):
        parts = [_concrete(getattr(arm, key)) for key in ("mass", "inertia", "armature", "payload_mass")]
        if any(v is None for v in parts):
            continue
        mass, inertia, armature, payload = parts
        mass_ok, inertia_ok, payload_ok = spatial.consistent_bodies(
            arm.replace(mass=mass, inertia=inertia, armature=armature, payload_mass=payload))
        if not np.all(payload_ok):
            raise InputError(f"payload{who}={float(np.min(payload))!r} is invalid: must be >= 0 kg")
        for bad, ok in ((0, mass_ok), (1, inertia_ok)):
            if np.all(ok):
                continue
            at = tuple(np.argwhere(~np.broadcast_to(ok, mass.shape))[0])
            i, link = at[-1], f"link {arm.links[at[-1]]!r} (moved by joint {arm.names[at[-1]]!r})"
            if bad == 0:
                raise InputError(f"mass_{i + 1}{who}={mass[at].item()!r} kg of {link} is invalid: must be > 0 kg, or 0 "
                                 f"where armature_{i + 1}{who} > 0 (={armature[at].item()!r}) and the link has no inertia")
            I = inertia[at]
            raise InputError(f"the inertia of {link}{' in the model' if who else ''} is not physically consistent: its "
                             f"principal moments are {np.linalg.eigvalsh(0.5 * (I + I.T)).tolist()} kg m² "
                             f"(symmetric part); it must be {spatial.CONSISTENCY}")


# How far inside the surface a spatial arm's tip may start [m] (k_e = 2·10⁴ N/m: 200 N).
SPATIAL_START_DEPTH = 0.01


def _check_spatial(scn: Scenario, step_size: bool) -> Scenario:
    """check() for a spatial arm: sizes, parameter rules, the start (inside the surface, beyond a
    joint limit, near a singular Jacobian) and the step size."""
    if scn.spring != "one_sided":
        raise InputError(f"spring={scn.spring!r}: a spatial arm's tip contact is one-sided (a surface pushes, never pulls)")
    if type(scn.gains) not in operational.LAWS:
        raise InputError(f"gains of type {type(scn.gains).__name__} are no law of spatial arms; a spatial arm takes one "
                         f"of {', '.join(t.__name__ for t in operational.LAWS)}")
    n = scn.plant.arm.dof
    for who, size in (("model arm", scn.model.arm.dof), ("q0", scn.q0.shape[-1]), ("dq0", scn.dq0.shape[-1]),
                      ("reference posture", scn.reference.posture.shape[-1])):
        if size != n:
            raise InputError(f"{who} has {size} joints; the plant arm {scn.plant.arm.name!r} has {n}")
    _check_static(scn)
    values = _check_values(scn)
    _check_consistency(scn)
    q0 = _concrete(scn.q0)
    if q0 is not None and q0.ndim == 1:
        arm = scn.plant.arm
        lower, upper = np.asarray(arm.lower), np.asarray(arm.upper)
        for i in np.flatnonzero((q0 < lower - 1e-12) | (q0 > upper + 1e-12)):
            raise InputError(f"q0[{i}]={q0[i]:.6g} is beyond the limits [{lower[i]:.6g}, {upper[i]:.6g}] of joint "
                             f"{arm.names[i]!r}")
        contact = spatial_system.measure(scn, scn.q0, scn.dq0)
        depth = float(contact.depth)
        if depth > SPATIAL_START_DEPTH:
            raise InputError(f"q0 starts the tool tip {depth:.4g} m inside the plant surface (an initial spring force of "
                             f"{float(contact.normal_force):.4g} N): start on or outside it (at most {SPATIAL_START_DEPTH} m inside)")
        for who, part in (("plant", scn.plant), ("model", scn.model)):
            reach = float(spatial.manipulability(part.arm, scn.q0))
            if not reach >= SINGULAR:
                raise InputError(f"q0 is {reach:.3g} from a singular configuration of the {who} arm (manipulability, "
                                 f"at least {SINGULAR} needed): start away from it")
    if step_size:
        _check_step_size(scn, values["dt"])
    return scn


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


def step_rate(scn: Scenario) -> Array:
    """The stiffest closed-loop rate times the integrator step, max(sqrt(k/m), b/m)·dt/substeps; jittable.

    The step is stable and accurate while this stays below STABLE_STEP[scn.integrator]. m is the
    smallest mass the end effector presents at the start, the smallest eigenvalue of the task-space
    inertia (J_p M⁻¹ J_pᵀ)⁻¹ (m1 for the Cartesian arm). Stiffness control adds k_p to the spring
    k_e; Table 9.3.1 closes its loops at the gains times m, the force loop scaled by the model's k_e
    error (its damping kNv is not: ḟ_n is manufactured with the model's k_e).
    """
    if isinstance(scn.plant.arm, SpatialArm):
        return _spatial_step_rate(scn)
    k_e, b_e = scn.plant.contact.k_e, scn.plant.contact.damping
    b_e = jnp.zeros_like(k_e) if b_e is None else b_e
    m = smallest_task_mass(scn.plant.arm, Vec2.of(scn.q0))
    stiff, damp = controllers.law_of(scn.gains).rates(scn.gains, m, k_e, b_e, scn.model.contact.k_e)
    return jnp.maximum(jnp.sqrt(stiff / m), damp / m) * scn.dt / scn.substeps


def accurate_substeps(scn: Scenario) -> int:
    """The fewest integrator steps per control period (at least the scenario's) that keep step_rate
    within STABLE_STEP for every plant of scn (any leading axes): where a study asks about the
    controller, the plant must be integrated accurately, not at the controller's period."""
    rate = float(np.max(np.asarray(step_rate(scn)))) * scn.substeps
    return max(int(scn.substeps), int(np.ceil(rate / STABLE_STEP[scn.integrator] - 1e-12)))


def _spatial_step_rate(scn: Scenario) -> Array:
    """step_rate of a spatial arm at its start: the contact spring (and the controller's own
    stiffness along the normal) against the smallest mass the tool presents, 1/tr(J_v M⁻¹ J_vᵀ) (a
    lower bound of the smallest eigenvalue of the task-space inertia, without an eigen-solver); the
    joint-level rates of the gains, the joint damping against each joint's own inertia M_ii."""
    arm, g, q = scn.plant.arm, scn.gains, scn.q0
    M = spatial.mass_matrix(arm, q)
    J = spatial.tool_jacobian(arm, q)[:3]
    m = 1.0 / jnp.sum(J * spatial.solve_spd(M, J.T).T)
    M_ii = jnp.diagonal(M)
    k_e, b_e = scn.plant.contact.k_e, scn.plant.contact.damping
    stiff, damp = k_e, (jnp.zeros_like(k_e) if b_e is None else b_e)
    law_stiff, law_damp, law_rates = operational.law_of(g).rates(g, operational.StartInertia(m, M_ii, k_e, scn.model.contact.k_e))
    stiff, damp = stiff + law_stiff, damp + law_damp
    rates = [jnp.max(arm.damping / M_ii), *law_rates]
    rates += [jnp.sqrt(stiff / m), damp / m]
    return jnp.max(jnp.stack(rates)) * scn.dt / scn.substeps


def smallest_task_mass(arm, q) -> Array:
    """Smallest eigenvalue of the task-space inertia (J_p M⁻¹ J_pᵀ)⁻¹ at q [kg], in closed form for a
    symmetric 2×2 (no LAPACK call: sweep rows run it inside shard_map, where eig deadlocked)."""
    M_inv, J = inverse2(arms.mass_matrix(arm, q)), arms.tip_jacobian(arm, q)
    JMi = [matvec(M_inv, Vec2(J[r][0], J[r][1])) for r in range(2)]  # rows of (M⁻¹ J_pᵀ)ᵀ
    a, b, c = (J[0][0] * JMi[0][0] + J[0][1] * JMi[0][1], J[0][0] * JMi[1][0] + J[0][1] * JMi[1][1],
               J[1][0] * JMi[1][0] + J[1][1] * JMi[1][1])
    return 1.0 / (0.5 * (a + c) + jnp.sqrt(0.25 * (a - c) ** 2 + b**2))


def _check_step_size(scn: Scenario, dt):
    if dt is None:
        return
    rate = _concrete(step_rate(scn))
    limit = STABLE_STEP[scn.integrator]
    if rate is not None and np.any(rate > limit):
        worst = float(np.max(rate))
        need = scn.substeps * worst / limit
        raise InputError(f"dt={float(np.max(dt))!r} s is too large for the stiffest mode: sqrt((k_e + k_p)/m)·dt/substeps = "
                         f"{worst:.3g} exceeds {limit} allowed for {scn.integrator}; use dt <= {float(np.max(dt)) * limit / worst:.3g} s "
                         f"or substeps >= {int(np.ceil(need)) if need < 1e6 else f'{need:.3g}'}")
