"""The docs' numbers and references, generated: nothing measured is typed by hand.

A page marks each generated region with

    <!-- generated: NAME -->
    ...
    <!-- end generated -->

and `python docs/generate.py` rewrites every region of every page from its source:

- `cli`: the command-line reference, from the parser itself (every option's help);
- `summary`: the seed's reference table, figures/summary.md (`diffforce reproduce` writes it);
- `tuning-results`: the shipped tuning configs' results, figures/tuning_*_result.json (written by
  `python docs/generate.py tunings`, which runs `diffforce tune` on each and keeps its files);
- the benchmark tables (`rollout`, `arms`, `sweep`, `spatial`, `spatial-batched`,
  `spatial-gradients`, `tuning-methods`, `explore`, `compile`, `identify`): from
  benchmarks/results/*.json, which each `python benchmarks/bench_*.py` writes.

`python docs/generate.py --check` fails where a page differs from what its sources give (the
test suite runs it), so a page can never drift from the results it shows.
"""
import argparse
import json
import math
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
FIGURES = ROOT / "figures"
REGION = re.compile(r"(<!-- generated: ([\w-]+) -->\n)(.*?)(<!-- end generated -->)", re.S)
# the shipped tuning configs whose results the docs show, each with the files `tune` writes
TUNINGS = ("hybrid_slanted_robust", "hybrid_slanted_robust_margin", "stiffness_impact", "revolute_hybrid_wall_robust",
           "panda_press_robust", "panda_press_franka_sensed")


def _load(name: str) -> dict | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.exists() else None


def table(header, rows) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _num(x, fmt=".3g", none="-") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return none
    return format(x, fmt)


def _source(script: str, result: str) -> str:
    return f"\n(`python benchmarks/{script}`, `benchmarks/results/{result}.json`.)\n"


# ---------------------------------------------------------------------------------------------
# generators: each returns the region's markdown

def cli() -> str:
    sys.path.insert(0, str(ROOT / "src"))
    from diffforce.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    helps = {a.dest: a.help for a in sub._choices_actions}
    out = [f"    {parser.format_usage().removeprefix('usage: ').strip()}\n\n`--debug` (before the command): print the "
           "traceback of an internal error (or set DIFFFORCE_DEBUG=1).\n"]
    for name, p in sub.choices.items():
        p.formatter_class = lambda prog: argparse.HelpFormatter(prog, width=200)
        usage = p.format_usage().removeprefix("usage: ").strip()
        out.append(f"### `diffforce {name}`\n\n{helps[name]}.\n\n    {usage}\n")
        rows = []
        for a in p._actions:
            if a.help == argparse.SUPPRESS or a.dest == "help":
                continue
            flag = ", ".join(a.option_strings) or a.metavar or a.dest
            choices = f" (one of: {', '.join(map(str, a.choices))})" if a.choices and a.dest != "name" else ""
            required = " Required." if a.required and a.option_strings else ""
            rows.append([f"`{flag}`", ((a.help or "") % {"prog": p.prog} if a.help else "") + choices + required])
        out.append(table(["argument", "meaning"], rows) if rows else "No arguments.\n")
    return "\n".join(out)


def summary() -> str:
    return (FIGURES / "summary.md").read_text().strip() + "\n\n(`diffforce reproduce` writes `figures/summary.md`.)\n"


def tuning_results() -> str:
    rows = []
    for name in TUNINGS:
        path = FIGURES / f"tuning_{name}_result.json"
        if not path.exists():
            rows.append([f"`tuning/{name}.toml`", "not run"] + ["-"] * 6)
            continue
        r = json.loads(path.read_text())
        stab = r.get("stability") or {}
        ranges = stab.get("ranges", {})
        stable = "; ".join(f"{p}: {_range(v)}" for p, v in ranges.items()) or "-"
        ratios = [x for x in (r.get("transients") or {}).get("impact_ratio", []) if x is not None]
        rows.append([f"`tuning/{name}.toml`", r["scenario"], f"{r['initial']['loss']:.5g} → {r['final']['loss']:.5g}",
                     f"{r['evaluations']} ({r['rollouts']} rollouts)", r["stopped"].split(":")[0],
                     f"{r['compile_s']:.1f} s / {r['wall_s']:.1f} s", stable,
                     f"{max(ratios):.3g}" if ratios else "-"])
    return (table(["config", "scenario", "J: start → tuned", "evaluations", "stopped", "compile / evaluations",
                   "stable range (every plant)", "impact / set-point (worst plant)"], rows)
            + "\n(`python docs/generate.py tunings` runs `diffforce tune` on each config and keeps its files in `figures/`.)\n")


def _range(r: dict) -> str:
    if r.get("status", "stable") != "stable":
        return r["status"]
    unit, (s0, s1) = r.get("unit", ""), r["searched"]
    low = f"below {s0:.3g}" if r.get("stable_from") is None else f"{r['stable_from']:.6g}"
    high = f"beyond {s1:.3g}" if r.get("stable_to") is None else f"{r['stable_to']:.6g}"
    return f"{low} to {high} {unit}".strip()


def rollout() -> str:
    d = _load("rollout")
    res = d["results"]
    anchor = res["hand-written scalar-carry JAX (anchor)"]["median_s"]
    scipy = next(v for k, v in res.items() if k.startswith("SciPy"))["median_s"]
    rows = [[k, f"{v['median_s'] * 1e3:.3f} ms", f"{v['compile_s']:.2f} s", f"{v['median_s'] / anchor:.2f}×",
             f"{scipy / v['median_s']:.1f}×"] for k, v in res.items()]
    return table(["rollout (stiffness_slanted, 10⁴ RK4 steps)", "median", "compile", "/ anchor", "SciPy / this"], rows) \
        + _source("bench_rollout.py", "rollout")


def arms() -> str:
    d = _load("rollout")
    rows = [[k, f"{v['cartesian_s'] * 1e3:.2f} ms", f"{v['revolute_s'] * 1e3:.2f} ms", f"{v['ratio']:.2f}×",
             f"{v['cartesian_grad_s'] * 1e3:.1f} ms", f"{v['revolute_grad_s'] * 1e3:.1f} ms", f"{v['grad_ratio']:.1f}×"]
            for k, v in d["arms"].items()]
    return table(["task", "Cartesian", "revolute", "revolute / Cartesian", "reverse gradient, Cartesian", "revolute",
                  "revolute / Cartesian"], rows) + _source("bench_rollout.py", "rollout")


def sweep() -> str:
    d = _load("sweep")
    numpy = next(v for k, v in d["throughput"].items() if k.startswith("NumPy"))["rows_per_s"]
    rows = [[k, f"{v['rollout_steps_per_s']:.3g}", v["passes"], f"{v['rows_per_s']:.0f}",
             _num(v.get("compile_s"), ".1f") + (" s" if v.get("compile_s") is not None else ""),
             f"{v['rows_per_s'] / numpy:.1f}×"] for k, v in d["throughput"].items()]
    out = table(["sweep (4096 rows, 10⁴ steps each)", "rows × steps / s", "rollouts per row", "rows/s", "compile",
                 "rows/s vs NumPy"], rows)
    out += "\n" + table(["rows", "steps a row", "compute alone", "end to end (writing, a figure)", "ratio"],
                        [[f"{e['rows']:,}", e["steps"], f"{e['compute_s']:.1f} s", f"{e['end_to_end_s']:.1f} s",
                          f"{e['ratio']:.2f}×"] for e in d["end_to_end"]])
    out += "\n" + table(["sweep rows", "chunk", "steps", "peak RSS", "wall", "rows × steps / s"],
                        [[f"{m['rows']:,}", m["chunk"], m["steps"], f"{m['peak_rss_mib']:.0f} MiB", f"{m['wall_s']:.0f} s",
                          f"{m['rollout_steps_per_s']:.3g}"] for m in d["memory"]])
    return out + _source("bench_sweep.py", "sweep")


def spatial() -> str:
    d = _load("spatial")
    per = d["per_step_s"]
    anchor = next(v for k, v in per.items() if "anchor" in k)
    rows = [[k, f"{v * 1e6:.1f} µs", f"{v / anchor:.2f}×"] for k, v in per.items()]
    return table([f"Panda, joint PD + gravity compensation, 1 ms RK4 ({d['steps']} steps)", "per step", "/ anchor"], rows) \
        + _source("bench_spatial.py", "spatial")


def spatial_batched() -> str:
    d = _load("spatial")
    rows = [[k, _num(v.get("single_steps_per_s")), _num(v.get("batched_steps_per_s")),
             _num(v.get("batched_compile_s"), ".1f")] for k, v in d["batched"].items()]
    rows.append(["`mujoco.rollout` (C, open loop, 2 threads)", "-", _num(d.get("mujoco_rollout_steps_per_s")), "-"])
    return table([f"configuration ({d['lanes']} lanes)", "steps/s, one lane", "steps/s, batched", "compile, batched [s]"], rows) \
        + _source("bench_spatial.py", "spatial")


def spatial_gradients() -> str:
    d = _load("spatial_gradients")
    loss = d["loss"]["run_s"]
    rows = [[k, f"{v['compile_s']:.1f} s", f"{v['run_s'] * 1e3:.1f} ms", f"{v['run_s'] / loss:.1f}×"]
            for k, v in d.items() if isinstance(v, dict)]
    return table([f"Panda press loss, {d['steps']} steps, {len(d['gains'])} gains", "compile", "run", "/ loss"], rows) \
        + _source("bench_spatial.py gradients", "spatial_gradients")


def _tuning_task(name: str, r: dict) -> str:
    rows = []
    for label, m in r["methods"].items():
        stable = {True: "yes", False: "no", None: "-"}[m.get("stable_on_every_plant")]
        hit = f" (target J at evaluation {m['evaluations_to_target']})" if m.get("evaluations_to_target") else ""
        rows.append([label + hit, _num(m["best_within_budget"], ".5g"), _num(m["best"], ".5g"), f"{m['loss_equivalents']:.0f}",
                     stable, f"{m['wall_s']:.1f} s"])
    verdict = "meets" if r["tune_meets_cma_median"] else "misses"
    head = (f"**{name}**: {r['parameters']} parameters, {r['plants']} plant(s) of {r['steps']} steps; a value and "
            f"{r['mode']}-mode gradient costs {r['value_and_grad_x']:.1f} loss calls. Within {r['budget']:g} "
            f"loss-equivalents the median of CMA-ES's seeds reaches J = {r['cma_median_within_budget']:.5g}: "
            f"`diffforce tune` {verdict} it.\n")
    return head + "\n" + table(["method", f"best J within {r['budget']:g} loss-equivalents", "best J in all",
                                "loss-equivalents spent", "stable on every training plant", "wall"], rows)


def tuning_methods() -> str:
    d = _load("tuning")
    return "\n".join(_tuning_task(name, task) for name, task in d["tasks"].items()) + _source("bench_tuning.py", "tuning")


def explore() -> str:
    d = _load("explore")
    rows = [[k, f"{c['browser_median_ms']:.0f} ms", f"{c['browser_p95_ms']:.0f} ms", f"{c['server_compute_median_ms']:.0f} ms",
             f"{c['target_median_ms']:.0f} ms", f"{c['command_per_change_median_ms']:.0f} ms",
             ", ".join(f"{p} {s:.1f} s" for p, s in c["compile_at_start_s"].items())] for k, c in d["cases"].items()]
    return table(["scenario", "median (slider to frame)", "95th percentile", "computing, in the server", "target (median)",
                  "a `diffforce simulate` per change instead", "compile at start"], rows) + _source("bench_explore.py", "explore")


def compile_times() -> str:
    d = _load("compile")

    def cell(r):
        parts = [f"{r['programs']} programs" if r.get("programs") is not None else None,
                 f"compile {_num(r['compile_s'], '.1f')} s" if r.get("compile_s") is not None else None,
                 f"run {_num(r['evaluations_s'], '.1f')} s" if r.get("evaluations_s") is not None else None,
                 f"report {_num(r['report_s'], '.1f')} s" + (f" ({_num(r['report_compile_s'], '.1f')} s of it making programs)"
                                                             if r.get("report_compile_s") is not None else "")
                 if r.get("report_s") is not None else None,
                 f"the page's responses compiled in {_num(r['responses_s'], '.1f')} s" if r.get("responses_s") is not None else None,
                 f"its poles in {_num(r['poles_s'], '.1f')} s" if r.get("poles_s") is not None else None,
                 f"whole {r['wall_s']:.1f} s"]
        return ", ".join(p for p in parts if p)
    rows = [[f"`diffforce {k}`", cell(v["first"]), cell(v["second"]),
             cell(v["another_value"]) + f" (`{v['another_value']['changed']}`)" if "another_value" in v else "-",
             v.get("measured", "-")] for k, v in d.items()]
    return table(["command", "empty cache", "warm cache (the same command again)", "warm cache, another value", "measured"],
                 rows) \
        + _source("bench_compile.py", "compile")


def identify() -> str:
    d = _load("identify")
    if d is None:
        return "(not measured yet: `python benchmarks/bench_identify.py`)\n"
    rows = [[f"joint {i + 1}", f"{p:.3g}", f"{q:.3g}"] for i, (p, q) in enumerate(zip(d["rms_tau"]["prior"], d["rms_tau"]["identified"]))]
    return (f"{d['what']}: {d['samples']['training']} training samples, {d['parameters']} parameters, "
            f"{d['wall_s']:.1f} s wall (target {d['target_s']:g} s), noise {d['noise_tau']:.3g} N m.\n\n"
            + table(["validation RMS torque error [N m]", "prior (the URDF)", "identified"], rows) + _source("bench_identify.py", "identify"))


def scenario_format() -> str:
    """The scenario file format's reference (docs/scenarios.md), from its schema."""
    sys.path.insert(0, str(ROOT / "src"))
    from diffforce.simulation.scenario_file import format_reference
    return format_reference()


GENERATORS = {"cli": cli, "summary": summary, "tuning-results": tuning_results, "rollout": rollout, "arms": arms,
              "sweep": sweep, "spatial": spatial, "spatial-batched": spatial_batched, "spatial-gradients": spatial_gradients,
              "tuning-methods": tuning_methods, "explore": explore, "compile": compile_times,
              "identify": identify, "scenario-format": scenario_format}


def pages() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def render(text: str) -> str:
    def fill(m):
        if m[2] not in GENERATORS:
            raise SystemExit(f"unknown generated region {m[2]!r}; known: {', '.join(GENERATORS)}")
        return m[1] + GENERATORS[m[2]]() + m[4]
    return REGION.sub(fill, text)


def stale() -> list[str]:
    """The pages whose generated regions differ from what their sources give."""
    return [str(p.relative_to(ROOT)) for p in pages() if render(p.read_text()) != p.read_text()]


def run_tunings(names) -> None:
    """`diffforce tune` on each shipped config, its files kept in figures/ (keep)."""
    for name in names:
        with tempfile.TemporaryDirectory() as out:
            subprocess.run([sys.executable, "-m", "diffforce.cli", "tune", str(ROOT / "tuning" / f"{name}.toml"), "--out", out],
                           check=True)
            keep(Path(out), name)


def keep(out: Path, name: str) -> None:
    """A tune's folder into figures/: its figures, result.json, gains.yaml and any deployed
    controller's parameter file (the search's checkpoint and lock stay behind)."""
    for f in out.iterdir():
        if f.suffix == ".png":
            shutil.copy(f, FIGURES / f.name)
        elif f.suffix == ".yaml" and f.name != "gains.yaml":
            shutil.copy(f, FIGURES / f"tuning_{name}_{f.name}")
    shutil.copy(out / "result.json", FIGURES / f"tuning_{name}_result.json")
    shutil.copy(out / "gains.yaml", FIGURES / f"tuning_{name}_gains.yaml")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", nargs="*", help="`tunings [NAME ...]`: run the shipped tuning configs first")
    p.add_argument("--check", action="store_true", help="only say which pages are stale (exit 1 if any)")
    args = p.parse_args()
    if args.what[:1] == ["tunings"]:
        run_tunings(args.what[1:] or TUNINGS)
    if args.check:
        bad = stale()
        print("stale: " + ", ".join(bad) if bad else "every generated region is current")
        return 1 if bad else 0
    for page in pages():
        text = page.read_text()
        new = render(text)
        if new != text:
            page.write_text(new)
            print(f"wrote {page.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
