"""Time to the first answer: each command twice in fresh processes, the first with an empty
persistent compilation cache of its own, the second with the cache the first left.

For every command it measures the whole process's wall time (interpreter start, imports, the
report and the figures included) and counts the XLA programs it compiled: the entries it added to
the cache (every program is written there: the minimum compile time to cache is 0). `tune` and
`sweep` also record their own compile and run times (result.json, sweep.json: the margins
report's apart). `explore` is timed from its start until headless Chromium has drawn the page's
first answer and its poles. The planar commands and the robot commands share the table.

Run: python benchmarks/bench_compile.py [NAME ...]   (default: every command; writes
benchmarks/results/compile.json after each command, keeping the others' earlier results, so a
long run that is stopped loses nothing finished)
"""
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from diffforce import _io  # strict JSON: non-finite numbers as null

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "compile.json"
COMMANDS = {  # name -> arguments of `diffforce`; {out}: a fresh folder per run
    "simulate": ["simulate", "hybrid_slanted", "--out", "{out}/traj.csv"],
    "tune": ["tune", str(ROOT / "tuning" / "hybrid_slanted_robust.toml"), "--out", "{out}/tune"],
    "sweep": ["sweep", str(ROOT / "sweeps" / "stiffness_slanted_gains.toml"), "--out", "{out}/sweep"],
    "simulate panda_press_table": ["simulate", "panda_press_table", "--out", "{out}/traj.csv"],
    "tune panda_press_robust --steps 3": ["tune", str(ROOT / "tuning" / "panda_press_robust.toml"), "--steps", "3",
                                          "--out", "{out}/tune"],
    "sweep panda_press_impedance": ["sweep", str(ROOT / "sweeps" / "panda_press_impedance.toml"), "--out", "{out}/sweep"],
    "settling panda_press_table": ["settling", "panda_press_table", "--channel", "force", "--ke", "10000:40000:4",
                                   "--out", "{out}/settling"],
    "stability panda_wipe_impedance --delays 0,1,2,4": ["stability", "panda_wipe_impedance", "--delays", "0,1,2,4",
                                                       "--ke", "1000:10000000:13", "--out", "{out}/stability"],
    # until the page has drawn the first answer and its poles, in headless Chromium
    "explore panda_press_table": ["explore", "panda_press_table"],
}
RECORDS = ("tune/result.json", "sweep/sweep.json")  # where a command records its own compile and run times
# a third run, warm, of a config with another value of a traced parameter (not its structure): it
# should compile nothing. command -> (the config's text, its replacement)
VARIANTS = {"tune": ("k_e_model = 1000.0", "k_e_model = 1100.0"),
            "tune panda_press_robust --steps 3": ("payload_model = 0.5", "payload_model = 0.6")}


def programs(cache: Path) -> int:
    """The XLA programs in the compilation cache (not the folder of traced programs in it)."""
    return sum(1 for p in cache.iterdir() if p.is_file() and p.name.endswith("-cache"))


def _env(cache: Path) -> dict:
    return {**os.environ, "DIFFFORCE_CACHE_DIR": str(cache), "DIFFFORCE_COMPILATION_CACHE": "1",
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}


def run_explore(name: str, cache: Path) -> dict:
    """`diffforce explore NAME` from its start until headless Chromium has drawn the first answer and
    its poles (bench_explore.py's page hooks), with the page's own compile times."""
    import shutil

    import bench_explore
    from playwright.sync_api import sync_playwright
    before = programs(cache)
    t0 = time.perf_counter()
    process, url = bench_explore.serve(name, _env(cache))
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=shutil.which("chromium"), args=bench_explore.FLAGS)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("window.diffforce && window.diffforce.shown >= 1 && window.diffforce.poles >= 1",
                                   timeout=1_800_000)
            wall = time.perf_counter() - t0
            status = page.locator(".df-status").first.evaluate("e => (e.shadowRoot || e).textContent")
            browser.close()
    finally:
        process.terminate()
        process.wait(10)
    # the page's own compile times, as its last redraw says them (the poles' may follow only in the next)
    said = {k: re.search(rf"{k} ([\d.]+) s", status) for k in ("responses", "poles")}
    return {"wall_s": wall, "programs": programs(cache) - before,
            **{f"{k}_s": float(m.group(1)) if m else None for k, m in said.items()}}


def run(args, cache: Path, out: Path) -> dict:
    if args[0] == "explore":
        return run_explore(args[1], cache)
    env = _env(cache)
    before = programs(cache)
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "diffforce.cli", *[a.format(out=out) for a in args]], env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode:
        raise SystemExit(f"diffforce {' '.join(args)} failed:\n{done.stderr[-2000:]}")
    row = {"wall_s": wall, "programs": programs(cache) - before}
    for name in RECORDS:
        if (out / name).exists():
            record = json.loads((out / name).read_text())
            row |= {k: record[k] for k in ("compile_s", "wall_s", "report_s", "report_compile_s") if record.get(k) is not None and k != "wall_s"}
            row["evaluations_s"] = record.get("wall_s")
    return row


def main(names):
    unknown = [n for n in names if n not in COMMANDS]
    if unknown:
        raise SystemExit(f"unknown command(s) {unknown}; choose from {list(COMMANDS)}")
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for name in names or COMMANDS:
        with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as a, \
                tempfile.TemporaryDirectory() as b:
            first = run(COMMANDS[name], Path(cache), Path(a))
            second = run(COMMANDS[name], Path(cache), Path(b))
            results[name] = {"first": first, "second": second, "measured": time.strftime("%Y-%m-%d")}
            if name in VARIANTS:
                config = next(Path(x) for x in COMMANDS[name] if x.endswith(".toml"))
                old, new = VARIANTS[name]
                changed = Path(a) / config.name
                changed.write_text(config.read_text().replace(old, new))
                args = [str(changed) if x == str(config) else x for x in COMMANDS[name]]
                with tempfile.TemporaryDirectory() as c:
                    results[name]["another_value"] = run(args, Path(cache), Path(c)) | {"changed": f"{old} -> {new}"}
        results = {k: results[k] for k in [*COMMANDS, *results] if k in results}  # the table in COMMANDS' order
        _io.write_json(RESULTS, results)  # after each command: a stopped run keeps what it finished
        print(name, results[name], flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
