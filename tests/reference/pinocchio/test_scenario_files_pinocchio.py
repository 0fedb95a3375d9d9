"""Scenario files of robots diffforce does not ship (docs/scenarios.md): a Kinova arm, a 4-joint arm
with a prismatic joint and a UR3 whose URDF lives outside example-robot-data, each holding, pressing
on a table and wiping along a polyline, checked step by step against Pinocchio's dynamics of the
same URDF. (The rest of the scenario files' checks: tests/unit/simulation/test_scenario_files.py.)"""
import math
import shutil

import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce.physics import urdf
from diffforce.simulation import robots

df.configure()
pytestmark = pytest.mark.skipif(not robots.available(), reason="example-robot-data is not installed")


# ---------------------------------------------------------------------------------------------
# Robots not shipped: each with a hold, a press on a table and a wipe along a polyline

FOUR_JOINTS = """<robot name="four">
  <link name="base"><inertial><mass value="2"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l1"><inertial><origin xyz="0 0 0.1"/><mass value="1.5"/><inertia ixx="0.01" iyy="0.01" izz="0.004" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0.2 0 0"/><mass value="1.2"/><inertia ixx="0.002" iyy="0.02" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l3"><inertial><origin xyz="0.05 0 0"/><mass value="0.6"/><inertia ixx="0.001" iyy="0.003" izz="0.003" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l4"><inertial><origin xyz="0.03 0 0"/><mass value="0.3"/><inertia ixx="0.0005" iyy="0.0006" izz="0.0006" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="flange"/>
  <joint name="yaw" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="3"/></joint>
  <joint name="pitch" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.3"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="100" velocity="3"/></joint>
  <joint name="slide" type="prismatic"><parent link="l2"/><child link="l3"/><origin xyz="0.4 0 0"/><axis xyz="1 0 0"/><limit lower="-0.1" upper="0.2" effort="200" velocity="1"/></joint>
  <joint name="wrist" type="revolute"><parent link="l3"/><child link="l4"/><origin xyz="0.1 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="50" velocity="3"/></joint>
  <joint name="mount" type="fixed"><parent link="l4"/><child link="flange"/><origin xyz="0.06 0 0" rpy="0 3.141592653589793 0"/></joint>
</robot>
"""

STIFFNESS = """law = "spatial_stiffness"
[controller.gains]
kp_t = [300.0, 300.0, 300.0]
kv_t = [40.0, 40.0, 40.0]
kp_r = 0.0
kv_r = 0.5
"""
IMPEDANCE = """law = "impedance"
[controller.gains]
k_t = [600.0, 600.0, 600.0]
k_r = [30.0, 30.0, 30.0]
zeta_t = 1.0
zeta_r = 1.0
k_null = 2.0
d_null = 0.5
kf_p = 0.5
kf_i = 10.0
"""


def robot_table(kind, folder):
    """The [robot] table of each robot, and its controller for force tasks."""
    if kind == "kinova":
        return ("""description = "kinova_description/robots/kinova.urdf"
end_link = "j2s6s200_end_effector"
q0 = [0.3, 3.6, 2.2, 2.8, 2.6, 0.3]
[robot.start]
xyz = [0.05, -0.45, 0.35]
rotation = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
""", IMPEDANCE)
    if kind == "four":
        (folder / "four.urdf").write_text(FOUR_JOINTS)
        return 'urdf = "four.urdf"\nq0 = [0.0, 0.4, 0.05, 0.9]\n', STIFFNESS
    # a UR3 whose URDF lives outside example-robot-data
    shutil.copy(urdf.robot_description("ur_description/urdf/ur3_robot.urdf"), folder / "my_ur3.urdf")
    return ('urdf = "my_ur3.urdf"\nend_link = "tool0"\nq0 = [0.0, -1.7, 1.7, -1.57, -1.57, 0.0]\n', IMPEDANCE)


TASKS = {
    "hold": ('law = "joint_pd"\n[controller.gains]\nkp = 50.0\nkd = 5.0\n', "", 0.05, "0.05"),
    "press": (None, '[reference.force]\ntype = "step"\nvalue = 10.0\nrate = 20.0\n', 0.0, "1.0"),
    "wipe": (None, '[reference.force]\ntype = "step"\nvalue = 5.0\nrate = 20.0\n[reference.path]\ntype = "polyline"\n'
             'points = [[0.01, 0.0], [0.01, 0.01]]\nspeed = 0.1\n', 0.0, "0.3"),
}


def scenario_text(kind, task, folder):
    robot, force_law = robot_table(kind, folder)
    law, reference, clearance, duration = TASKS[task]
    return (f"[robot]\n{robot.split('[robot.start]')[0]}armature = 0.05\ndamping = 0.0\nfriction = 0.0\n"
            f"[robot.tool]\nlength = 0.05\n" + ("[robot.start]" + robot.split("[robot.start]")[1] if "[robot.start]" in robot else "")
            + f'[surface]\ntype = "table"\nclearance = {clearance}\nk_e = 20000.0\n'
            + f"[controller]\n{law or force_law}{reference}[horizon]\nduration = {duration}\ndt = 0.001\n")


pin = pytest.importorskip("pinocchio")


def pinocchio_steps(scn, path, end, traj, every=5):
    """Largest difference between each sample k+1 and one RK4 step from sample k under the held torque
    with Pinocchio's ABA of the same URDF (the tip's spring force added through the tool point's Jacobian)."""
    model = pin.buildModelFromUrdf(str(path))
    arm = scn.plant.arm
    lock = [model.getJointId(j) for j in model.names[1:] if j not in arm.names]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    model.armature = np.asarray(arm.armature)
    data, frame = model.createData(), model.getFrameId(end)
    n, dt = arm.dof, float(scn.dt)
    surface, k_e = scn.plant.surface, float(scn.plant.contact.k_e)

    def config(theta):
        return np.concatenate([[t] if model.joints[i + 1].nq == 1 else [math.cos(t), math.sin(t)] for i, t in enumerate(theta)])

    def field(q, v, tau):
        qp = config(q)
        pin.forwardKinematics(model, data, qp, v)
        pin.updateFramePlacements(model, data)
        M = data.oMf[frame]
        x = M.translation + float(arm.tool_length) * M.rotation[:, 2]
        J = pin.computeFrameJacobian(model, data, qp, frame, pin.LOCAL_WORLD_ALIGNED)
        r = x - M.translation
        J_x = J[:3] - np.cross(r[None, :], J[3:].T).T  # the tool point's velocity: v + ω × r
        d = float(surface.depth(jnp.asarray(x))) + float(arm.tip_radius)
        normal = np.asarray(surface.outward(jnp.asarray(x)))
        force = (k_e * d if d > 0 else 0.0) * normal
        return v, pin.aba(model, data, qp, v, tau + J_x.T @ force)

    q = np.stack([np.asarray(traj[f"q{i + 1}"]) for i in range(n)], 1)
    v = np.stack([np.asarray(traj[f"dq{i + 1}"]) for i in range(n)], 1)
    tau = np.stack([np.asarray(traj[f"tau{i + 1}"]) for i in range(n)], 1)
    worst = 0.0
    for k in range(0, len(q) - 1, every):
        h, u = dt / scn.substeps, (q[k], v[k])
        for _ in range(scn.substeps):
            k1 = field(*u, tau[k])
            k2 = field(u[0] + h / 2 * k1[0], u[1] + h / 2 * k1[1], tau[k])
            k3 = field(u[0] + h / 2 * k2[0], u[1] + h / 2 * k2[1], tau[k])
            k4 = field(u[0] + h * k3[0], u[1] + h * k3[1], tau[k])
            u = tuple(u[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(2))
        worst = max(worst, float(np.max(np.abs(u[0] - q[k + 1]))), float(np.max(np.abs(u[1] - v[k + 1]))))
    return worst


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["kinova", "four", "ur3_file"])
@pytest.mark.parametrize("task", list(TASKS))
def test_robots_not_shipped_agree_with_pinocchio(tmp_path, kind, task):
    file = tmp_path / f"{kind}_{task}.toml"
    file.write_text(scenario_text(kind, task, tmp_path))
    scn = df.scenario(str(file))
    traj = df.simulate(scn)
    path = {"kinova": urdf.robot_description("kinova_description/robots/kinova.urdf"), "four": tmp_path / "four.urdf",
            "ur3_file": tmp_path / "my_ur3.urdf"}[kind]
    end = {"kinova": "j2s6s200_end_effector", "four": "flange", "ur3_file": "tool0"}[kind]
    assert pinocchio_steps(scn, path, end, traj) < 1e-10
    if task == "press":
        assert abs(float(traj["f_n"][-1]) - 10.0) < 0.3  # within 3 %
    if task == "wipe":
        assert float(traj["f_n"][-1]) > 0  # in contact along the path
    assert np.all(np.isfinite(np.asarray(traj["q1"])))
