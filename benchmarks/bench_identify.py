"""A Panda identification from 10⁴ samples (10 s at 1 kHz), `diffforce identify CONFIG.toml` in a
fresh process: wall time with imports and every compile (target ≤ 30 s on 2 cores). The config is
the short form's defaults but for the differentiator's window, 0.1 s: these logs' velocity noise
times the Panda's inertia is the error a 0.04 s window leaves (docs/identify.md).

The logs: example-robot-data's Panda (the hand and fingers lumped into link 7) with its masses
scaled by 0.8-1.2, centres of mass shifted by up to 2 cm, viscous, Coulomb friction and offsets
added, along a Fourier trajectory per joint; torques from the project's RNEA of that arm (the
synthetic MuJoCo checks are tests/unit/identification/test_identify.py's), with 0.05 N m noise, 0.01 N m quantisation
and time-stamp jitter. A second 5 s log is the validation data.

Run: python benchmarks/bench_identify.py   (writes benchmarks/results/identify.json)
"""
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from diffforce import _io

HERE = Path(__file__).resolve().parent
PANDA = "panda_description/urdf/panda.urdf"


def logs(folder: Path, samples: int = 10_000) -> dict:
    import jax

    import diffforce as df
    df.configure()
    from diffforce import _io
    from diffforce.physics import spatial, urdf
    prior = urdf.load(urdf.robot_description(PANDA), end_link="panda_hand")
    n = prior.dof
    rng = np.random.default_rng(0)
    truth = prior.replace(mass=prior.mass * rng.uniform(0.8, 1.2, n), com=prior.com + rng.uniform(-0.02, 0.02, (n, 3)),
                          damping=np.full(n, 0.2), friction=np.full(n, 0.3))
    offset = rng.uniform(-0.3, 0.3, n)
    w = 2 * np.pi * np.array([0.15, 0.3, 0.45, 0.7])
    a, b = rng.normal(size=(2, n, 4)) * 0.25 / np.arange(1, 5)
    mid = np.asarray(0.5 * (prior.lower + prior.upper))
    tau_of = jax.jit(jax.vmap(lambda x, v, c: spatial.inverse_dynamics(truth, x, v, c)))
    for name, count, seed in (("train.csv", samples, 1), ("valid.csv", samples // 2, 2)):
        t = np.arange(count) * 1e-3 + seed * 100.0
        arg = t[:, None, None] * w
        q = mid + np.sum(a * np.sin(arg) + b * np.cos(arg), -1)
        dq = np.sum(w * (a * np.cos(arg) - b * np.sin(arg)), -1)
        ddq = np.sum(-w ** 2 * (a * np.sin(arg) + b * np.cos(arg)), -1)
        tau = np.asarray(tau_of(q, dq, ddq)) + offset + rng.normal(0, 0.05, q.shape)
        cols = {"t": t + rng.uniform(-1e-4, 1e-4, count)}
        cols.update({f"q{i + 1}": q[:, i] + rng.normal(0, 1e-5, count) for i in range(n)})
        cols.update({f"dq{i + 1}": dq[:, i] + rng.normal(0, 2e-3, count) for i in range(n)})
        cols.update({f"tau{i + 1}": np.round(tau[:, i] / 0.01) * 0.01 for i in range(n)})
        _io.write_csv(folder / name, cols)
    return dict(noise_tau=float(np.sqrt(0.05 ** 2 + 0.01 ** 2 / 12)))


def config(folder: Path) -> None:
    (folder / "panda.toml").write_text(f'robot = "{PANDA}"\nend_link = "panda_hand"\nlogs = ["train.csv"]\n'
                                       'validate = ["valid.csv"]\narmature = 0.0\nwindow = 0.1\n')


def main():
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        info = logs(folder)
        config(folder)
        command = [sys.executable, "-m", "diffforce.cli", "identify", str(folder / "panda.toml"), "--out", str(folder / "out")]
        env = {**os.environ, "DIFFFORCE_COMPILATION_CACHE": "0"}  # every compile counted
        start = time.perf_counter()
        done = subprocess.run(command, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if done.returncode:
            raise SystemExit(done.stderr)
        result = json.loads((folder / "out" / "result.json").read_text())
    out = dict(
        what="diffforce identify CONFIG.toml on a synthetic Panda log, fresh process, compiles included",
        samples=result["samples"], parameters=len(result["values"]), wall_s=round(wall, 2), target_s=30.0,
        iterations=result["iterations"], noise_tau=info["noise_tau"],
        rms_tau=dict(prior=result["prior"]["validation"]["rms_tau"], identified=result["identified"]["validation"]["rms_tau"]),
        consistent=result["consistent"], cores=os.cpu_count(), machine=platform.processor() or platform.machine())
    (HERE / "results").mkdir(exist_ok=True)
    _io.write_json(HERE / "results" / "identify.json", out)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
