"""The anchor's Panda rollout (bench_spatial.py) on adam-robotics' JAX dynamics, the library a user
would pick for rigid-body dynamics in JAX. adam 0.5 needs jax 0.6 (its `[jax]` extra pins it; on
jax 0.10 its array-API layer fails), so it runs in an interpreter of its own:

    python -m venv ADAM && ADAM/bin/pip install "adam-robotics[jax]"
    DIFFFORCE_ADAM_PYTHON=ADAM/bin/python python benchmarks/bench_spatial.py

bench_spatial.py calls this script with that interpreter and the rollout's settings as JSON; it
prints one line of JSON: per-step time, compile time, the final joint positions.

The same loop as the anchor: joint PD plus gravity compensation, forward dynamics M⁻¹(τ - h) with
the armature on M's diagonal, RK4 over a `lax.scan`, float64. adam models a floating base: with the
base fixed at the identity and at rest, the joint rows of its M and h are the fixed-base arm's.
"""
import json
import re
import sys
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
from adam.jax import KinDynComputations  # noqa: E402


def main(settings: dict) -> dict:
    joints = [f"panda_joint{i}" for i in range(1, 8)]
    # the fingers are held in every other row: fixed joints here (adam 0.5 cannot build a prismatic
    # joint's motion subspace: a shape error in its array-API layer)
    with open(settings["urdf"]) as f:
        text = re.sub(r'(<joint name="panda_finger_joint\d" type=")prismatic"', r'\1fixed"', f.read())
    with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as f:
        f.write(text)
    kd = KinDynComputations(f.name, joints, gravity=jnp.array([0.0, 0.0, settings["g"], 0.0, 0.0, 0.0]))
    H, v_base = jnp.eye(4), jnp.zeros(6)
    target, kp, kd_gain, dt = jnp.asarray(settings["ready"]), settings["kp"], settings["kd"], settings["dt"]
    armature = settings["armature"] * jnp.eye(7)

    def field(q, dq):
        tau = kp * (target - q) - kd_gain * dq + kd.gravity_term(H, q)[6:]
        M = kd.mass_matrix(H, q)[6:, 6:] + armature
        h = kd.bias_force(H, q, v_base, dq)[6:]
        return dq, jnp.linalg.solve(M, tau - h)

    def step(x, _):
        q, dq = x
        k1 = field(q, dq)
        k2 = field(q + dt / 2 * k1[0], dq + dt / 2 * k1[1])
        k3 = field(q + dt / 2 * k2[0], dq + dt / 2 * k2[1])
        k4 = field(q + dt * k3[0], dq + dt * k3[1])
        return (q + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                dq + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])), None

    steps = settings["steps"]
    run = jax.jit(lambda q0: jax.lax.scan(step, (q0, jnp.zeros(7)), length=steps)[0][0])
    q0 = jnp.asarray(settings["start"])
    t0 = time.perf_counter()
    compiled = run.lower(q0).compile()
    compile_s = time.perf_counter() - t0
    compiled(q0).block_until_ready()
    times = []
    for _ in range(settings["repeats"]):
        t0 = time.perf_counter()
        q = compiled(q0).block_until_ready()
        times.append(time.perf_counter() - t0)
    return {"per_step_s": min(times) / steps, "compile_s": compile_s, "q_end": [float(v) for v in q], "jax": jax.__version__}


if __name__ == "__main__":
    print(json.dumps(main(json.loads(sys.argv[1]))))
