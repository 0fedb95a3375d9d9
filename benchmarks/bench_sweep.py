"""Sweep throughput (docs/spec.md §8): batches of 4096 stiffness_slanted rows (10⁴ RK4 steps, float64,
metrics reduced in the scan), on every CPU core and on one, beside a hand-vectorised NumPy RK4 of the
same batch; a 10⁶-row sweep end to end against its compute alone; the peak memory of sweeps.

The user's work is counted: rows × steps, whatever number of rollouts a row costs the project.
This process takes no gradients, so it configures XLA as `diffforce sweep` does.

Run: python benchmarks/bench_sweep.py [--skip-memory]   (writes benchmarks/results/sweep.json)
"""
import os

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={len(os.sched_getaffinity(0))}")
from diffforce import (
    _io,  # noqa: E402  (strict JSON: non-finite numbers as null)
    _xla,  # noqa: E402
)

_xla.configure(_xla.NO_GRADIENT_OPTIONS)

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402
from report import print_table  # noqa: E402

from diffforce.studies.sweeps import definition as sweep  # noqa: E402
from diffforce.studies.sweeps import evaluation
from diffforce.studies.sweeps import run as sweep_run

BATCH = 4096
CONFIG = {"scenario": "stiffness_slanted", "axes": {"kp": {"log": [2.0, 200.0, 64]}, "kv": {"log": [2.0, 100.0, 64]}}}


def jax_rate(cfg: dict, devices, repeats=3) -> dict:
    s = sweep.sweep_from_config(cfg)
    device_mesh = Mesh(np.array(devices), (evaluation.MESH_AXIS,))
    values = s.parameters(0, BATCH)
    sharding = NamedSharding(device_mesh, PartitionSpec(evaluation.MESH_AXIS))
    evaluate = evaluation.evaluator(s, device_mesh, BATCH // len(devices))
    x = jax.device_put(values, sharding)
    t0 = time.perf_counter()
    jax.block_until_ready(evaluate(x))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(evaluate(x))
        times.append(time.perf_counter() - t0)
    best = min(times)
    return {"rows_per_s": BATCH / best, "rollout_steps_per_s": BATCH * s.base.steps / best,
            "passes": s.passes, "compile_s": compile_s, "run_s": best, "devices": len(devices)}


def numpy_rk4(kp, kv, steps=10_000, dt=1e-3, k_e=1000.0, f_d=2.0, v_d=3.0):
    """What a NumPy user writes: RK4 over (B,) arrays of stiffness control on the 45° plane
    (Table 9.2.1, M = diag(m1, m1 + m2) = diag(1, 2), gravity compensated), with the force's
    ISE, peak and last exit from a 2 % band around a known target reduced on the fly."""
    s = c = np.sqrt(0.5)
    u_e = 3 / np.sqrt(2)
    u_d = u_e + f_d / kp
    inv_m1, inv_m2 = 1.0, 0.5

    def field(q1, q2, d1, d2):
        u, v = s * q1 - c * q2, c * q1 + s * q2
        du, dv = s * d1 - c * d2, c * d1 + s * d2
        f = k_e * np.maximum(u - u_e, 0.0)
        w_u = kp * (u_d - u) - kv * du - f  # task-space force of the controller minus the contact
        w_v = kp * (v_d - v) - kv * dv
        return d1, d2, (s * w_u + c * w_v) * inv_m1, (-c * w_u + s * w_v) * inv_m2

    q1 = np.full_like(kp, (u_e + 5.0) * s)
    q2 = np.full_like(kp, (5.0 - u_e) * s)
    d1, d2 = np.zeros_like(kp), np.zeros_like(kp)
    target = k_e * f_d / (kp + k_e)
    band = 0.02 * np.abs(target)
    ise, peak, last_exit = np.zeros_like(kp), np.zeros_like(kp), np.zeros_like(kp)
    h = dt
    for k in range(steps):
        f = k_e * np.maximum(s * q1 - c * q2 - u_e, 0.0)
        ise += dt * (f_d - f) ** 2
        np.maximum(peak, f, out=peak)
        last_exit = np.where(np.abs(f - target) > band, k * dt, last_exit)
        a = field(q1, q2, d1, d2)
        b = field(q1 + h / 2 * a[0], q2 + h / 2 * a[1], d1 + h / 2 * a[2], d2 + h / 2 * a[3])
        cc = field(q1 + h / 2 * b[0], q2 + h / 2 * b[1], d1 + h / 2 * b[2], d2 + h / 2 * b[3])
        d = field(q1 + h * cc[0], q2 + h * cc[1], d1 + h * cc[2], d2 + h * cc[3])
        q1 = q1 + h / 6 * (a[0] + 2 * b[0] + 2 * cc[0] + d[0])
        q2 = q2 + h / 6 * (a[1] + 2 * b[1] + 2 * cc[1] + d[1])
        d1 = d1 + h / 6 * (a[2] + 2 * b[2] + 2 * cc[2] + d[2])
        d2 = d2 + h / 6 * (a[3] + 2 * b[3] + 2 * cc[3] + d[3])
    return k_e * np.maximum(s * q1 - c * q2 - u_e, 0.0), ise, peak, last_exit


def numpy_rate(steps=2000) -> dict:
    values = sweep.sweep_from_config(CONFIG).parameters(0, BATCH)
    t0 = time.perf_counter()
    numpy_rk4(values[:, 0], values[:, 1], steps=steps)
    seconds = time.perf_counter() - t0
    return {"rows_per_s": BATCH / seconds * steps / 10_000, "rollout_steps_per_s": BATCH * steps / seconds,
            "passes": 1, "run_s": seconds, "steps_timed": steps}


def agreement() -> float:
    """Largest relative difference of f_n(10 s) between the NumPy model and the sweep (sanity)."""
    s = sweep.sweep_from_config(CONFIG | {"metrics": {"names": ["final"]}})
    values = s.parameters(0, BATCH)[::512]
    f_jax = np.asarray(jax.jit(jax.vmap(s.row_metrics))(values)["force_final"])
    f_np = numpy_rk4(values[:, 0], values[:, 1])[0]
    return float(np.max(np.abs(f_np - f_jax) / np.abs(f_jax)))


RANDOM = ('scenario = "stiffness_slanted"\nduration = {duration}\nchunk = {chunk}\n'
          '[axes]\nkp = {{ loguniform = [2.0, 200.0] }}\nkv = {{ loguniform = [2.0, 100.0] }}\n'
          'k_e = {{ loguniform = [300.0, 10000.0] }}\n[sample]\nn = {rows}\nseed = 0\n'
          '[[figure]]\nx = "kp"\ny = "kv"\nmetric = "force_settling_time"\n')


def end_to_end(rows: int = 1_000_000, duration: float = 0.5, chunk: int = 16384) -> dict:
    """A sweep with writing and its figure, against the same rows computed and thrown away."""
    import tomllib
    cfg = tomllib.loads(RANDOM.format(duration=duration, chunk=chunk, rows=rows))
    compute = evaluation.run_chunks(sweep.sweep_from_config(cfg), progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = sweep_run.run(cfg, tmp, progress=False).summary
        whole = time.perf_counter() - t0 - summary["compile_s"]
    return {"rows": rows, "steps": summary["steps"], "compute_s": compute["run_s"], "end_to_end_s": whole,
            "ratio": whole / compute["run_s"], "rows_per_s": rows / whole}


def peak_memory(rows: int, chunk: int, duration: float) -> dict:
    """Peak RSS of `diffforce sweep` over `rows` random rows, in a fresh process."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "mem.toml").write_text(RANDOM.format(duration=duration, chunk=chunk, rows=rows))
        script = ("import resource, sys; from diffforce.cli import main; rc = main(sys.argv[1:]); "
                  "print('PEAK_KIB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(rc)")
        t0 = time.perf_counter()
        run = subprocess.run([sys.executable, "-c", script, "sweep", f"{tmp}/mem.toml", "--out", f"{tmp}/out"],
                             capture_output=True, text=True, check=True, env={**os.environ, "XLA_FLAGS": ""})
        wall = time.perf_counter() - t0
        summary = json.loads((Path(tmp) / "out" / "sweep.json").read_text())
    peak_kib = int(run.stdout.split("PEAK_KIB")[1].split()[0])
    return {"rows": rows, "chunk": chunk, "steps": summary["steps"], "peak_rss_mib": peak_kib / 1024,
            "wall_s": wall, "rollout_steps_per_s": summary["rollout_steps_per_s"]}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--skip-memory", action="store_true")
    args = parser.parse_args()
    n = jax.device_count()
    results = {
        f"JAX sweep, {n} CPU devices (one per core)": jax_rate(CONFIG, jax.devices()),
        "JAX sweep, 1 CPU device": jax_rate(CONFIG, jax.devices()[:1]),
        f"JAX sweep, band around the reference (one pass), {n} devices":
            jax_rate(CONFIG | {"metrics": {"target": "reference"}}, jax.devices()),
        f"JAX sweep, float32, {n} devices": jax_rate(CONFIG | {"dtype": "float32"}, jax.devices()),
        "NumPy RK4 vectorised over the batch (one pass, lighter metrics)": numpy_rate(),
    }
    base = results["NumPy RK4 vectorised over the batch (one pass, lighter metrics)"]["rows_per_s"]
    print_table(f"batch of {BATCH} stiffness_slanted rows, 10⁴ RK4 steps, {len(os.sched_getaffinity(0))} cores, JAX {jax.__version__}",
                ["sweep", "rows × steps / s", "rollouts per row", "rows/s", "compile", "rows/s vs NumPy"],
                [[name, f"{r['rollout_steps_per_s']:.3g}", f"{r['passes']}", f"{r['rows_per_s']:.0f}",
                  f"{r.get('compile_s', 0):.1f} s", f"{r['rows_per_s'] / base:.1f}×"] for name, r in results.items()])
    err = agreement()
    print(f"\nNumPy and JAX agree on f_n(10 s) to {err:.1e} (relative).")
    s32 = sweep.sweep_from_config(CONFIG | {"dtype": "float32"})
    f32 = evaluation.float64_difference(s32, 256)["relative_difference"]
    print("float32 against float64 over 256 rows, median / max relative difference: "
          + ", ".join(f"{k} {v['median']:.1e} / {v['max']:.1e}" for k, v in f32.items() if k.startswith("force")))
    e2e = [end_to_end(duration=d) for d in (0.5, 2.0)]
    print()
    for e in e2e:
        print(f"10⁶-row sweep ({e['steps']} steps a row) end to end, with writing and a figure: {e['end_to_end_s']:.1f} s "
              f"against {e['compute_s']:.1f} s compute alone ({e['ratio']:.2f}×)")
    memory = []
    if not args.skip_memory:
        for rows, chunk in ((100_000, 4096), (1_000_000, 4096), (1_000_000, 16384)):
            memory.append(peak_memory(rows, chunk, duration=1.0))
        print("\n| sweep rows | chunk | steps | peak RSS | wall | rows × steps / s |\n|---|---|---|---|---|---|")
        for m in memory:
            print(f"| {m['rows']:,} | {m['chunk']} | {m['steps']} | {m['peak_rss_mib']:.0f} MiB | {m['wall_s']:.0f} s | "
                  f"{m['rollout_steps_per_s']:.3g} |")
    out = Path(__file__).parent / "results" / "sweep.json"
    out.parent.mkdir(exist_ok=True)
    _io.write_json(out, {"throughput": results, "numpy_agreement": err, "float32_vs_float64": f32,
                               "end_to_end": e2e, "memory": memory, "jax": jax.__version__,
                               "numpy": np.__version__, "python": platform.python_version(),
                               "cpus": len(os.sched_getaffinity(0)), "xla_flags": os.environ.get("XLA_FLAGS")})


if __name__ == "__main__":
    main()
