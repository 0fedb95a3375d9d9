"""How fast `diffforce explore` answers a slider, measured in the browser (docs/spec.md §13).

For a planar scenario (stiffness_slanted, 10 s) and the Panda (panda_press_table, 3 s, a family of
8 plants), headless Chromium (Debian's, driven by Playwright) moves one gain's slider by a step with
the keyboard, waits until the page has drawn the answer and the poles that follow it, and moves it
again. The page times each move itself: from the slider's change event to the first frame after
the redraw (window.diffforce.latencies); the server says on the page how long each answer's
computation took in it. Beside it, in the same run: what the same computation costs without a browser (`Explorer.responses`, current plant + family, in this process), and what
a user did before: one `diffforce simulate` command per change (a new process; JAX's compilation
cache warm).

Run: python benchmarks/bench_explore.py [moves] [scenario]   (writes benchmarks/results/explore.json and the
     screenshots figures/explore_stiffness_slanted.png, figures/explore_panda_press_table.png)
"""
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from diffforce import _io

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]
FIGURES = Path(__file__).resolve().parents[1] / "figures"  # the README's screenshots, taken after the last move
CASES = (("stiffness_slanted", "kp", 100.0), ("panda_press_table", "k_n", 250.0))  # scenario, knob, target median [ms]


def serve(name, env=None):
    process = subprocess.Popen([sys.executable, "-m", "diffforce.cli", "explore", name, "--port", "0"], text=True,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    for line in process.stdout:
        found = re.search(r"at (http://127\.0\.0\.1:\d+/)", line)
        if found:
            return process, found.group(1)
    raise RuntimeError(f"diffforce explore {name} did not start")


def browser_latencies(browser, name, url, knob, moves):
    page = browser.new_page(viewport={"width": 1500, "height": 1150})
    page.goto(url)
    page.wait_for_function("window.diffforce && window.diffforce.shown >= 1 && window.diffforce.poles >= 1", timeout=600_000)
    page.locator(f".df-slider-{knob} .noUi-handle").first.focus()
    server_ms = []
    for i in range(moves):
        shown, poles = page.evaluate("[window.diffforce.shown, window.diffforce.poles]")
        page.keyboard.press("ArrowRight" if i % 4 < 2 else "ArrowLeft")
        # polled every 50 ms, not every frame: the harness's own work would slow the server beside it
        page.wait_for_function(f"window.diffforce.shown > {shown} && window.diffforce.poles > {poles}", polling=50,
                               timeout=60_000)
        server_ms.append(float(page.locator("[data-computed-ms]").first.get_attribute("data-computed-ms")))
    latencies = page.evaluate("window.diffforce.latencies")
    page.screenshot(path=str(FIGURES / f"explore_{name}.png"), full_page=True)
    status = page.locator(".df-status").first.evaluate("e => (e.shadowRoot || e).textContent")
    page.close()
    compiled = re.search(r"responses ([\d.]+) s, poles ([\d.]+) s", status)
    return np.array(latencies), np.array(server_ms), {"responses_s": float(compiled.group(1)), "poles_s": float(compiled.group(2))}


def compute_only(name, knob, repeats=10):
    """Explorer.responses in a process of its own, as the server runs it (one CPU device per core)."""
    code = f"""
import time, json, numpy as np
import diffforce as df
from diffforce import _io  # noqa: E402  (strict JSON: non-finite numbers as null)
df.runtime.configure(cpu_devices="cores")
from diffforce.simulation.library import scenario
from diffforce.studies.explore import Explorer
ex = Explorer(scenario({name!r}))
v = ex.initial(); ex.responses(v)
ts = []
for i in range({repeats}):
    v2 = dict(v); v2[{knob!r}] *= 1 + 0.01 * (i + 1)
    t = time.perf_counter(); ex.responses(v2); ts.append(time.perf_counter() - t)
print(json.dumps(ts))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return 1e3 * np.array(json.loads(out.strip().splitlines()[-1]))


def command_per_change(name, knob, value, repeats=3):
    """The old loop: a `diffforce simulate` process per change (compilation cache warm after the first)."""
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats + 1):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "diffforce.cli", "simulate", name, "--gains", f"{knob}={value * (1 + 0.01 * i):g}",
                            "--out", f"{tmp}/t.csv"], check=True, capture_output=True)
            times.append(time.perf_counter() - t)
    return 1e3 * np.array(times[1:])


def main(moves=30, only=None):
    from playwright.sync_api import sync_playwright
    chromium = shutil.which("chromium")
    if chromium is None:
        sys.exit("bench_explore: needs Debian's chromium (apt-get install chromium)")
    results = {"moves": moves, "machine": "this machine's CPU (2 cores), headless Chromium, software rendering", "cases": {}}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=FLAGS)
        for name, knob, target in [c for c in CASES if only is None or c[0] == only]:
            process, url = serve(name)
            try:
                lat, server, compiled = browser_latencies(browser, name, url, knob, moves)
            finally:
                process.terminate()
                process.wait(10)
            compute = compute_only(name, knob)
            start = {"stiffness_slanted": 10.0, "panda_press_table": 400.0}[name]
            command = command_per_change(name, knob, start)
            results["cases"][name] = {
                "knob": knob, "target_median_ms": target,
                "browser_median_ms": float(np.median(lat)), "browser_p95_ms": float(np.percentile(lat, 95)),
                "browser_latencies_ms": lat.round(1).tolist(),
                "server_compute_median_ms": float(np.median(server)),
                "compute_median_ms": float(np.median(compute)),
                "command_per_change_median_ms": float(np.median(command)),
                "compile_at_start_s": compiled,
            }
            r = results["cases"][name]
            print(f"{name}: slider to redrawn plot median {r['browser_median_ms']:.0f} ms, p95 {r['browser_p95_ms']:.0f} ms "
                  f"(target {target:.0f} ms; {r['server_compute_median_ms']:.0f} ms of it the computation in the server, "
                  f"{r['compute_median_ms']:.0f} ms alone); a `diffforce simulate` "
                  f"per change {r['command_per_change_median_ms']:.0f} ms ({r['command_per_change_median_ms'] / r['browser_median_ms']:.0f}x); "
                  f"compiled at start: responses {compiled['responses_s']:.1f} s, poles {compiled['poles_s']:.1f} s")
        browser.close()
    out = Path(__file__).parent / "results" / "explore.json"
    if only is not None and out.exists():  # one case measured again: the others' results stay
        results["cases"] = {**json.loads(out.read_text())["cases"], **results["cases"]}
    _io.write_json(out, results)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 30, sys.argv[2] if len(sys.argv) > 2 else None)
