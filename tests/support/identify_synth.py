"""Synthetic robot logs for the identification tests: a 3-joint spatial arm written as URDF, its
"true" twin (masses ±20 %, shifted centres of mass, friction added) simulated by MuJoCo under a
PD controller tracking an exciting trajectory, then logged the way a robot logs: noise, torque
quantisation, time-stamp jitter, a torque offset."""
import re

import numpy as np

LINKS = (  # (mass, com, (ixx, iyy, izz, ixy, ixz, iyz)) of the prior
    (3.0, (0.0, 0.01, 0.12), (0.03, 0.03, 0.01, 0.0, 0.0, 0.0)),
    (2.0, (0.18, 0.0, 0.01), (0.004, 0.025, 0.025, 0.0, 0.001, 0.0)),
    (1.2, (0.14, 0.01, 0.0), (0.002, 0.012, 0.012, 0.0005, 0.0, 0.0)),
)


def arm_urdf(links=LINKS, damping=(0.0, 0.0, 0.0), friction=(0.0, 0.0, 0.0)) -> str:
    """base -> j1 (z) -> l1 -> j2 (y, 0.3 up) -> l2 -> j3 (y, 0.4 along x) -> l3 -> tool (fixed, 0.3 along x)."""
    joints = (("j1", "base", "l1", "0 0 0.1", "0 0 1"), ("j2", "l1", "l2", "0 0 0.3", "0 1 0"),
              ("j3", "l2", "l3", "0.4 0 0", "0 1 0"))
    out = ['<robot name="arm3">', '<link name="base"/>']
    for (m, c, I), (name, parent, child, xyz, axis), b, f in zip(links, joints, damping, friction):
        ixx, iyy, izz, ixy, ixz, iyz = I
        out.append(f'<link name="{child}"><inertial><origin xyz="{c[0]} {c[1]} {c[2]}" rpy="0 0 0"/><mass value="{m}"/>'
                   f'<inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" ixy="{ixy}" ixz="{ixz}" iyz="{iyz}"/></inertial>'
                   '<visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual></link>')
        out.append(f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
                   f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axis}"/>'
                   f'<limit lower="-6" upper="6" effort="200" velocity="10"/><dynamics damping="{b}" friction="{f}"/></joint>')
    out.append('<link name="tool"/><joint name="tool_joint" type="fixed"><parent link="l3"/><child link="tool"/>'
               '<origin xyz="0.3 0 0" rpy="0 0 0"/></joint></robot>')
    return "\n".join(out)


def true_links(seed=1):
    """The prior's links with masses scaled by 0.8-1.2, centres of mass shifted by up to 3 cm and
    inertias scaled with the mass (still physical)."""
    rng = np.random.default_rng(seed)
    out = []
    for m, c, I in LINKS:
        s = rng.uniform(0.8, 1.2)
        out.append((m * s, tuple(np.asarray(c) + rng.uniform(-0.03, 0.03, 3)), tuple(np.asarray(I) * s)))
    return tuple(out)


TRUE_DAMPING, TRUE_FRICTION, TRUE_OFFSET = (0.3, 0.2, 0.1), (0.4, 0.3, 0.15), (0.2, -0.15, 0.05)


def trajectory(t, seed=0, amplitude=(1.2, 0.8, 1.0)):
    """A Fourier series per joint (exciting: several frequencies), its positions, velocities,
    accelerations (k, 3)."""
    rng = np.random.default_rng(seed)
    w = 2 * np.pi * np.array([0.2, 0.35, 0.55, 0.8])
    a = rng.normal(size=(3, 4)) / np.arange(1, 5)
    b = rng.normal(size=(3, 4)) / np.arange(1, 5)
    scale = np.asarray(amplitude)[:, None] / np.sum(np.abs(a) + np.abs(b), axis=1, keepdims=True)
    a, b = a * scale, b * scale
    arg = t[:, None, None] * w
    q = np.sum(a * np.sin(arg) + b * np.cos(arg), axis=-1) + np.array([0.0, 0.6, -0.9])
    dq = np.sum(w * (a * np.cos(arg) - b * np.sin(arg)), axis=-1)
    ddq = np.sum(-w ** 2 * (a * np.sin(arg) + b * np.cos(arg)), axis=-1)
    return q, dq, ddq


def simulate(urdf_text, duration=10.0, dt=1e-3, seed=0, armature=(0.0, 0.0, 0.0), friction=TRUE_FRICTION,
             slip=0.01, force=None, stribeck=(0.0, 0.0, 0.0), stribeck_speed=0.1, substeps=1):
    """MuJoCo (its own URDF import, semi-implicit Euler) under PD + feedforward-free tracking of
    `trajectory`; Coulomb friction with a Stribeck excess at low speed,
    -(f + s exp(-(q̇/stribeck_speed)²)) tanh(q̇/slip), applied beside the motor (MuJoCo's damping is
    the URDF's). `force(data, model)`: an extra world force on the last body (a surface), returning
    what to log. `substeps` MuJoCo steps per logged sample, the motor torque held and the friction
    updated in each (a steep friction law needs them: explicit friction rings where its slope times
    the step outgrows the inertia). Returns dict of t, q, dq, tau (the motor torque) and the
    logged force (if any)."""
    import mujoco
    text = re.sub(r"<(visual|collision)>.*?</\1>", "", urdf_text, flags=re.S)
    model = mujoco.MjModel.from_xml_string(text)
    model.opt.timestep = dt / substeps
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    model.dof_armature[:] = armature
    data = mujoco.MjData(model)
    steps = int(round(duration / dt))
    t = np.arange(steps) * dt
    qr, dqr, _ = trajectory(t, seed)
    data.qpos[:], data.qvel[:] = qr[0], dqr[0]
    kp, kd = np.array([400.0, 600.0, 200.0]), np.array([40.0, 60.0, 20.0])
    log = dict(t=t, q=np.zeros((steps, 3)), dq=np.zeros((steps, 3)), tau=np.zeros((steps, 3)), f=np.zeros(steps))
    for k in range(steps):
        mujoco.mj_forward(model, data)
        tau = kp * (qr[k] - data.qpos) + kd * (dqr[k] - data.qvel) + data.qfrc_bias
        log["q"][k], log["dq"][k], log["tau"][k] = data.qpos, data.qvel, tau
        if force is not None:
            log["f"][k] = force(model, data)
        for _ in range(substeps):
            level = np.asarray(friction) + np.asarray(stribeck) * np.exp(-(data.qvel / stribeck_speed) ** 2)
            data.qfrc_applied[:] = tau - level * np.tanh(data.qvel / slip)
            mujoco.mj_step(model, data)
    return log


def degrade(log, seed=0, noise_q=1e-5, noise_dq=2e-3, noise_tau=0.05, quantum=0.01, jitter=1e-4,
            offset=TRUE_OFFSET):
    """A robot's log of the true signals: time stamps jittered (the samples are where they were;
    the stamps err), noise, torque quantisation and offsets."""
    rng = np.random.default_rng(seed)
    out = dict(log)
    n = len(log["t"])
    out["t"] = log["t"] + rng.uniform(-jitter, jitter, n) if jitter else log["t"]
    out["q"] = log["q"] + rng.normal(0, noise_q, log["q"].shape)
    out["dq"] = log["dq"] + rng.normal(0, noise_dq, log["dq"].shape)
    tau = log["tau"] + np.asarray(offset) + rng.normal(0, noise_tau, log["tau"].shape)
    out["tau"] = np.round(tau / quantum) * quantum if quantum else tau
    return out


def columns(log, forces=()):
    cols = {"t": log["t"]}
    for kind in ("q", "dq", "tau"):
        cols.update({f"{kind}{i + 1}": log[kind][:, i] for i in range(log[kind].shape[1])})
    for f in forces:
        cols[f] = log["f"]
    return cols


PANDA = "panda_description/urdf/panda.urdf"


def panda_logs(folder, samples=3000, seed=0, noise_tau=0.05):
    """A synthetic Panda log (train.csv; the scenarios' chain to panda_link8, the hand lumped into
    link 7): link 7 heavier by 20 % with its centre of mass shifted, viscous and Coulomb friction,
    torques from the project's inverse dynamics along a Fourier trajectory, with noise. Returns
    the true arm."""
    import jax

    from diffforce import _io
    from diffforce.physics import spatial, urdf
    prior = urdf.load(urdf.robot_description(PANDA), end_link="panda_link8")
    n = prior.dof
    rng = np.random.default_rng(seed)
    truth = prior.replace(mass=prior.mass.at[6].multiply(1.2), com=prior.com.at[6].add(0.01),
                          damping=np.full(n, 0.2), friction=np.full(n, 0.3))
    w = 2 * np.pi * np.array([0.15, 0.3, 0.45, 0.7])
    a, b = rng.normal(size=(2, n, 4)) * 0.25 / np.arange(1, 5)
    t = np.arange(samples) * 1e-3
    arg = t[:, None, None] * w
    q = np.asarray(0.5 * (prior.lower + prior.upper)) + np.sum(a * np.sin(arg) + b * np.cos(arg), -1)
    dq = np.sum(w * (a * np.cos(arg) - b * np.sin(arg)), -1)
    ddq = np.sum(-w ** 2 * (a * np.sin(arg) + b * np.cos(arg)), -1)
    tau = np.asarray(jax.jit(jax.vmap(lambda x, v, c: spatial.inverse_dynamics(truth, x, v, c)))(q, dq, ddq))
    tau = tau + rng.normal(0, noise_tau, q.shape)
    _io.write_csv(folder / "train.csv", columns(dict(t=t, q=q, dq=dq, tau=tau)))
    return truth
