"""One Panda rollout under joint PD plus gravity compensation (docs/spec.md §12), 1 ms RK4, against
the alternatives a user would pick, in one run on this machine:

- diffforce.spatial: `integrators.rk4` (stages as a `lax.scan`), the controller's gravity and the forward
  dynamics (CRBA, RNEA, Cholesky) in every stage, compiled once;
- MuJoCo's C simulator (its RK4) with the same controller in a Python loop, once per step;
- Pinocchio's ABA with RK4 in NumPy, the controller in every stage.

All three start from the same state and must end at the same joint positions (to 1e-8 rad); the
controller holds its torque over each step on MuJoCo's side, so there the hold differs (O(dt)).
The user's work is counted: steps of the rollout.

And the gradients a tuner needs (`gradients`): value, reverse- and forward-mode gradient of a
0.6 s Panda impedance press loss (force and tangent tracking) in 7 gains, each compiled afresh.

And the batched rates (a vmap of the public API over 64 gains; MuJoCo's own C batch,
`mujoco.rollout`, on open-loop torques with 2 threads; MJX, MuJoCo in JAX, under the same PD in a
`lax.scan`). XLA's options are per process, so each JAX configuration runs in a subprocess of its own:
the XLA options diffforce sets (YNNPACK library fusions off among them), the same with jaxlib's
YNNPACK fusions as XLA makes them by itself, and with XLA's fusion emitters off
(`--xla_cpu_use_fusion_emitters=false`, without which MJX was two orders of magnitude slower on jaxlib
0.10's CPU backend).

Run: python benchmarks/bench_spatial.py   (writes benchmarks/results/spatial.json)
     python benchmarks/bench_spatial.py gradients   (writes benchmarks/results/spatial_gradients.json)
"""
import json
import re
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import diffforce  # noqa: F401  (first: it configures XLA before JAX starts its backend)
from diffforce import _io  # noqa: E402  (strict JSON: non-finite numbers as null)

jax.config.update("jax_enable_x64", True)
from report import print_table  # noqa: E402

from diffforce.physics import spatial, urdf  # noqa: E402
from diffforce.simulation.integrators import rk4  # noqa: E402

STEPS, DT, REPEATS = 2000, 1e-3, 5
KP, KD = 100.0, 20.0
READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
START = READY + np.array([0.2, -0.1, 0.15, 0.2, -0.1, 0.1, 0.2])
PATH = urdf.robot_description("panda_description/urdf/panda.urdf")


def best(fn):
    fn()
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def diffforce_rollout():
    arm = urdf.load(PATH, end_link="panda_link8", armature=0.1)
    arm = arm.replace(damping=0 * arm.damping, friction=0 * arm.friction)
    target = jnp.asarray(READY)

    def field(q, dq):
        tau = KP * (target - q) - KD * dq + spatial.gravity(arm, q)
        return dq, spatial.forward_dynamics(arm, q, dq, tau)

    def step(x, _):
        return rk4(lambda t, q, dq: field(q, dq), 0.0, *x, DT, as_loop=True), None

    run = jax.jit(lambda q0: jax.lax.scan(step, (q0, jnp.zeros(7)), length=STEPS)[0][0])
    t0 = time.perf_counter()
    compiled = run.lower(jnp.asarray(START)).compile()
    compile_s = time.perf_counter() - t0
    seconds, q = best(lambda: np.asarray(compiled(jnp.asarray(START))))
    return seconds, compile_s, q


def mujoco_rollout():
    import mujoco
    model = mujoco_model()
    data = mujoco.MjData(model)
    n = model.nv  # the fingers are joints of MuJoCo's model too: held at zero by a stiff PD

    def run():
        mujoco.mj_resetData(model, data)
        data.qpos[:7] = START
        target = np.concatenate([READY, np.zeros(n - 7)])
        for _ in range(STEPS):
            mujoco.mj_forward(model, data)
            gain = np.where(np.arange(n) < 7, KP, 1e3)
            data.qfrc_applied[:] = gain * (target - data.qpos) - KD * data.qvel + data.qfrc_bias - 0 * data.qvel
            mujoco.mj_step(model, data)
        return data.qpos[:7].copy()
    return best(run)


def pinocchio_rollout():
    import pinocchio as pin
    model = pin.buildModelFromUrdf(str(PATH))
    lock = [model.getJointId(j) for j in model.names[1:] if not j.startswith("panda_joint")]
    model = pin.buildReducedModel(model, lock, pin.neutral(model))
    model.armature[:] = 0.1
    data = model.createData()

    def field(q, dq):
        tau = KP * (READY - q) - KD * dq + pin.computeGeneralizedGravity(model, data, q)
        return dq, pin.aba(model, data, q, dq, tau)

    def run():
        q, dq = START.copy(), np.zeros(7)
        for _ in range(STEPS):
            k1 = field(q, dq)
            k2 = field(q + DT / 2 * k1[0], dq + DT / 2 * k1[1])
            k3 = field(q + DT / 2 * k2[0], dq + DT / 2 * k2[1])
            k4 = field(q + DT * k3[0], dq + DT * k3[1])
            q, dq = q + DT / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]), dq + DT / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        return q
    return best(run)


def public_api_rollouts(devices: int = 1):
    """The same rollout through the public API (a Scenario with joint PD, continuous control, the
    table out of reach; the step also evaluates the tip contact and the sample's columns), one
    lane and vmapped over LANES gains on each of `devices` CPU devices (shard_map, as `diffforce
    sweep` splits its rows)."""
    from jax.sharding import NamedSharding, PartitionSpec

    import diffforce as df
    from diffforce.analysis import losses
    from diffforce.control import operational
    df.configure(cpu_devices=devices if devices > 1 else None)
    base = df.scenario("panda_hold", duration=STEPS * DT, control="continuous")
    arm = base.plant.arm.replace(damping=0 * base.plant.arm.damping, friction=0 * base.plant.arm.friction,
                                 tool_length=jnp.asarray(0.0), effort_limit=jnp.full(7, jnp.inf))  # as the anchor: no saturation
    plant = base.plant._replace(arm=arm, surface=df.solids.table(-10.0))
    gains = operational.JointPDGains(jnp.full(7, KP), jnp.full(7, KD))
    scn = base.replace(plant=plant, model=df.Model(*plant), gains=gains, q0=jnp.asarray(START),
                       reference=base.reference._replace(posture=jnp.asarray(READY)))
    reducer = losses.time_average([losses.tracking("position", 1.0)], scn.duration)
    one = jax.jit(lambda kp: df.rollout(df.with_params(scn, kp_q1=kp), reducer))
    t0 = time.perf_counter()
    jax.block_until_ready(one(KP))
    compile_one = time.perf_counter() - t0
    single, _ = best(lambda: jax.block_until_ready(one(KP)))
    lanes = jax.vmap(lambda kp: df.rollout(df.with_params(scn, kp_q1=kp), reducer))
    mesh = jax.make_mesh((devices,), ("rows",))
    kps = jnp.linspace(80.0, 120.0, LANES * devices)
    kps = kps if devices == 1 else jax.device_put(kps, NamedSharding(mesh, PartitionSpec("rows")))
    many = jax.jit(lanes if devices == 1 else jax.shard_map(lanes, mesh=mesh, in_specs=PartitionSpec("rows"),
                                                              out_specs=PartitionSpec("rows"), check_vma=False))
    t0 = time.perf_counter()
    jax.block_until_ready(many(kps))
    compile_many = time.perf_counter() - t0
    batched, _ = best(lambda: jax.block_until_ready(many(kps)))
    traj_q = df.rollout(scn)  # the trajectory, to compare the end state with the anchor's
    q_end = np.array([float(traj_q[f"q{i + 1}"][-1]) for i in range(7)])
    return single, compile_one, batched, compile_many, q_end


LANES = 64
FUSION_EMITTERS_OFF = "--xla_cpu_use_fusion_emitters=false"
# `diffforce sweep`'s options (multi-output fusion) are left out: compiling this 64-lane batch with
# them exhausted the machine's 24 GiB and was killed (measured once, 2026-12-16).
# jaxlib's YNNPACK library fusions as XLA makes them by itself: diffforce's other options only
YNN_ON = {"DIFFFORCE_XLA_FLAGS": "0", "XLA_FLAGS": "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"}
CONFIGS = {"df.rollout, vmap (XLA options of diffforce)": ("public", ""),
           f"df.rollout, vmap on each of 2 CPU devices ({LANES} lanes each, shard_map as in diffforce sweep)":
               ("public-2", ""),
           "df.rollout, vmap, YNNPACK library fusions on (jaxlib's default)": ("public", YNN_ON),
           "df.rollout, vmap, fusion emitters off": ("public", FUSION_EMITTERS_OFF),
           "MJX float64, fusion emitters off": ("mjx-float64", FUSION_EMITTERS_OFF),
           "MJX float32, fusion emitters off": ("mjx-float32", FUSION_EMITTERS_OFF),
           "MJX float64, fusion emitters on (XLA's default)": ("mjx-float64-short", "")}
GAINS = ["k_t1", "k_t2", "k_n", "zeta_t", "kf_p", "kf_i", "k_null"]


def gradients() -> dict:
    """Compile time and run time of the loss, its reverse-mode and its forward-mode gradient."""
    import diffforce as df
    from diffforce.analysis import losses
    df.configure()
    scn = df.scenario("panda_press_table", duration=0.6)
    reducer = losses.time_average([losses.tracking("force", 1.0), losses.tracking("position", 0.001)], scn.duration)
    x0 = jnp.asarray([float(df.get_param(scn, g)) for g in GAINS])
    loss = lambda x: df.rollout(df.with_params(scn, **dict(zip(GAINS, x))), reducer)
    out = {}
    for name, fn in (("loss", loss), ("value and reverse-mode gradient", jax.value_and_grad(loss)),
                     ("value and forward-mode gradient", lambda x: (loss(x), jax.jacfwd(loss)(x)))):
        t0 = time.perf_counter()
        compiled = jax.jit(fn).lower(x0).compile()
        compile_s = time.perf_counter() - t0
        run_s, _ = best(lambda: jax.block_until_ready(compiled(x0)))
        out[name] = {"compile_s": compile_s, "run_s": run_s}
    base = out["loss"]["run_s"]
    print_table(f"Panda impedance press, 0.6 s at 1 kHz, {len(GAINS)} gains, float64 (best of {REPEATS})",
                ["function", "compile", "run", "/ loss"],
                [[k, f"{v['compile_s']:.1f} s", f"{1e3 * v['run_s']:.1f} ms", f"{v['run_s'] / base:.1f}×"] for k, v in out.items()])
    _io.write_json(Path(__file__).parent / "results" / "spatial_gradients.json",
                   {"gains": GAINS, "steps": scn.steps, **out, "jax": jax.__version__})
    return out


def mujoco_model():
    import mujoco
    text = re.sub(r"<(visual|collision)>.*?</\1>", "", PATH.read_text(), flags=re.S)
    model = mujoco.MjModel.from_xml_string(text)
    model.opt.timestep, model.opt.integrator = DT, mujoco.mjtIntegrator.mjINT_RK4
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    model.dof_armature[:7] = 0.1
    model.dof_damping[:] = 0.0
    return model


def mujoco_batch() -> float:
    """Steps per second of `mujoco.rollout`, LANES open-loop torque sequences on 2 threads."""
    import mujoco
    from mujoco import rollout
    model = mujoco_model()
    datas = [mujoco.MjData(model) for _ in range(2)]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(model, spec))
    data = mujoco.MjData(model)
    data.qpos[:7] = START
    mujoco.mj_getState(model, data, state, spec)
    rng = np.random.default_rng(0)
    torques = rng.normal(0.0, 1.0, (LANES, STEPS, model.nv))
    control_spec = mujoco.mjtState.mjSTATE_QFRC_APPLIED
    run = lambda: rollout.rollout(model, datas, np.tile(state, (LANES, 1)), torques, control_spec=control_spec,
                                  persistent_pool=True)
    seconds, _ = best(run)
    return LANES * STEPS / seconds


def mjx_rollouts(dtype: str, steps: int, single_only: bool = False) -> dict:
    """MJX under the anchor's PD + gravity compensation in a lax.scan: one lane and LANES lanes."""
    from mujoco import mjx
    jax.config.update("jax_enable_x64", dtype == "float64")
    model = mujoco_model()
    m = mjx.put_model(model)
    n = model.nv
    gain = jnp.where(jnp.arange(n) < 7, KP, 1e3)
    target = jnp.concatenate([jnp.asarray(READY), jnp.zeros(n - 7)])

    def step(d, _):
        d = mjx.forward(m, d)
        d = d.replace(qfrc_applied=gain * (target - d.qpos) - KD * d.qvel + d.qfrc_bias)
        return mjx.step(m, d), None

    def run(kp):
        d = mjx.make_data(m)
        d = d.replace(qpos=d.qpos.at[:7].set(jnp.asarray(START)).at[0].add(0 * kp))
        return jax.lax.scan(step, d, length=steps)[0].qpos[:7]
    out = {"steps": steps}
    lanes = (("single", jax.jit(run), jnp.asarray(KP)), ("batched", jax.jit(jax.vmap(run)), jnp.full(LANES, KP)))
    for name, fn, arg in lanes[:1] if single_only else lanes:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        out[name + "_compile_s"] = time.perf_counter() - t0
        seconds, q = best(lambda: jax.block_until_ready(fn(arg)))
        out[name + "_steps_per_s"] = (LANES if name == "batched" else 1) * steps / seconds
        if name == "single":
            out["q_end"] = np.asarray(q).tolist()
    return out


def in_subprocess(part: str, flags: str | dict) -> dict:
    """One configuration in a process of its own: XLA flags added to diffforce's, or the environment
    given (a dict)."""
    import os
    import subprocess
    env = ({**os.environ, **flags} if isinstance(flags, dict)
           else {**os.environ, "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} {flags}".strip()})
    done = subprocess.run([sys.executable, __file__, part], env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def adam_rollout() -> dict | None:
    """The anchor's rollout on adam-robotics (bench_spatial_adam.py), in the interpreter that
    $DIFFFORCE_ADAM_PYTHON names (adam needs jax 0.6); None without one."""
    import os
    import subprocess
    python = os.environ.get("DIFFFORCE_ADAM_PYTHON")
    if not python:
        print("adam-robotics: not measured (set DIFFFORCE_ADAM_PYTHON to an interpreter with adam-robotics[jax])")
        return None
    settings = {"urdf": str(PATH), "g": -9.81, "ready": READY.tolist(), "start": START.tolist(), "kp": KP, "kd": KD,
                "dt": DT, "armature": 0.1, "steps": STEPS, "repeats": REPEATS}
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # its own jaxlib: XLA's defaults
    done = subprocess.run([python, str(Path(__file__).parent / "bench_spatial_adam.py"), json.dumps(settings)],
                          capture_output=True, text=True, check=True, env=env)
    return json.loads(done.stdout.strip().splitlines()[-1])


def part(name: str) -> dict:
    if name.startswith("public"):
        devices = int(name.split("-")[1]) if "-" in name else 1
        single, compile_one, batched, compile_many, q_end = public_api_rollouts(devices)
        return {"single_steps_per_s": STEPS / single, "single_compile_s": compile_one,
                "batched_steps_per_s": devices * LANES * STEPS / batched, "batched_compile_s": compile_many,
                "per_step_s": single / STEPS, "q_end": q_end.tolist()}
    short = name.endswith("-short")
    return mjx_rollouts(name.split("-")[1], 10 if short else STEPS, single_only=short)


def main():
    ours, compile_s, q_ours = diffforce_rollout()
    batches = {label: in_subprocess(*config) for label, config in CONFIGS.items()}
    public = batches["df.rollout, vmap (XLA options of diffforce)"]
    api_s, api_compile, q_api = public["per_step_s"] * STEPS, public["single_compile_s"], np.asarray(public["q_end"])
    pin_s, q_pin = pinocchio_rollout()
    mj_s, q_mj = mujoco_rollout()
    adam = adam_rollout()
    agree = float(np.max(np.abs(q_ours - q_pin)))
    rows = {"hand-written fused JAX anchor (lax.scan of integrators.rk4)": (ours, compile_s),
            "df.rollout of a Scenario (public API, contact and sample evaluated)": (api_s, api_compile),
            "MuJoCo C RK4, controller in a Python loop": (mj_s, 0.0),
            "Pinocchio ABA, RK4 in NumPy": (pin_s, 0.0)}
    if adam is not None:
        rows[f"adam-robotics (JAX {adam['jax']}), lax.scan of RK4"] = (adam["per_step_s"] * STEPS, adam["compile_s"])
        adam["vs_anchor_rad"] = float(np.max(np.abs(np.asarray(adam["q_end"]) - q_ours)))
        print(f"adam-robotics end state vs the anchor: {adam['vs_anchor_rad']:.1e} rad")
    table = [[name, f"{1e6 * s / STEPS:.1f} µs", f"{c:.1f} s", f"{s / ours:.2f}×"] for name, (s, c) in rows.items()]
    print_table(f"Panda rollout, {STEPS} RK4 steps of 1 ms, joint PD + gravity compensation (best of {REPEATS})",
                ["rollout", "per step", "compile", "time / diffforce"], table)
    print(f"final joint positions: diffforce vs Pinocchio {agree:.1e} rad; public API vs anchor "
          f"{float(np.max(np.abs(q_api - q_ours))):.1e} rad; vs MuJoCo (torque held per step) "
          f"{float(np.max(np.abs(q_ours - q_mj))):.1e} rad")
    mj_batch = mujoco_batch()
    print_table(f"Steps per second, one lane and {LANES} lanes (vmap; mujoco.rollout: {LANES} open-loop torque "
                "sequences on 2 threads)", ["configuration", "one lane", f"{LANES} lanes", "compile (batched)"],
                [[label, f"{b['single_steps_per_s']:.3g}", f"{b.get('batched_steps_per_s', float('nan')):.3g}",
                  f"{b.get('batched_compile_s', float('nan')):.1f} s"]
                 for label, b in batches.items()] + [["mujoco.rollout (C, open loop)", "", f"{mj_batch:.3g}", ""]])
    mjx_gap = float(np.max(np.abs(np.asarray(batches["MJX float64, fusion emitters off"]["q_end"]) - q_mj)))
    print(f"MJX float64 end state vs MuJoCo C: {mjx_gap:.1e} rad")
    assert agree < 1e-8 and float(np.max(np.abs(q_api - q_ours))) < 1e-10
    out = Path(__file__).parent / "results" / "spatial.json"
    _io.write_json(out, {"steps": STEPS, "dt": DT, "per_step_s": {k: v[0] / STEPS for k, v in rows.items()},
                               "compile_s": compile_s, "final_difference_pinocchio_rad": agree,
                               "lanes": LANES, "batched": batches, "mujoco_rollout_steps_per_s": mj_batch,
                               "mjx_vs_mujoco_rad": mjx_gap, "adam": adam,
                               "jax": jax.__version__})


if __name__ == "__main__":
    if sys.argv[1:] == ["gradients"]:
        gradients()
    elif sys.argv[1:]:
        print(json.dumps(part(sys.argv[1])))
    else:
        main()
