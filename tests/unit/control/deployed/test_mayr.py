"""Mayr et al.'s Cartesian impedance controller (control/deployed/mayr.py, docs/deployed.md) against
a NumPy re-implementation of the package's equations (SVD damped pseudo-inverse, SciPy rotation
vectors and slerp, the filterStep formula), its reduction to the textbook impedance, and its ROS 2
parameter file against the package's declarations (tests/data/cartesian_impedance_controller/)."""
import dataclasses

import numpy as np
import pytest
from deployed_files import write_tuned
from paths import DATA
from scipy.spatial.transform import Rotation, Slerp

import diffforce as df
from diffforce.errors import InputError

pytest.importorskip("cmeel")
from diffforce.control import deployed, laws, operational  # noqa: E402
from diffforce.physics import spatial  # noqa: E402
from diffforce.simulation import spatial_system  # noqa: E402

DATA = DATA / "cartesian_impedance_controller"
GAINS = dict(stiffness_translation_x=300.0, stiffness_translation_y=250.0, stiffness_translation_z=400.0,
             stiffness_rotation_x=25.0, stiffness_rotation_y=30.0, stiffness_rotation_z=15.0,
             stiffness_nullspace_stiffness=6.0, damping_translation_x=0.9, damping_translation_y=0.8,
             damping_translation_z=1.0, damping_rotation_x=0.7, damping_rotation_y=1.0, damping_rotation_z=0.6,
             damping_nullspace_damping=0.5, filtering_nullspace_config=0.3, filtering_stiffness=0.2,
             filtering_pose=0.4, filtering_wrench=0.6, delta_tau_max=0.005, update_frequency=500.0)


@pytest.fixture(scope="module", params=["panda_press_table", "ur5_push_wall"])
def scn(request):
    df.configure()
    return df.scenario(request.param, duration=0.06).replace(gains=deployed.mayr_gains(**GAINS))


def step(f, p):
    """filterStep of the package's .cpp, and the direct assignment at p = 1."""
    if p == 1.0:
        return 1.0
    kappa = -1.0 / np.log(1.0 - min(p, 0.999999))
    return 1.0 / (kappa * f + 1.0)


def numpy_law(scn, g, t, q, dq, mem):
    """calculateCommandedTorques as the package's .cpp reads: filters first, then the command."""
    ref, arm = scn.reference, scn.model.arm
    E, o = np.asarray(ref.frame), np.asarray(ref.origin)
    h_origin = -(float(scn.model.surface.depth(ref.origin)) + float(arm.tip_radius))
    x_t = o + float(ref.position(t)) * E[0] + float(ref.lateral(t)) * E[1] + (float(ref.height(t)) - h_origin) * E[2]
    F_t = np.concatenate([-float(ref.force(t)) * E[2], np.zeros(3)])
    K_t = np.array([g[f"stiffness_{k}_{a}"] for k in ("translation", "rotation") for a in "xyz"])
    D_t = np.array([g[f"damping_{k}_{a}"] for k in ("translation", "rotation") for a in "xyz"]) * 2 * np.sqrt(K_t)
    f = g["update_frequency"]
    a = step(f, g["filtering_nullspace_config"])
    q_ns = a * np.asarray(ref.posture) + (1 - a) * mem["q_ns"]
    a = step(f, g["filtering_stiffness"])
    K, D = a * K_t + (1 - a) * mem["K"], a * D_t + (1 - a) * mem["D"]
    k_ns = a * g["stiffness_nullspace_stiffness"] + (1 - a) * mem["k_ns"]
    d_ns = a * g["damping_nullspace_damping"] * 2 * np.sqrt(g["stiffness_nullspace_stiffness"]) + (1 - a) * mem["d_ns"]
    if g["filtering_stiffness"] == 1.0:
        q_ns = np.asarray(ref.posture)
    a = step(f, g["filtering_pose"])
    x_d = a * x_t + (1 - a) * mem["x_d"]
    rot_t = Rotation.from_matrix(np.asarray(ref.rotation))
    rot_d = rot_t if a == 1.0 else Slerp([0.0, 1.0], Rotation.concatenate([mem["rot_d"], rot_t]))([a])[0]
    a = step(f, g["filtering_wrench"])
    F = a * F_t + (1 - a) * mem["F"]
    R, x = (np.asarray(v) for v in spatial.tool_pose(arm, q))
    J = np.asarray(spatial.tool_jacobian(arm, q))
    e = np.concatenate([x - x_d, (Rotation.from_matrix(R) * rot_d.inv()).as_rotvec()])  # the shorter rotation
    U, s, Vt = np.linalg.svd(J.T)
    n = len(q)
    S = np.zeros((6, n))
    S[:6, :6] = np.diag(s / (s**2 + 0.2**2))
    pinv = Vt.T @ S @ U.T
    tau_d = (J.T @ (-K * e - D * (J @ dq)) + (np.eye(n) - J.T @ pinv) @ (k_ns * (q_ns - q) - d_ns * dq) + J.T @ F)
    tau = mem["tau"] + np.clip(tau_d - mem["tau"], -g["delta_tau_max"], g["delta_tau_max"])
    G = np.asarray(spatial.gravity(arm, q))
    return dict(K=K, D=D, k_ns=k_ns, d_ns=d_ns, q_ns=q_ns, x_d=x_d, rot_d=rot_d, F=F, tau=tau), tau + G


def _jax_memory(mem):
    x, y, z, w = mem["rot_d"].as_quat()
    return deployed.MayrState(*(np.asarray(v, float) for v in (mem["K"], mem["D"], mem["k_ns"], mem["d_ns"], mem["q_ns"],
                                                                mem["x_d"], [w, x, y, z], mem["F"], mem["tau"])))


@pytest.mark.slow
def test_the_law_matches_a_numpy_reimplementation_at_random_states(scn):
    rng = np.random.default_rng(39)
    n = len(scn.q0)
    for _ in range(3):
        q = np.asarray(scn.q0) + rng.normal(0, 0.1, n)
        dq = rng.normal(0, 0.3, n)
        mem = dict(K=rng.uniform(0, 300, 6), D=rng.uniform(0, 30, 6), k_ns=rng.uniform(0, 10), d_ns=rng.uniform(0, 5),
                   q_ns=np.asarray(scn.q0) + rng.normal(0, 0.05, n),
                   x_d=np.asarray(spatial.tool_pose(scn.model.arm, q)[1]) + rng.normal(0, 0.02, 3),
                   rot_d=Rotation.from_matrix(np.asarray(scn.reference.rotation)) * Rotation.from_rotvec(rng.normal(0, 0.3, 3)),
                   F=rng.normal(0, 3, 6), tau=rng.normal(0, 2, n))
        t = float(rng.uniform(0, 0.5))
        ref_mem, ref_tau = numpy_law(scn, GAINS, t, q, dq, mem)
        new = deployed.mayr_command(scn.gains, scn.model, scn.reference, t, q, dq, _jax_memory(mem))
        tau, _ = laws.torque(scn.gains, scn.model, scn.reference, t, q, dq, None, new)
        np.testing.assert_allclose(np.asarray(tau), ref_tau, rtol=1e-9, atol=1e-9)
        for key in ("K", "D", "q_ns", "x_d", "F"):
            np.testing.assert_allclose(np.asarray(getattr(new, key if key != "F" else "wrench")), ref_mem[key], atol=1e-12)
    assert np.any(np.abs(ref_mem["tau"] - mem["tau"]) == pytest.approx(GAINS["delta_tau_max"]))  # the limit binds


@pytest.mark.slow
def test_a_short_rollout_matches_the_numpy_law_step_by_step(scn):
    g = dict(GAINS, delta_tau_max=2e-4)  # small enough to bind while the force ramps up
    scn = scn.replace(gains=deployed.mayr_gains(**g))
    traj = {k: np.asarray(v) for k, v in df.simulate(scn).items()}
    n = len(scn.q0)
    q0 = np.asarray(scn.q0)
    R0, x0 = (np.asarray(a) for a in spatial.tool_pose(scn.model.arm, q0))
    K0 = np.array([200.0, 200, 200, 20, 20, 20])  # the constructor's stiffness, damping factors 1
    mem = dict(K=K0, D=2 * np.sqrt(K0), k_ns=0.0, d_ns=0.0, q_ns=q0, x_d=x0, rot_d=Rotation.from_matrix(R0),
               F=np.zeros(6), tau=np.zeros(n))
    limited = 0
    for k in range(len(traj["t"])):
        q = np.array([traj[f"q{i}"][k] for i in range(1, n + 1)])
        dq = np.array([traj[f"dq{i}"][k] for i in range(1, n + 1)])
        prev = mem["tau"]
        mem, tau = numpy_law(scn, g, float(traj["t"][k]), q, dq, mem)
        limited += np.any(np.abs(mem["tau"] - prev) >= g["delta_tau_max"] - 1e-12)
        np.testing.assert_allclose([traj[f"tau_cmd{i}"][k] for i in range(1, n + 1)], tau, rtol=1e-9, atol=1e-9)
    assert limited > 0 and np.abs(mem["F"]).max() > 0.05  # the rate limit and the wrench input are exercised


@pytest.mark.slow
def test_without_filters_and_limits_it_is_the_textbook_impedance_without_coriolis(scn):
    """Filters 1, δτ_max never binding, k_ns = 0, a frictionless model and R_d = R(q): ImpedanceGains
    with k per task axis (the root-frame values through E), ζ_i = factor_i/√m_i(q), kf = 0, minus the
    C q̇ the package does not add (docs/deployed.md). R_d = R(q) because the package's rotation error
    is the exact rotation vector where ImpedanceGains' e_o is 2 sin(θ/2) u: they agree at θ = 0, and
    the rotational damping still acts."""
    arm = scn.model.arm
    model = scn.model._replace(arm=dataclasses.replace(arm, damping=0 * arm.damping, friction=0 * arm.friction,
                                                       stribeck=0 * arm.stribeck))
    kt, kr, zt, zr = np.array([300.0, 200.0, 400.0]), np.array([20.0, 15.0, 30.0]), np.array([0.9, 0.8, 1.0]), np.array([0.7, 1.0, 0.6])
    g = deployed.mayr_gains(**{f"stiffness_translation_{a}": v for a, v in zip("xyz", kt)},
                            **{f"stiffness_rotation_{a}": v for a, v in zip("xyz", kr)},
                            **{f"damping_translation_{a}": v for a, v in zip("xyz", zt)},
                            **{f"damping_rotation_{a}": v for a, v in zip("xyz", zr)},
                            stiffness_nullspace_stiffness=0.0, filtering_nullspace_config=1.0, filtering_stiffness=1.0,
                            filtering_pose=1.0, filtering_wrench=1.0, delta_tau_max=1e9)
    E = np.asarray(scn.reference.frame)
    P = np.abs(E)  # the task frames here are signed permutations of the root frame
    assert np.allclose(P @ P.T, np.eye(3))
    rng = np.random.default_rng(7)
    n = len(scn.q0)
    for _ in range(3):
        q = np.asarray(scn.q0) + rng.normal(0, 0.1, n)
        dq = rng.normal(0, 0.3, n)
        t = float(rng.uniform(0, 1.0))
        ref = scn.reference._replace(rotation=spatial.tool_pose(arm, q)[0])
        mem = deployed.mayr_command(g, model, ref, t, q, dq, deployed._mayr_init(g, model, ref, scn.q0, scn.dq0))
        tau, _ = laws.torque(g, model, ref, t, q, dq, None, mem)
        J = np.asarray(spatial.tool_jacobian(model.arm, q))
        Linv = J @ np.linalg.solve(np.asarray(spatial.mass_matrix(model.arm, q)), J.T)
        E6 = np.block([[E, np.zeros((3, 3))], [np.zeros((3, 3)), E]])
        m = 1.0 / np.einsum("ij,jk,ik->i", E6, Linv, E6)
        textbook = operational.ImpedanceGains(k_t=P @ kt, k_r=P @ kr, zeta_t=(P @ zt) / np.sqrt(m[:3]),
                                              zeta_r=(P @ zr) / np.sqrt(m[3:]), k_null=0.0, d_null=0.0, kf_p=0.0, kf_i=0.0)
        contact = spatial_system.measure(scn, q, dq)
        tau_ref, _ = laws.torque(textbook, model, ref, t, q, dq, contact, np.zeros(()))
        coriolis = np.asarray(spatial.bias(model.arm, q, dq) - spatial.gravity(model.arm, q))
        np.testing.assert_allclose(np.asarray(tau), np.asarray(tau_ref) - coriolis, rtol=1e-12,
                                   atol=1e-12 * np.abs(tau_ref).max())


# ----------------------------------------------------------------------------------------------
# The parameter file

def _declarations():
    """{dotted name: (type, default, bounds)} of the package's generate_parameter_library YAML."""
    import msgspec
    doc = msgspec.yaml.decode((DATA / "cartesian_impedance_controller_parameters.yaml").read_bytes())
    out = {}

    def walk(node, prefix):
        if "type" in node and not isinstance(node["type"], dict):
            bounds = node.get("validation", {}).get("bounds<>")
            out[prefix] = (node["type"], node.get("default_value"), tuple(bounds) if bounds else None)
            return
        for key, child in node.items():
            walk(child, f"{prefix}.{key}" if prefix else key)
    walk(doc["cartesian_impedance_controller"], "")
    return out


TYPES = {"double": float, "bool": bool, "string": str, "string_array": list, "int": int}


def _flat(node, prefix=""):
    out = {}
    for k, v in node.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def _param(field):
    """The package's dotted name of a gains field (its name with '_' for '.')."""
    for group in ("stiffness_translation_", "stiffness_rotation_", "damping_translation_", "damping_rotation_", "filtering_"):
        if field.startswith(group):
            return group.replace("_", ".") + field[len(group):]
    return {"stiffness_nullspace_stiffness": "stiffness.nullspace_stiffness",
            "damping_nullspace_damping": "damping.nullspace_damping"}.get(field, field)


def test_the_code_declares_what_the_package_declares():
    assert deployed.MAYR_DECLARED == _declarations()


def test_the_exported_file_matches_the_packages_declarations(scn, tmp_path):
    import msgspec
    (name, text), = deployed.ros_parameters(scn).items()
    doc = msgspec.yaml.decode(text.encode())
    params = _flat(doc["cartesian_impedance_controller"]["ros__parameters"])
    declared = _declarations()
    for key, value in params.items():
        kind, _, bounds = declared[key]  # every key is declared
        assert type(value) is TYPES[kind], key
        if bounds:
            assert bounds[0] <= value <= bounds[1], key
    assert {"joints", "end_effector"} <= set(params) and params["joints"] == list(scn.model.arm.names)
    example = msgspec.yaml.decode((DATA / "example_controller.yaml").read_bytes())
    plugin = next(iter(example["controller_manager"]["ros__parameters"]["CartesianImpedance_trajectory_controller"].values()))
    assert doc["controller_manager"]["ros__parameters"]["cartesian_impedance_controller"]["type"] == plugin
    assert doc["controller_manager"]["ros__parameters"]["update_rate"] == round(1 / scn.dt)
    for field, value in GAINS.items():  # each gain under the package's name
        assert params[_param(field)] == value, field
    assert "WARNING" not in text and ("NOTE: update_frequency" in text) == (round(1 / scn.dt) != 500)
    path = tmp_path / name
    path.write_text(text)
    back = deployed.read_mayr_parameters(path)
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(back, scn.gains))


def test_an_out_of_bounds_value_is_exported_with_a_warning(scn):
    text, = deployed.ros_parameters(scn.replace(gains=deployed.mayr_gains(stiffness_translation_z=2500.0))).values()
    assert "# WARNING: stiffness.translation.z = 2500.0 is outside the bounds [0, 2000]" in text


@pytest.mark.parametrize("edit,key", [("        z: 400.0", "stiffness.translation.z"), ("    delta_tau_max: 0.005", "delta_tau_max"),
                                      ("      pose: 0.4", "filtering.pose")])
def test_a_malformed_parameter_file_is_a_one_line_error_naming_the_key(scn, tmp_path, edit, key):
    text = deployed.ros_parameters(scn)["cartesian_impedance_controller.yaml"]
    assert edit in text
    name, value = edit.split(":")
    for bad in (f"{name}: stiff", f"{name}: 1", f"{name}: 5000.0"):  # not a number, an integer, out of bounds
        path = tmp_path / "bad.yaml"
        path.write_text(text.replace(edit, bad))
        with pytest.raises(InputError) as err:
            deployed.read_mayr_parameters(path)
        assert key in str(err.value) and "\n" not in str(err.value), bad
    path.write_text(text.replace("    delta_tau_max:", "    delta_tau_maxx:"))
    with pytest.raises(InputError, match="delta_tau_maxx: unknown"):
        deployed.read_mayr_parameters(path)
    path.write_text(text.replace("    end_effector:", "    #end_effector:"))
    with pytest.raises(InputError, match="end_effector: missing"):
        deployed.read_mayr_parameters(path)


def test_tune_writes_the_parameter_file_beside_gains_yaml(scn, tmp_path):
    """studies/tuning/loop.py's _write: the tuned values (here one gain) go into the deployed file."""
    assert write_tuned(scn, tmp_path, {"stiffness_translation_y": 321.0}) == {"result.json", "gains.yaml", "cartesian_impedance_controller.yaml"}
    back = deployed.read_mayr_parameters(tmp_path / "cartesian_impedance_controller.yaml")
    assert float(back.stiffness_translation[1]) == 321.0 and float(back.stiffness_translation[2]) == 400.0
