"""All five scenarios against SciPy's solve_ivp (DOP853) on an independent NumPy model."""
import numpy as np
import oracle as ref
import pytest
from scipy.integrate import solve_ivp

import diffforce as df

# RK4 at 1 ms against DOP853 at rtol 1e-11. Each case has its own tolerances, about ten times the
# error measured here, so that a 1 % error in any parameter the case exercises fails it: RK4 drops
# order at the kinks of contact (docs/spec.md §4) and its error grows as (sqrt(k_e/m)·dt)^4, while the
# hybrid cases with an exact model (linear error dynamics, no contact loss) agree to ~1e-11.


def reference_system(name, gains, k_e=1000.0, k_e_model=None, **options):
    kind = "ellipse" if "ellipse" in name else "plane"
    angle = np.pi / 2 if name == "hybrid_wall" else np.pi / 4
    offset = 3.0 if name == "hybrid_wall" else 3 / np.sqrt(2)
    if name.startswith("stiffness"):
        v_d = ref.constant(float(df.scenario(name).reference.position.offset)) if kind == "ellipse" else ref.constant(3.0)
        return ref.System(kind, "stiffness", gains, v_d, ref.constant(2.0), k_e, k_e_model, angle, offset, **options)
    return ref.System(kind, "hybrid", gains, ref.sine(0.5 if kind == "ellipse" else 1.0), ref.rise, k_e, k_e_model, angle,
                      offset, **options)


# name, gains, parameters (diffforce names), options of the reference model, spring, tolerances of u
# and v [m] and of f_n [N]
CASES = [
    ("stiffness_slanted", {}, {}, {}, "one_sided", 5e-7, 5e-4),
    ("hybrid_slanted", {}, {}, {}, "one_sided", 2e-10, 1e-10),
    ("hybrid_wall", {}, {}, {}, "one_sided", 3e-10, 2e-10),
    ("stiffness_ellipse", {}, {}, {}, "one_sided", 2e-7, 2e-4),
    ("hybrid_ellipse", {}, {}, {}, "one_sided", 1e-8, 1e-5),
    ("stiffness_slanted", {"kp": 25.0, "kv": 7.0}, {"k_e": 3000.0}, {}, "one_sided", 1.5e-5, 4e-2),
    ("hybrid_slanted", {"kTp": 20.0, "kTv": 6.0, "kNp": 15.0, "kNv": 9.0}, {"k_e": 2000.0, "k_e_model": 1000.0}, {},
     "one_sided", 5e-9, 1e-8),
    # the seed's eq. (1) literally: the surface pulls too
    ("stiffness_slanted", {}, {}, {"two_sided": True}, "two_sided", 1e-9, 1e-6),
    # joint friction the controller does not compensate, then friction it compensates exactly
    ("stiffness_slanted", {}, {"viscous": 2.0, "viscous_model": 0.0}, {"viscous": 2.0, "viscous_model": 0.0}, "one_sided",
     4e-7, 4e-4),
    ("hybrid_slanted", {}, {"coulomb": 0.5, "coulomb_model": 0.0}, {"coulomb": 0.5, "coulomb_model": 0.0}, "one_sided",
     3e-5, 1.2e-2),
    ("stiffness_slanted", {}, {"viscous": 2.0, "coulomb": 0.5}, {"viscous": 2.0, "coulomb": 0.5}, "one_sided", 5e-7, 5e-4),
    # contact damping (in contact only, never pulling) and contact friction mu f_n
    ("stiffness_slanted", {}, {"b_e": 5.0}, {"b_e": 5.0}, "one_sided", 3e-7, 3e-4),
    ("stiffness_slanted", {}, {"mu": 0.3}, {"mu": 0.3}, "one_sided", 5e-7, 5e-4),
]


def solve_both(name, gains, params, options, spring):
    scn = df.with_params(df.scenario(name, spring=spring), **gains, **params)
    traj = df.simulate(scn)
    g = df.get_param
    gain_values = [float(g(scn, k)) for k in type(scn.gains)._fields]
    system = reference_system(name, gain_values, float(g(scn, "k_e")), float(g(scn, "k_e_model")), **options)
    t = np.asarray(traj["t"])
    y0 = np.concatenate([np.asarray(scn.q0), np.asarray(scn.dq0)])
    sol = solve_ivp(system.rhs, (0, t[-1]), y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t)
    assert sol.success, sol.message
    u_v = np.array([system.h(q) for q in sol.y[:2].T])
    f_n = np.array([system.force(q, dq)[0] for q, dq in zip(sol.y[:2].T, sol.y[2:].T)])
    return traj, u_v, f_n


@pytest.mark.parametrize("name,gains,params,options,spring,pos_tol,force_tol", CASES,
                         ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
@pytest.mark.slow
def test_matches_solve_ivp(name, gains, params, options, spring, pos_tol, force_tol):
    traj, u_v, f_n = solve_both(name, gains, params, options, spring)
    assert np.max(np.abs(np.asarray(traj["u"]) - u_v[:, 0])) < pos_tol
    assert np.max(np.abs(np.asarray(traj["v"]) - u_v[:, 1])) < pos_tol
    assert np.max(np.abs(np.asarray(traj["f_n"]) - f_n)) < force_tol


@pytest.mark.parametrize("case,wrong", [
    (6, {"k_e_model": 1010.0}),  # the controller's k_e off by 1 %
    (6, {"kNv": 9.09}),  # a gain off by 1 %
    (11, {"b_e": 5.05}),  # contact damping off by 1 %
    (12, {"mu": 0.303}),  # contact friction off by 1 %
])
@pytest.mark.slow
def test_a_parameter_off_by_one_percent_fails_the_comparison(case, wrong):
    name, gains, params, options, spring, pos_tol, force_tol = CASES[case]
    traj, u_v, f_n = solve_both(name, gains, params, options, spring)
    wrong_traj = df.simulate(df.with_params(df.scenario(name, spring=spring), **{**gains, **params, **wrong}))
    errors = (np.max(np.abs(np.asarray(wrong_traj[k]) - ref)) for k, ref in (("u", u_v[:, 0]), ("v", u_v[:, 1])))
    assert max(errors) > pos_tol or np.max(np.abs(np.asarray(wrong_traj["f_n"]) - f_n)) > force_tol


# The revolute arm against an independent NumPy model written from the closed forms of docs/spec.md
# §10: exact models, then the plant's masses, a link and k_e different from the controller's model.
# Tolerances about ten times the errors measured here, as above.
REVOLUTE_CASES = [
    ("revolute_stiffness_slanted", {}, 5e-10, 5e-7),
    ("revolute_hybrid_slanted", {}, 5e-11, 2e-8),
    ("revolute_hybrid_wall", {}, 2e-10, 2e-7),
    ("revolute_hybrid_wall", {"m1": 1.3, "m1_model": 1.0, "m2": 0.8, "m2_model": 1.0, "a2": 1.05, "a2_model": 1.0,
                              "k_e": 1500.0, "k_e_model": 1000.0}, 7e-8, 3e-8),
    ("revolute_stiffness_slanted", {"m2": 1.4, "m2_model": 1.0, "a1": 0.95, "a1_model": 1.0}, 2e-6, 2e-3),
]


def revolute_system(scn):
    g = lambda k: float(df.get_param(scn, k))
    plane = scn.plant.surface
    angle, offset = float(np.arctan2(plane.tangent[1], plane.tangent[0])), float(plane.offset)
    gains = [g(k) for k in type(scn.gains)._fields]
    v = scn.reference.position
    if v.amplitude is None:
        v_d = ref.constant(float(v.offset))
    else:
        a, v0 = float(v.amplitude), float(v.offset)
        v_d = lambda t: (v0 + a * np.sin(t), a * np.cos(t), -a * np.sin(t))
    f_d = ref.rise if scn.reference.force.rise is not None else ref.constant(float(scn.reference.force.offset))
    controller = "stiffness" if isinstance(scn.gains, df.StiffnessGains) else "hybrid"
    return ref.RevoluteSystem(controller, gains, v_d, f_d, angle, offset, g("k_e"), g("k_e_model"),
                              plant=tuple(g(k) for k in ("m1", "m2", "a1", "a2")),
                              model=tuple(g(k + "_model") for k in ("m1", "m2", "a1", "a2")))


def revolute_errors(name, params, wrong=None):
    """Largest differences of u, v [m] and f_n [N] between diffforce (with `wrong` changes) and the
    NumPy model of the scenario with `params`."""
    scn = df.with_params(df.scenario(name), **params)
    system = revolute_system(scn)
    traj = df.simulate(df.with_params(scn, **(wrong or {})))
    t = np.asarray(traj["t"])
    y0 = np.concatenate([np.asarray(scn.q0), np.asarray(scn.dq0)])
    sol = solve_ivp(system.rhs, (0, t[-1]), y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t)
    assert sol.success, sol.message
    u_v = np.array([system.h(q) for q in sol.y[:2].T])
    f_n = np.array([system.force(q)[0] for q in sol.y[:2].T])
    return (np.max(np.abs(np.asarray(traj["u"]) - u_v[:, 0])), np.max(np.abs(np.asarray(traj["v"]) - u_v[:, 1])),
            np.max(np.abs(np.asarray(traj["f_n"]) - f_n)))


@pytest.mark.slow
@pytest.mark.parametrize("name,params,pos_tol,force_tol", REVOLUTE_CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(REVOLUTE_CASES)])
def test_revolute_arm_matches_solve_ivp(name, params, pos_tol, force_tol):
    u, v, f = revolute_errors(name, params)
    assert u < pos_tol and v < pos_tol and f < force_tol


@pytest.mark.slow
@pytest.mark.parametrize("case,wrong", [(3, {"a2": 1.0605}), (3, {"m2": 0.808}), (4, {"a1_model": 1.01})])
def test_a_revolute_arm_parameter_off_by_one_percent_fails_the_comparison(case, wrong):
    name, params, pos_tol, force_tol = REVOLUTE_CASES[case]
    u, v, f = revolute_errors(name, params, wrong)
    assert max(u, v) > pos_tol or f > force_tol
