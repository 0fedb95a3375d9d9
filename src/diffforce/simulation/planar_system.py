"""The planar arms as a System (simulation/system.py): the seed's Cartesian arm and the revolute
arm (physics/arms.py) on a surface of the plane, their equations of motion, the sample's columns,
the eager checks and the step-size rule particular to them.

    M(q) q̈ + V_m(q, q̇) q̇ + G(q) + F(q̇) + Jᵀ(q) f = τ

Each sample is a flat dict of scalars named as the CSV columns of `diffforce simulate`: t, q1, q2,
dq1, dq2, u, v, f_n, f_t, tau1, tau2, v_d, f_d (and u_d for stiffness control; manipulability for
arms that can reach a singular J, such as the revolute arm: |det J_p| over its largest value).
"""
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control import controllers
from diffforce.control.signals import Reference, signal
from diffforce.errors import InputError
from diffforce.fields import POSITIVE
from diffforce.physics import arms, surfaces
from diffforce.physics import contact as contact_lib
from diffforce.physics.vec import Vec2, inverse2, matvec, solve2
from diffforce.simulation import validation
from diffforce.simulation.integrators import integrate_period
from diffforce.simulation.samples import SCALARS, Sample
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import Step

ARM = arms.Arm  # the arms it simulates: the seed's planar two-link arms
NAME = "planar"
START_DEPTH = validation.START_DEPTH
POSITION_UNIT = ("m", 1.0)
LOOP_ON_CPU = False  # its step fuses into one kernel: vmap vectorises the lanes
STUDY_COLUMNS = ()
EFFORT_LIMITED = False  # no actuator limits: the commanded force is applied as it is
REST_BY_APPROACH = False  # its held loop's rest is solved from the equations of motion (q̈ = 0 at q̇ = 0)
FROM_URDF = False  # its arm is no URDF robot: an identification does not describe it
GRADIENT_COST = 5.0  # a value and gradient / a loss (benchmarks/bench_tuning.py, reverse mode)
COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "u", "v", "f_n", "f_t", "tau1", "tau2", "v_d", "f_d", "u_d", "manipulability")


def dof(arm) -> int:
    return 2


def planned_rate(arm, batched: bool) -> tuple[float, str]:
    """Integrator steps per second planned for studies (studies/budget.py), and their benchmark:
    a batch's rollouts together (twice bench_sweep.py's two-pass rate) or one alone (bench_rollout.py)."""
    if batched:
        return 2e8, "a planar arm (benchmarks/bench_sweep.py)"
    return 2.2e7, "a planar arm (benchmarks/bench_rollout.py)"


def gravity(arm, q) -> Array:
    return arms.gravity(arm, Vec2(*q))


def held(scn: Scenario, t) -> Scenario:
    """The scenario with both references held at their values at t."""
    ref = scn.reference
    return scn.replace(reference=Reference(signal(offset=ref.position(t)), signal(offset=ref.force(t))))


def columns(traj) -> list[str]:
    return [k for k in COLUMNS if k in traj]


def describe(arm) -> str:
    return type(arm).__name__


def start_depth(scn: Scenario):
    """How far inside the plant's surface the start is [m] (negative: outside)."""
    return scn.plant.task.depth(Vec2.of(scn.q0))


def sample_width(arm) -> int:
    """How many columns a sample has (for memory estimates before a rollout)."""
    return len(COLUMNS)


def valid_bodies(scn: Scenario) -> Array:
    """The traced physical rules beyond the parameter table's: none for the planar arms (their
    masses are points, checked positive by the table)."""
    return jnp.ones((), bool)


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


def continuous_field(scn: Scenario):
    """(t, q, q̇) -> (q̇, q̈) of the continuously controlled loop (for its linearisation)."""
    return vector_field(scn, None, inverse_mass(scn))


def advance(scn: Scenario, t, q, dq, held_tau, inv_mass):
    """Integrate a planar arm over one period dt in `substeps` steps."""
    return integrate_period(scn, vector_field(scn, held_tau, inv_mass), t, q, dq, as_loop=False)


def _sample(scn: Scenario, t, q, dq, tau, f, desired) -> Sample:
    u, v = scn.plant.task.h(q)
    extra = {"u": u, **{k: x for k, x in desired.items() if k not in SCALARS}}
    if scn.plant.arm.can_be_singular:  # how far from a singular J_p: the rollout's own flag
        extra["manipulability"] = arms.manipulability(scn.plant.arm, q)
    return Sample(t, tuple(q), tuple(dq), tuple(tau), None, f[0], f[1], desired["f_d"], v, desired["v_d"], extra)


def step(scn: Scenario) -> Step:
    inv_mass = inverse_mass(scn)

    def control(s, t, q, dq, state):
        tau, f, desired = controlled(s, t, q, dq)
        return state, tau, f, desired
    return Step(lambda s: (), control, lambda s, tau: tau,
                 lambda s, t, q, dq, held, state: advance(s, t, q, dq, held, inv_mass),
                 lambda s, t, q, dq, tau, command, f, desired: _sample(s, t, q, dq, tau, f, desired),
                 lambda s: (Vec2.of(s.q0), Vec2.of(s.dq0)), peel_first=True)


def check(scn: Scenario, step_size: bool = True) -> Scenario:
    """check() for a planar arm, after validation's common checks: two links, the parameter rules,
    the ellipse's axes, the references' knots, the step size and the start (the surface's valid
    region, a singular J, a start too far inside the surface, what the law needs)."""
    if scn.sensors is not None:
        raise InputError("sensors are an option of robot (URDF) scenarios; the planar arms' loop is the seed's, "
                         "with ideal sensing")
    for who, arm in (("plant", scn.plant.arm), ("model", scn.model.arm)):
        if len(arm.masses) != 2:
            raise InputError(f"the {who} arm has {len(arm.masses)} links: rollouts and controllers need two "
                             "(a planar task has two coordinates; redundant arms are not implemented)")
    validation.check_static(scn)
    values = validation.check_values(scn)
    dt = values["dt"]
    for who in ("", "_model"):
        a, b = values.get(f"a{who}"), values.get(f"b{who}")
        if a is not None and b is not None and np.any(np.isclose(a, b, rtol=1e-6)):
            raise InputError(f"a{who}={a.item()!r}, b{who}={b.item()!r}: the semi-axes must differ (on a circle v vanishes)")

    for part in ("position", "force"):
        sig = getattr(scn.reference, part)
        if sig.knots is not None:
            step_ = validation.require(f"{part} knot_step", sig.knot_step, POSITIVE.ok, "> 0 s")
            if step_ is not None and dt is not None and np.any(step_ < dt * (1 - 1e-9)):
                raise InputError(f"{part} knot_step={float(np.min(step_))!r} s is shorter than dt={float(np.max(dt))!r} s: "
                                 "a reference's B-spline coefficients must be at least one control period apart")
    if step_size:
        validation.check_step_size(scn, dt)
    q0 = validation.concrete(scn.q0)
    if q0 is not None:
        for who, part in (("plant", scn.plant), ("model", scn.model)):
            if not bool(part.task.valid(Vec2.of(q0))):
                raise InputError(f"q0={q0.tolist()!r} puts the end effector at {np.asarray(part.arm.tip(Vec2.of(q0))).round(6).tolist()}, "
                                 f"outside the valid region of the {who} surface {type(part.surface).__name__} "
                                 "(x > 0 and v monotone along the surface)")
            reach = float(arms.manipulability(part.arm, Vec2.of(q0)))
            if reach < validation.SINGULAR:
                raise InputError(f"q0={q0.tolist()!r} is {reach:.3g} from a singular configuration of the {who} arm "
                                 f"(|det J_p| over its largest value; at least {validation.SINGULAR} needed): the arm is nearly "
                                 "stretched out or folded; start away from it")
            if who == "plant":
                depth = float(part.task.depth(Vec2.of(q0)))
                if depth > START_DEPTH:
                    raise InputError(f"q0={q0.tolist()!r} starts {depth:.4g} m inside the plant surface (an initial spring "
                                     f"force of {float(part.contact.k_e) * depth:.4g} N): start on or outside it (at most "
                                     f"{START_DEPTH} m inside)")
        controllers.law_of(scn.gains).check_start(scn.gains, scn.model, q0)
    return scn


def step_rate(scn: Scenario) -> Array:
    """The stiffest closed-loop rate times the integrator step, max(sqrt(k/m), b/m)·dt/substeps; jittable.

    m is the smallest mass the end effector presents at the start, the smallest eigenvalue of the
    task-space inertia (J_p M⁻¹ J_pᵀ)⁻¹ (m1 for the Cartesian arm); the law adds its own stiffness
    and damping (controllers.PlanarLaw.rates).
    """
    k_e, b_e = scn.plant.contact.k_e, scn.plant.contact.damping
    b_e = jnp.zeros_like(k_e) if b_e is None else b_e
    m = smallest_task_mass(scn.plant.arm, Vec2.of(scn.q0))
    stiff, damp = controllers.law_of(scn.gains).rates(scn.gains, m, k_e, b_e, scn.model.contact.k_e)
    return jnp.maximum(jnp.sqrt(stiff / m), damp / m) * scn.dt / scn.substeps


def smallest_task_mass(arm, q) -> Array:
    """Smallest eigenvalue of the task-space inertia (J_p M⁻¹ J_pᵀ)⁻¹ at q [kg], in closed form for a
    symmetric 2×2 (no LAPACK call: sweep rows run it inside shard_map, where eig deadlocked)."""
    M_inv, J = inverse2(arms.mass_matrix(arm, q)), arms.tip_jacobian(arm, q)
    JMi = [matvec(M_inv, Vec2(J[r][0], J[r][1])) for r in range(2)]  # rows of (M⁻¹ J_pᵀ)ᵀ
    a, b, c = (J[0][0] * JMi[0][0] + J[0][1] * JMi[0][1], J[0][0] * JMi[1][0] + J[0][1] * JMi[1][1],
               J[1][0] * JMi[1][0] + J[1][1] * JMi[1][1])
    return 1.0 / (0.5 * (a + c) + jnp.sqrt(0.25 * (a - c) ** 2 + b**2))
