"""Compile time of a command's first and second run in fresh processes (persistent compilation cache).

Each command runs twice with an empty cache folder of its own; `tune` and `sweep` report their
compile time themselves (result.json, sweep.json); for every command the wall time of the whole
process is measured too (interpreter start and imports included).

Run: python benchmarks/bench_compile.py   (writes benchmarks/results/compile.json)
"""
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from diffforce import _io  # strict JSON: non-finite numbers as null

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = {
    "simulate": ["simulate", "hybrid_slanted", "--out", "{out}/traj.csv"],
    "tune": ["tune", str(ROOT / "tuning" / "hybrid_slanted_robust.toml"), "--out", "{out}/tune"],
    "sweep": ["sweep", str(ROOT / "sweeps" / "stiffness_slanted_gains.toml"), "--out", "{out}/sweep"],
}


def run(args, cache, out):
    env = {**os.environ, "DIFFFORCE_CACHE_DIR": cache, "DIFFFORCE_COMPILATION_CACHE": "1"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "diffforce.cli", *[a.format(out=out) for a in args]], env=env, check=True,
                   capture_output=True)
    wall = time.perf_counter() - t0
    compile_s = None
    for name in ("tune/result.json", "sweep/sweep.json"):
        if (Path(out) / name).exists():
            compile_s = json.loads((Path(out) / name).read_text())["compile_s"]
    return {"wall_s": wall, "compile_s": compile_s}


def main():
    results = {}
    for name, args in COMMANDS.items():
        with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as a, tempfile.TemporaryDirectory() as b:
            results[name] = {"first": run(args, cache, a), "second": run(args, cache, b)}
    print("| command | first run: compile / whole process | second run: compile / whole process |")
    print("|---|---|---|")
    fmt = lambda r: (f"{r['compile_s']:.2f} s / " if r["compile_s"] is not None else "") + f"{r['wall_s']:.2f} s"
    for name, r in results.items():
        print(f"| `diffforce {name}` | {fmt(r['first'])} | {fmt(r['second'])} |")
    out = ROOT / "benchmarks" / "results" / "compile.json"
    _io.write_json(out, results)


if __name__ == "__main__":
    main()
