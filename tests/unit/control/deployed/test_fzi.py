"""FZI's cartesian_compliance_controller (control/deployed/fzi.py, docs/deployed.md) against a NumPy
re-implementation of the package's solver (the virtual model's inertia summed from point masses
and the link Jacobians, SciPy rotation vectors), one control step against the textbook impedance,
and its ROS 2 parameter file against the package's declarations (tests/data/cartesian_controllers/)."""
import re

import numpy as np
import pytest
from deployed_files import write_tuned
from paths import DATA
from scipy.spatial.transform import Rotation

import diffforce as df
from diffforce.errors import InputError

pytest.importorskip("cmeel")
from diffforce.control import deployed, laws, operational  # noqa: E402
from diffforce.physics import spatial  # noqa: E402
from diffforce.simulation import spatial_system  # noqa: E402

DATA = DATA / "cartesian_controllers"
AXES = ("trans_x", "trans_y", "trans_z", "rot_x", "rot_y", "rot_z")
GAINS = dict(**{f"stiffness_{a}": v for a, v in zip(AXES, (500.0, 400.0, 600.0, 20.0, 30.0, 25.0))},
             **{f"pd_gains_{a}_p": v for a, v in zip(AXES, (0.05, 0.04, 0.06, 1.5, 1.2, 1.0))},
             **{f"pd_gains_{a}_d": v for a, v in zip(AXES, (0.005, 0.004, 0.006, 0.0, 0.01, 0.0))},
             solver_error_scale=0.5, solver_iterations=3, solver_forward_dynamics_link_mass=0.1, servo_bandwidth=60.0)


@pytest.fixture(scope="module", params=["panda_press_table", "ur5_push_wall"])
def scn(request):
    df.configure()
    return df.scenario(request.param, duration=0.04).replace(gains=deployed.fzi_gains(**GAINS))


def virtual_inertia(arm, q, link_mass):
    """Σ_i m_i J_v,iᵀ J_v,i + J_ω,iᵀ I_i J_ω,i over the solver's point masses: each moving link's frame
    (link_mass, 10⁻⁶ kg m²) and the tool point (1 kg, 1 kg m²)."""
    (Rs, ps), (_, p_tool) = (tuple(np.asarray(a) for a in part) for part in spatial.forward_kinematics(arm, q))
    axes = np.einsum("nij,nj->ni", Rs, np.asarray(arm.axis))
    n = len(q)

    def jac(point, upto):
        Jv, Jw = np.zeros((3, n)), np.zeros((3, n))
        for j in range(upto + 1):
            Jv[:, j] = np.cross(axes[j], point - ps[j])
            Jw[:, j] = axes[j]
        return Jv, Jw
    M = np.zeros((n, n))
    for i in range(n):
        Jv, Jw = jac(ps[i], i)
        M += link_mass * Jv.T @ Jv + 1e-6 * Jw.T @ Jw
    Jv, Jw = jac(p_tool, n - 1)
    return M + Jv.T @ Jv + Jw.T @ Jw


def numpy_law(scn, g, t, q, dq, F_c, mem):
    """The compliance controller's update() with the forward-dynamics solver, as its sources read."""
    ref, arm = scn.reference, scn.model.arm
    E, o = np.asarray(ref.frame), np.asarray(ref.origin)
    h_origin = -(float(scn.model.surface.depth(ref.origin)) + float(arm.tip_radius))
    x_t = o + float(ref.position(t)) * E[0] + float(ref.lateral(t)) * E[1] + (float(ref.height(t)) - h_origin) * E[2]
    w_t = np.concatenate([-float(ref.force(t)) * E[2], np.zeros(3)])
    K = np.array([g[f"stiffness_{a}"] for a in AXES])
    P = np.array([g[f"pd_gains_{a}_p"] for a in AXES])
    D = np.array([g[f"pd_gains_{a}_d"] for a in AXES])
    lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
    pose = lambda qq: tuple(np.asarray(a) for a in spatial.tool_pose(arm, qq))
    f_sensor = pose(q)[0].T @ F_c  # the sensor's reading in its (tool) frame
    q_cur, q_pose, dq_v, w_prev = q.copy(), mem["q_pose"], mem["dq_v"], mem["w_prev"]
    for _ in range(int(g["solver_iterations"])):
        R_p, x_p = pose(q_pose)
        dp = x_t - x_p
        dp = dp * min(1.0, 1.0 / np.linalg.norm(dp)) if np.linalg.norm(dp) > 0 else dp
        rv = (Rotation.from_matrix(np.asarray(ref.rotation)) * Rotation.from_matrix(R_p).inv()).as_rotvec()
        angle = np.linalg.norm(rv)
        rv = rv * min(1.0, 1.0 / angle) if angle > 0 else rv
        R_c = pose(q_cur)[0]
        w = np.concatenate([R_c @ np.diag(K[:3]) @ R_c.T @ dp + R_c @ f_sensor, R_c @ np.diag(K[3:]) @ R_c.T @ rv]) + w_t
        u = g["solver_error_scale"] * (P * w + D * (w - w_prev) / 0.02)  # base = world in these scenarios
        w_prev = w
        J = np.asarray(spatial.tool_jacobian(arm, q_cur))
        ddq = np.linalg.solve(virtual_inertia(arm, q_cur, g["solver_forward_dynamics_link_mass"]), J.T @ u)
        q_new = np.clip(q_cur + 0.02 * dq_v, lo, hi)
        dq_v = 0.9 * (dq_v + 0.02 * ddq)
        q_cur = q_pose = q_new
    wb = g["servo_bandwidth"]
    M = np.asarray(spatial.mass_matrix(arm, q))
    tau = (M @ (wb**2 * (q_pose - q) - 2 * wb * dq) + np.asarray(spatial.bias(arm, q, dq))
           + np.asarray(spatial.joint_friction(arm, dq)))
    return dict(q_pose=q_pose, dq_v=dq_v, w_prev=w_prev), tau


@pytest.mark.slow
def test_the_virtual_model_is_the_solvers_generic_chain(scn):
    rng = np.random.default_rng(3)
    arm = scn.model.arm
    for _ in range(3):
        q = np.asarray(scn.q0) + rng.normal(0, 0.3, len(scn.q0))
        np.testing.assert_allclose(np.asarray(spatial.mass_matrix(deployed.virtual_arm(arm, 0.1), q)),
                                   virtual_inertia(arm, q, 0.1), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_the_law_matches_a_numpy_reimplementation_at_random_states(scn):
    rng = np.random.default_rng(39)
    n = len(scn.q0)
    for _ in range(3):
        q = np.asarray(scn.q0) + rng.normal(0, 0.1, n)
        dq = rng.normal(0, 0.3, n)
        mem = dict(q_pose=q + rng.normal(0, 0.05, n), dq_v=rng.normal(0, 0.5, n), w_prev=rng.normal(0, 5, 6))
        F_c = rng.normal(0, 5, 3)
        t = float(rng.uniform(0, 0.5))
        ref_mem, ref_tau = numpy_law(scn, GAINS, t, q, dq, F_c, mem)
        contact = spatial_system.measure(scn, q, dq)._replace(force=F_c)
        new = deployed.fzi_command(scn.gains, scn.model, scn.reference, t, q, contact, deployed.FziState(**mem))
        tau, _ = laws.torque(scn.gains, scn.model, scn.reference, t, q, dq, contact, new)
        np.testing.assert_allclose(np.asarray(tau), ref_tau, rtol=1e-9, atol=1e-9)
        for key, v in ref_mem.items():
            np.testing.assert_allclose(np.asarray(getattr(new, key)), v, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_a_short_rollout_matches_the_numpy_law_step_by_step(scn):
    traj = {k: np.asarray(v) for k, v in df.simulate(scn).items()}
    n = len(scn.q0)
    mem = dict(q_pose=np.asarray(scn.q0), dq_v=np.zeros(n), w_prev=np.zeros(6))
    for k in range(len(traj["t"])):
        q = np.array([traj[f"q{i}"][k] for i in range(1, n + 1)])
        dq = np.array([traj[f"dq{i}"][k] for i in range(1, n + 1)])
        F_c = np.asarray(spatial_system.measure(scn, q, dq).force)
        mem, tau = numpy_law(scn, GAINS, float(traj["t"][k]), q, dq, F_c, mem)
        np.testing.assert_allclose([traj[f"tau_cmd{i}"][k] for i in range(1, n + 1)], tau, rtol=1e-9, atol=1e-9)
    assert np.abs(mem["dq_v"]).max() > 1e-6  # the virtual model moved


@pytest.mark.slow
def test_one_control_step_from_rest_is_the_textbook_impedance_wrench(scn):
    """iterations = 1, d = 0, isotropic K and p, R_d = R(q), from rest at the measured pose: the
    virtual model's momentum change M_v Δq̇_v/(0.9 Δ s p) is Jᵀ(w_impedance) + J_vᵀ F_c, w_impedance the
    task wrench of ImpedanceGains with ζ = 0, kf = 0, k_null = 0 (its torque less C q̇ + G + F)."""
    k, kr, p, s = 450.0, 25.0, 0.05, 0.5
    g = deployed.fzi_gains(**{f"stiffness_{a}": (k if a.startswith("trans") else kr) for a in AXES},
                           **{f"pd_gains_{a}_p": p for a in AXES}, solver_error_scale=s, solver_iterations=1)
    rng = np.random.default_rng(5)
    n = len(scn.q0)
    arm = scn.model.arm
    for _ in range(3):
        q = np.asarray(scn.q0) + rng.normal(0, 0.1, n)
        dq = rng.normal(0, 0.3, n)
        t = float(rng.uniform(0, 1.0))
        ref = scn.reference._replace(rotation=spatial.tool_pose(arm, q)[0])
        contact = spatial_system.measure(scn, q, dq)._replace(force=rng.normal(0, 5, 3))
        new = deployed.fzi_command(g, scn.model, ref, t, q, contact, deployed._fzi_init(g, scn.model, ref, q, dq))
        np.testing.assert_array_equal(np.asarray(new.q_pose), q)  # the first step moves by the old velocity, 0
        momentum = np.asarray(spatial.mass_matrix(deployed.virtual_arm(arm, 0.1), q)) @ np.asarray(new.dq_v) / (0.9 * 0.02 * s * p)
        textbook = operational.ImpedanceGains(k_t=np.full(3, k), k_r=np.full(3, kr), zeta_t=0.0, zeta_r=0.0, k_null=0.0,
                                              d_null=0.0, kf_p=0.0, kf_i=0.0)
        tau_imp, _ = laws.torque(textbook, scn.model, ref, t, q, dq, contact, np.zeros(()))
        rest = np.asarray(spatial.bias(arm, q, dq) + spatial.joint_friction(arm, dq))
        J = np.asarray(spatial.tool_jacobian(arm, q))
        expected = np.asarray(tau_imp) - rest + J[:3].T @ np.asarray(contact.force)
        np.testing.assert_allclose(momentum, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())


# ----------------------------------------------------------------------------------------------
# The parameter file

CPP_TYPES = {"double": "double", "int": "int", "bool": "bool", "std::string": "string",
             "std::vector<std::string>": "string_array"}


def _declarations():
    """{name: type} of the packages' declaring lines (test data), the composed names built as the
    sources build them: the solver's namespace + "/link_mass", "pd_gains.<axis>" + ".p"/".d"."""
    text = (DATA / "declarations.cpp").read_text()
    out = {name: CPP_TYPES[kind] for kind, name in re.findall(r'auto_declare<([\w:<>]+)>\("([\w.]+)"', text)}
    namespace = re.search(r'm_params = "([\w/]+)"', text).group(1)
    out.update({namespace + name: kind for kind, name in re.findall(r'declare_parameter<(\w+)>\(m_params \+ "([\w/]+)"', text)})
    config = re.search(r'gains_config = "(\w+)"', text).group(1)
    pd_type = re.search(r"return m_handle->declare_parameter<(\w+)>\(s", text).group(1)
    for axis in re.findall(r'init\(gains_config \+ "(\.\w+)"', text):
        for leaf in re.findall(r'auto_declare\(m_params \+ "(\.\w+)"\)', text):
            out[config + axis + leaf] = pd_type
    return out


TYPES = {"double": float, "bool": bool, "string": str, "string_array": list, "int": int}


def _flat(node, prefix=""):
    out = {}
    for k, v in node.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def test_the_code_declares_what_the_package_declares():
    assert {k: v[0] for k, v in deployed.FZI_DECLARED.items()} == _declarations()


def test_the_exported_file_matches_the_packages_declarations(scn, tmp_path):
    import msgspec
    (name, text), = deployed.ros_parameters(scn).items()
    doc = msgspec.yaml.decode(text.encode())
    params = _flat(doc["cartesian_compliance_controller"]["ros__parameters"])
    declared = _declarations()
    for key, value in params.items():
        assert type(value) is TYPES[declared[key]], key  # declared, and of its type (500.0, not 500)
    assert set(deployed.FZI_REQUIRED) <= set(params) and params["joints"] == list(scn.model.arm.names)
    example = _flat(msgspec.yaml.decode((DATA / "controller_manager.yaml").read_bytes())["cartesian_compliance_controller"]["ros__parameters"])
    assert set(example) - {"solver.publish_state_feedback"} <= set(params)  # the example's layout
    assert all(type(params[k]) is type(v) for k, v in example.items() if k in params and k != "joints")
    assert doc["controller_manager"]["ros__parameters"]["cartesian_compliance_controller"]["type"] == \
        "cartesian_compliance_controller/CartesianComplianceController"
    for a in AXES:
        assert params[f"stiffness.{a}"] == GAINS[f"stiffness_{a}"] and params[f"pd_gains.{a}.p"] == GAINS[f"pd_gains_{a}_p"]
    assert params["solver.iterations"] == 3 and params["hand_frame_control"] is False
    assert "servo_bandwidth" not in params and "60.0 rad/s" in text
    path = tmp_path / name
    path.write_text(text)
    back = deployed.read_fzi_parameters(path, servo_bandwidth=60.0)
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(back, scn.gains))


@pytest.mark.parametrize("edit,key", [("    trans_y: 400.0", "stiffness.trans_y"), ("    iterations: 3", "solver.iterations"),
                                      ("  hand_frame_control: false", "hand_frame_control")])
def test_a_malformed_parameter_file_is_a_one_line_error_naming_the_key(scn, tmp_path, edit, key):
    text = deployed.ros_parameters(scn)["cartesian_compliance_controller.yaml"]
    assert edit in text, edit
    name = edit.split(":")[0]
    bad_values = {"stiffness.trans_y": ("stiff", "400"), "solver.iterations": ("3.0", "40"),
                  "hand_frame_control": ("1", "true")}[key]
    for bad in bad_values:
        path = tmp_path / "bad.yaml"
        path.write_text(text.replace(edit, f"{name}: {bad}"))
        with pytest.raises(InputError) as err:
            deployed.read_fzi_parameters(path)
        assert key in str(err.value) and "\n" not in str(err.value), bad
    path.write_text(text.replace("  compliance_ref_link:", "  #compliance_ref_link:"))
    with pytest.raises(InputError, match="compliance_ref_link: missing"):
        deployed.read_fzi_parameters(path)
    path.write_text(text.replace("  hand_frame_control:", "  hand_frame_controll:"))
    with pytest.raises(InputError, match="hand_frame_controll: unknown"):
        deployed.read_fzi_parameters(path)


def test_tune_writes_the_parameter_file_beside_gains_yaml(scn, tmp_path):
    assert write_tuned(scn, tmp_path, {"stiffness_trans_z": 321.0}) == {"result.json", "gains.yaml", "cartesian_compliance_controller.yaml"}
    back = deployed.read_fzi_parameters(tmp_path / "cartesian_compliance_controller.yaml")
    assert float(back.stiffness[2]) == 321.0 and float(back.stiffness[1]) == 400.0
