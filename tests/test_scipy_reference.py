"""All five scenarios against SciPy's solve_ivp (DOP853) on an independent NumPy model."""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import diffforce as df
import reference_ode as ref

# RK4 at 1 ms against DOP853 at rtol 1e-11; RK4 drops order at the kinks of contact (SPEC §4), and
# its error grows as (sqrt(k_e/m)·dt)^4 in the stiffer variants.
POSITION_TOL = 1e-6  # [m]
STIFF_POSITION_TOL = 1e-5  # [m], k_e up to 3000 N/m
# f_n = k_e·d turns a position error into k_e times that force error



def reference_system(name, gains, k_e=1000.0, k_e_model=None):
    kind = "ellipse" if "ellipse" in name else "plane"
    angle = np.pi / 2 if name == "hybrid_wall" else np.pi / 4
    offset = 3.0 if name == "hybrid_wall" else 3 / np.sqrt(2)
    if name.startswith("stiffness"):
        v_d = ref.constant(float(df.scenario(name).reference.position.offset)) if kind == "ellipse" else ref.constant(3.0)
        return ref.System(kind, "stiffness", gains, v_d, ref.constant(2.0), k_e, k_e_model, angle, offset)
    return ref.System(kind, "hybrid", gains, ref.sine(0.5 if kind == "ellipse" else 1.0), ref.rise, k_e, k_e_model, angle, offset)


CASES = [
    ("stiffness_slanted", {}, {}),
    ("hybrid_slanted", {}, {}),
    ("hybrid_wall", {}, {}),
    ("stiffness_ellipse", {}, {}),
    ("hybrid_ellipse", {}, {}),
    ("stiffness_slanted", {"kp": 25.0, "kv": 7.0}, {"k_e": 3000.0}),
    ("hybrid_slanted", {"kTp": 20.0, "kTv": 6.0, "kNp": 15.0, "kNv": 9.0}, {"k_e": 2000.0, "k_e_model": 1000.0}),
]


@pytest.mark.parametrize("name,gains,params", CASES, ids=[f"{c[0]}-{i}" for i, c in enumerate(CASES)])
def test_matches_solve_ivp(name, gains, params):
    scn = df.with_params(df.scenario(name), **gains, **params)
    traj = df.simulate(scn)
    g = df.get_param
    gain_values = [float(g(scn, k)) for k in type(scn.gains)._fields]
    system = reference_system(name, gain_values, float(g(scn, "k_e")), float(g(scn, "k_e_model")))
    t = np.asarray(traj["t"])
    y0 = np.concatenate([np.asarray(scn.q0), np.asarray(scn.dq0)])
    sol = solve_ivp(system.rhs, (0, t[-1]), y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t)
    assert sol.success, sol.message
    u_v = np.array([system.h(q) for q in sol.y[:2].T])
    f_n = np.array([system.force(q)[0] for q in sol.y[:2].T])
    tol = POSITION_TOL if not params else STIFF_POSITION_TOL
    assert np.max(np.abs(np.asarray(traj["u"]) - u_v[:, 0])) < tol
    assert np.max(np.abs(np.asarray(traj["v"]) - u_v[:, 1])) < tol
    assert np.max(np.abs(np.asarray(traj["f_n"]) - f_n)) < float(g(scn, "k_e")) * tol
