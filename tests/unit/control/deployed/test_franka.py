"""The deployed laws (control/deployed.py, docs/deployed.md): franka_example_controllers'
cartesian_impedance_example_controller against a NumPy re-implementation of its equations (SVD
damped pseudo-inverse, SciPy quaternions and slerp), its reduction to the textbook impedance, and
its parameter file against the package's declarations (tests/data/franka_ros/)."""
import dataclasses
import re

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

DATA = DATA / "franka_ros"
GAINS = dict(translational_stiffness=350.0, rotational_stiffness=25.0, nullspace_stiffness=8.0,
             filter_params=0.3, delta_tau_max=0.05)


@pytest.fixture(scope="module")
def press():
    df.configure()
    return df.scenario("panda_press_table", duration=0.03).replace(gains=deployed.franka_gains(**GAINS))


def _kin(scn, q, dq):
    arm = scn.model.arm
    R, x = (np.asarray(a) for a in spatial.tool_pose(arm, q))
    J = np.asarray(spatial.tool_jacobian(arm, q))
    cor = np.asarray(spatial.bias(arm, q, dq)) - np.asarray(spatial.gravity(arm, q))
    return R, x, J, cor, np.asarray(spatial.gravity(arm, q))


def _target(scn, g, t):
    ref = scn.reference
    E, o = np.asarray(ref.frame), np.asarray(ref.origin)
    h_origin = -(float(scn.model.surface.depth(ref.origin)) + float(scn.model.arm.tip_radius))
    h = float(ref.height(t)) - float(ref.force(t)) / g["translational_stiffness"]
    return o + float(ref.position(t)) * E[0] + float(ref.lateral(t)) * E[1] + (h - h_origin) * E[2]


def numpy_law(scn, g, t, q, dq, mem):
    """The package's update() as its .cpp reads, filters first (docs/deployed.md); mem: dict."""
    a = g["filter_params"]
    Kt = np.array([g["translational_stiffness"], g["rotational_stiffness"]])
    K = a * Kt + (1 - a) * mem["K"]
    D = a * 2 * np.sqrt(Kt) + (1 - a) * mem["D"]
    kns = a * g["nullspace_stiffness"] + (1 - a) * mem["k_ns"]
    x_d = a * _target(scn, g, t) + (1 - a) * mem["x_d"]
    rot_t = Rotation.from_matrix(np.asarray(scn.reference.rotation))
    rot_d = Slerp([0.0, 1.0], Rotation.concatenate([mem["rot_d"], rot_t]))([a])[0]
    R, x, J, cor, G = _kin(scn, q, dq)
    quat, quat_d = Rotation.from_matrix(R).as_quat(), rot_d.as_quat()  # (x, y, z, w)
    if quat @ quat_d < 0:
        quat = -quat
    err_vec = (Rotation.from_quat(quat).inv() * Rotation.from_quat(quat_d)).as_quat()
    err_vec = err_vec[:3] * np.sign(err_vec[3] if err_vec[3] != 0 else 1.0)  # SciPy may flip the sign; Eigen keeps it
    e = np.concatenate([x - x_d, -R @ err_vec])
    Kd, Dd = np.repeat(K, 3), np.repeat(D, 3)
    U, s, Vt = np.linalg.svd(J.T)  # J.T (7, 6) = U diag(s) Vt
    S = np.zeros((6, 7))
    S[:6, :6] = np.diag(s / (s**2 + 0.2**2))
    pinv = Vt.T @ S @ U.T
    tau_d = (J.T @ (-Kd * e - Dd * (J @ dq)) + (np.eye(7) - J.T @ pinv) @ (kns * (np.asarray(scn.reference.posture) - q)
             - 2 * np.sqrt(kns) * dq) + cor)
    tau = mem["tau"] + np.clip(tau_d - mem["tau"], -g["delta_tau_max"], g["delta_tau_max"])
    return dict(K=K, D=D, k_ns=kns, x_d=x_d, rot_d=rot_d, tau=tau), tau + G


def _random_state(rng, scn):
    q = np.asarray(scn.q0) + rng.normal(0, 0.1, 7)
    dq = rng.normal(0, 0.3, 7)
    rot_d = Rotation.from_matrix(np.asarray(scn.reference.rotation)) * Rotation.from_rotvec(rng.normal(0, 0.2, 3))
    mem = dict(K=rng.uniform(0, 300, 2), D=rng.uniform(0, 30, 2), k_ns=rng.uniform(0, 10),
               x_d=np.asarray(spatial.tool_pose(scn.model.arm, q)[1]) + rng.normal(0, 0.02, 3), rot_d=rot_d,
               tau=rng.normal(0, 2, 7))
    return q, dq, mem


def _jax_memory(mem):
    x, y, z, w = mem["rot_d"].as_quat()
    return deployed.FrankaState(*(np.asarray(v, float) for v in (mem["K"], mem["D"], mem["k_ns"], mem["x_d"],
                                                                  [w, x, y, z], mem["tau"])))


@pytest.mark.slow
def test_the_law_matches_a_numpy_reimplementation_at_random_states(press):
    rng = np.random.default_rng(39)
    g = GAINS
    for _ in range(5):
        q, dq, mem = _random_state(rng, press)
        t = float(rng.uniform(0, 0.5))
        ref_mem, ref_tau = numpy_law(press, g, t, q, dq, mem)
        new = deployed.franka_command(press.gains, press.model, press.reference, t, q, dq, _jax_memory(mem))
        tau, _ = laws.torque(press.gains, press.model, press.reference, t, q, dq, None, new)
        np.testing.assert_allclose(np.asarray(tau), ref_tau, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(new.x_d), ref_mem["x_d"], rtol=0, atol=1e-12)
        x, y, z, w = ref_mem["rot_d"].as_quat()
        quat = np.asarray(new.quat_d)
        np.testing.assert_allclose(quat * np.sign(quat[0]), np.array([w, x, y, z]) * np.sign(w), atol=1e-12)
    assert np.any(np.abs(ref_tau - (mem["tau"] + _kin(press, q, dq)[4])) == pytest.approx(g["delta_tau_max"]))  # the limit binds


@pytest.mark.slow
def test_a_short_rollout_matches_the_numpy_law_step_by_step(press):
    traj = {k: np.asarray(v) for k, v in df.simulate(press).items()}
    q0 = np.asarray(press.q0)
    R0, x0 = (np.asarray(a) for a in spatial.tool_pose(press.model.arm, q0))
    mem = dict(K=np.zeros(2), D=np.zeros(2), k_ns=20.0, x_d=x0, rot_d=Rotation.from_matrix(R0), tau=np.zeros(7))
    limited = 0
    for k in range(len(traj["t"])):
        q = np.array([traj[f"q{i}"][k] for i in range(1, 8)])
        dq = np.array([traj[f"dq{i}"][k] for i in range(1, 8)])
        prev = mem["tau"]
        mem, tau = numpy_law(press, GAINS, float(traj["t"][k]), q, dq, mem)
        limited += np.any(np.abs(mem["tau"] - prev) >= GAINS["delta_tau_max"] - 1e-12)
        np.testing.assert_allclose([traj[f"tau_cmd{i}"][k] for i in range(1, 8)], tau, rtol=1e-9, atol=1e-9)
    assert limited > 0  # the rate limit is exercised


@pytest.mark.slow
def test_without_filters_and_limits_it_is_the_textbook_impedance(press):
    """α = 1, δτ_max never binding, k_ns = 0 and a frictionless model: ImpedanceGains with k_t = K,
    k_r = K_rot/2, ζ_t,i = 1/√m_i(q), ζ_r,i = √(2/m_r,i(q)), no force loop (docs/deployed.md)."""
    arm = press.model.arm
    model = press.model._replace(arm=dataclasses.replace(arm, damping=0 * arm.damping, friction=0 * arm.friction))
    g = deployed.franka_gains(translational_stiffness=300.0, rotational_stiffness=20.0, nullspace_stiffness=0.0,
                              filter_params=1.0, delta_tau_max=1e9)
    ref = press.reference
    rng = np.random.default_rng(7)
    for _ in range(4):
        q = np.asarray(press.q0) + rng.normal(0, 0.1, 7)
        dq = rng.normal(0, 0.3, 7)
        t = float(rng.uniform(0, 1.0))
        mem = deployed.franka_command(g, model, ref, t, q, dq, deployed._franka_init(g, model, ref, press.q0, press.dq0))
        tau, _ = laws.torque(g, model, ref, t, q, dq, None, mem)
        J = np.asarray(spatial.tool_jacobian(model.arm, q))
        Linv = J @ np.linalg.solve(np.asarray(spatial.mass_matrix(model.arm, q)), J.T)
        E = np.asarray(ref.frame)
        E6 = np.block([[E, np.zeros((3, 3))], [np.zeros((3, 3)), E]])
        m = 1.0 / np.einsum("ij,jk,ik->i", E6, Linv, E6)
        textbook = operational.ImpedanceGains(k_t=np.full(3, 300.0), k_r=np.full(3, 10.0), zeta_t=1 / np.sqrt(m[:3]),
                                              zeta_r=np.sqrt(2 / m[3:]), k_null=0.0, d_null=0.0, kf_p=0.0, kf_i=0.0)
        contact = spatial_system.measure(press, q, dq)
        tau_ref, _ = laws.torque(textbook, model, ref, t, q, dq, contact, np.zeros(()))
        np.testing.assert_allclose(np.asarray(tau), np.asarray(tau_ref), rtol=1e-12, atol=1e-12 * np.abs(tau_ref).max())


# ----------------------------------------------------------------------------------------------
# The parameter file

def _declarations():
    """(name, type, default, min, max) of each gen.add in the package's cfg (test data)."""
    rows = re.findall(r'gen\.add\("(\w+)",\s*(\w+),\s*\d+,\s*"[^"]*",\s*([\d.]+),\s*([\d.]+),\s*([\d.]+)\)',
                      (DATA / "compliance_param.cfg").read_text())
    return {name: (kind, float(d), float(lo), float(hi)) for name, kind, d, lo, hi in rows}


@pytest.mark.slow
def test_the_exported_file_matches_the_packages_declarations(press, tmp_path):
    import msgspec
    files = deployed.ros_parameters(press)
    (name, text), = files.items()
    doc = msgspec.yaml.decode(text.encode())
    ctl = doc["cartesian_impedance_example_controller"]
    package = msgspec.yaml.decode((DATA / "franka_example_controllers.yaml").read_bytes())["cartesian_impedance_example_controller"]
    assert set(ctl) - {"dynamic_reconfigure_compliance_param_node"} == set(package)
    assert ctl["type"] == package["type"]
    assert ctl["joint_names"] == [j.replace("$(arg arm_id)", ctl["arm_id"]) for j in package["joint_names"]]
    params = ctl["dynamic_reconfigure_compliance_param_node"]
    declared = _declarations()
    assert set(params) == set(declared) and len(declared) == 3
    for key, value in params.items():
        kind, _, lo, hi = declared[key]
        assert kind == "double_t" and type(value) is float and lo <= value <= hi, key
        assert value == GAINS[key]
    assert "NOTE: filter_params" in text and "WARNING" not in text  # 0.3 is not the compiled-in 0.005
    path = tmp_path / name
    path.write_text(text)
    back = deployed.read_franka_parameters(path)
    assert {k: float(getattr(back, k)) for k in declared} == {k: GAINS[k] for k in declared}
    assert float(back.filter_params) == 0.005 and float(back.delta_tau_max) == 1.0  # the header's constants
    assert deployed.ros_parameters(df.scenario("panda_press_table")) is None  # textbook laws export none


@pytest.mark.parametrize("edit,key", [("rotational_stiffness: 25.0", "rotational_stiffness"),
                                      ("translational_stiffness: 350.0", "translational_stiffness"),
                                      ("nullspace_stiffness: 8.0", "nullspace_stiffness")])
def test_a_malformed_parameter_file_is_a_one_line_error_naming_the_key(press, tmp_path, edit, key):
    text = deployed.ros_parameters(press)["cartesian_impedance_example_controller.yaml"]
    assert edit in text
    for bad in (edit.split(":")[0] + ": stiff", edit.split(":")[0] + ": 1000.0"):
        path = tmp_path / "bad.yaml"
        path.write_text(text.replace(edit, bad))
        with pytest.raises(InputError) as err:
            deployed.read_franka_parameters(path)
        assert key in str(err.value) and "\n" not in str(err.value)
    path.write_text(text.replace(edit, edit + "\n    damping: 3.0"))
    with pytest.raises(InputError, match="damping: unknown"):
        deployed.read_franka_parameters(path)


def test_tune_writes_the_parameter_file_beside_gains_yaml(press, tmp_path):
    """studies/tuning/loop.py's _write: the tuned values (here one gain) go into the deployed file."""
    assert write_tuned(press, tmp_path, {"translational_stiffness": 321.0}) == {"result.json", "gains.yaml", "cartesian_impedance_example_controller.yaml"}
    back = deployed.read_franka_parameters(tmp_path / "cartesian_impedance_example_controller.yaml")
    assert float(back.translational_stiffness) == 321.0 and float(back.rotational_stiffness) == GAINS["rotational_stiffness"]
