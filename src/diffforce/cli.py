"""The `diffforce` command line (SPEC §7)."""
import argparse
import os
import sys
from pathlib import Path

# One XLA CPU device per core, so that `sweep` shards its rows over all of them (a single CPU device
# leaves most of the second core idle). Only where the user has not chosen; the other commands run
# on one device as before, and on GPU or TPU hosts the accelerators are the devices.
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={len(os.sched_getaffinity(0))}".strip()

from . import _xla  # noqa: E402  (importing the package adds the loop options to XLA_FLAGS)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)  # the command line computes in float64 (SPEC §4)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from . import _io, metrics, plots  # noqa: E402
from .rollouts import simulate  # noqa: E402
from .controllers import StiffnessGains  # noqa: E402
from .scenarios import SCENARIOS, Scenario, scenario, steps_for, with_params  # noqa: E402

FIGURES = {  # scenario -> (file name, title)
    "stiffness_slanted": ("fig_9_2_7.png", "Stiffness control on the slanted plane (seed Fig. 9.2.7)"),
    "hybrid_slanted": ("fig_9_3_2.png", "Hybrid position/force control on the slanted plane (seed Fig. 9.3.2)"),
    "hybrid_wall": ("fig_hybrid_wall.png", "Hybrid position/force control on the wall q1 = 3 m (seed Sec. 9.3)"),
    "stiffness_ellipse": ("fig_stiffness_ellipse.png", "Stiffness control on the ellipse, target at 20° (seed Ex. 9.2-2)"),
    "hybrid_ellipse": ("fig_hybrid_ellipse.png", "Hybrid control on the ellipse (seed Ex. 9.2-2 + Table 9.3.1)"),
}
TRAJECTORY_COLUMNS = ("t", "q1", "q2", "dq1", "dq2", "u", "v", "f_n", "f_t", "tau1", "tau2", "v_d", "f_d", "u_d")


class UsageError(ValueError):
    """A command-line mistake: reported as one line, exit status 2."""


def parse_assignments(text: str | None, option: str) -> dict[str, float]:
    """'kp=25,kv=7' -> {'kp': 25.0, 'kv': 7.0}."""
    values = {}
    for item in filter(None, (text or "").split(",")):
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            number = float(value)
        except ValueError:
            raise UsageError(f"{option}: {item!r} is not NAME=NUMBER (e.g. {option} kp=25,kv=7)") from None
        if name.strip() in values:
            raise UsageError(f"{option}: {name.strip()!r} is given twice")
        values[name.strip()] = number
    return values


def writable_file(path: str, option: str = "--out") -> Path:
    """Check, before any work, that a result file can be written at path."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option}={path!r} is a directory: name the file to write")
    parent = p.parent if str(p.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise UsageError(f"{option}={path!r}: {str(parent)!r} is a file, not a folder")
    existing = next((a for a in [parent, *parent.parents] if a.exists()), Path("."))
    if not os.access(existing, os.W_OK):
        raise UsageError(f"{option}={path!r}: {str(existing)!r} is not writable")
    return p


def configured(name: str, gains=None, overrides=None, duration=None, dt=None, control="continuous", delay=0) -> Scenario:
    """A named scenario with the command line's changes applied."""
    scn = scenario(name, control=control, delay=delay)
    if dt is not None or duration is not None:
        dt = float(scn.dt) if dt is None else dt
        duration = scn.duration if duration is None else duration
        scn = scn.replace(dt=jnp.asarray(dt, float), steps=steps_for(duration, dt))
    gains = gains or {}
    for key in gains:
        if key not in type(scn.gains)._fields:
            raise UsageError(f"--gains: unknown gain {key!r} for {name}; allowed: {', '.join(type(scn.gains)._fields)}")
    return with_params(scn, **gains, **(overrides or {}))


MEMORY_SHARE = 0.5


def _physical_memory() -> int:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def trajectory_columns(traj) -> dict[str, np.ndarray]:
    return {k: np.asarray(traj[k]) for k in TRAJECTORY_COLUMNS if k in traj}


def cmd_scenarios(args) -> None:
    width = max(map(len, SCENARIOS))
    for name, (_, source) in SCENARIOS.items():
        print(f"{name:<{width}}  {source}")


def cmd_simulate(args) -> None:
    scn = configured(args.name, parse_assignments(args.gains, "--gains"), parse_assignments(args.set, "--set"),
                     args.duration, args.dt, args.control)
    writable_file(args.out)
    need = (scn.steps + 1) * len(TRAJECTORY_COLUMNS) * 8 * 4  # the stored samples, with XLA's and the CSV's copies
    if need > MEMORY_SHARE * _physical_memory():
        raise UsageError(f"--duration {scn.duration:g} s at dt {float(scn.dt):g} s is {float(scn.steps):.3g} samples, about "
                         f"{need / 2**30:.3g} GiB to store, beyond {MEMORY_SHARE:.0%} of this machine's memory: "
                         "shorten the horizon or lengthen dt")
    traj = simulate(scn)
    _io.write_csv(args.out, trajectory_columns(traj))
    print(f"wrote {args.out}: {scn.steps + 1} samples of {args.name}, f_n(T) = {float(traj['f_n'][-1]):.6f} N, "
          f"v(T) = {float(traj['v'][-1]):.6f} m")


def _fmt(value, settled=True, unit="s"):
    return f"{value:.3f} {unit}" if settled and np.isfinite(value) else "never"


def summary_rows():
    """(name, trajectory, row of the summary table) of each named scenario."""
    rows = []
    for name in SCENARIOS:
        traj = simulate(scenario(name))
        m = {ch: jax.tree.map(float, metrics.trajectory_metrics(traj, ch)) for ch in metrics.CHANNELS}
        step = name.startswith("stiffness")  # step settling is defined for set points, not for tracking
        rows.append({
            "scenario": name,
            "f_n(T) [N]": f"{m['force']['final']:.6f}",
            "v(T) [m]": f"{m['position']['final']:.6f}",
            "t_s position (2 %)": _fmt(m["position"]["settling_time"], m["position"]["settled"]) if step else "n/a (tracking)",
            "t_s force (2 %)": _fmt(m["force"]["settling_time"], m["force"]["settled"]) if step else "n/a (tracking)",
            "position error < 1 cm after": _fmt(m["position"]["error_settling_time"]),
            "force error < 0.01 N after": _fmt(m["force"]["error_settling_time"]),
        })
        yield name, traj, rows[-1]


def markdown_table(rows) -> str:
    head = list(rows[0])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(r[h]) for h in head) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def cmd_reproduce(args) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, traj, row in summary_rows():
        file, title = FIGURES[name]
        plots.plot_response(traj, title, out / file)
        rows.append(row)
        print(f"wrote {out / file}")
    table = markdown_table(rows)
    _io.atomic_write_text(out / "summary.md", table)
    print(f"wrote {out / 'summary.md'}\n")
    print(table)


def cmd_tune(args) -> None:
    from . import config, tuning
    result = tuning.tune(config.load(args.config), args.out, steps=args.steps, resume=args.resume)
    fmt = lambda g: ", ".join(f"{k}={v:.4g}" for k, v in g.items())
    print(f"{result['task']}: J {result['initial']['loss']:.6g} -> {result['final']['loss']:.6g} "
          f"in {result['evaluations']} evaluations ({result['rollouts']} rollouts, {result['wall_s']:.1f} s); "
          f"gains {fmt(result['final']['gains'])}")
    print(f"wrote {Path(args.out) / 'result.json'}")


def cmd_settling(args) -> None:
    from . import settling
    scn = configured(args.name, parse_assignments(args.gains, "--gains"), parse_assignments(args.set, "--set"), args.duration)
    metric = args.metric or ("step" if isinstance(scn.gains, StiffnessGains) else "tracking")
    curve, columns = settling.run(scn, args.channel, settling.parse_ke(args.ke), args.out, metric, args.check_fd)
    n_jumps = int(columns["jump_to_next"].sum())
    print(f"{args.name} {args.channel} ({metric}): t_s from {np.nanmin(columns['t_s']):.4g} to {np.nanmax(columns['t_s']):.4g} s "
          f"over k_e = {columns['k_e'][0]:g}..{columns['k_e'][-1]:g} N/m, {n_jumps} jumps, "
          f"{int((1 - columns['settled']).sum())} points never settle")
    print(f"wrote {Path(args.out) / 'settling.csv'} and {Path(args.out) / 'settling.png'}")


def cmd_stability(args) -> None:
    from . import settling, stability
    from .scenarios import check, get_param
    scn = configured(args.name, parse_assignments(args.gains, "--gains"), parse_assignments(args.set, "--set"),
                     control=args.control, delay=args.delay)
    check(scn)
    k_e = settling.parse_ke(args.ke) if args.ke else np.array([float(get_param(scn, "k_e"))])
    curve = stability.run(scn, k_e, args.out)
    key = "spectral_radius" if args.control == "sampled" else "spectral_abscissa"
    held = "" if args.name.startswith("stiffness") else " (references held at their final values)"
    print(f"{args.name}, {args.control} control{held}: {key} from {curve[key].min():.4g} to {curve[key].max():.4g} over "
          f"k_e = {k_e[0]:g}..{k_e[-1]:g} N/m; " + ("stability lost or regained at k_e = "
          + ", ".join(f"{b:.4g}" for b in curve["boundaries"]) + " N/m" if curve["boundaries"] else "no change of stability"))
    print(f"wrote {Path(args.out) / 'poles.csv'}, {Path(args.out) / 'stability.csv'}, stability_poles.png, stability_margin.png")


def cmd_sweep(args) -> None:
    from . import config, sweep
    summary = sweep.run(config.load(args.config), args.out, resume=args.resume, chunk=args.chunk, figures=args.figures,
                        allow_large=args.allow_large)
    if jax.process_index() != 0:  # several hosts: process 0 reports and writes
        return
    rate = summary["rollout_steps_per_s"]
    print(f"{summary['scenario']}: {summary['rows']} rows ({summary['evaluated_rows']} evaluated now, from row "
          f"{summary['resumed_at_row']}) in {summary['wall_s']:.1f} s (+ {summary['compile_s']:.1f} s compile) on {len(summary['devices'])} device(s)"
          + (f", {rate:.3g} rollout-steps/s" if rate else "") + f"; {summary['unstable_rows']} rows diverged")
    print(f"wrote {Path(args.out) / 'sweep.csv'}" + "".join(f", {f}" for f in summary["figures"]))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="diffforce", description="Differentiable simulator of robot force control (Lewis, Dawson & Abdallah, ch. 9).")
    sub = parser.add_subparsers(dest="command", required=True)

    sub.add_parser("scenarios", help="list the named scenarios and their source in the seed").set_defaults(run=cmd_scenarios)

    p = sub.add_parser("simulate", help="simulate a scenario and write its trajectory as CSV")
    p.add_argument("name", choices=list(SCENARIOS), metavar="NAME", help=f"one of: {', '.join(SCENARIOS)}")
    p.add_argument("--gains", help="gain changes, e.g. kp=25,kv=7 or kTp=20,kNv=8")
    p.add_argument("--set", help="parameter changes, e.g. k_e=3000,k_e_model=1000,m1=2")
    p.add_argument("--duration", type=float, help="horizon [s] (default 10)")
    p.add_argument("--dt", type=float, help="sample and control period [s] (default 0.001)")
    p.add_argument("--control", choices=("continuous", "sampled"), default="continuous")
    p.add_argument("--out", required=True, help="CSV file to write")
    p.set_defaults(run=cmd_simulate)

    p = sub.add_parser("reproduce", help="the seed's figures and a summary table")
    p.add_argument("--out", default="figures", help="folder for the figures (default: figures)")
    p.set_defaults(run=cmd_reproduce)

    p = sub.add_parser("tune", help="tune gains by gradient descent through the simulator")
    p.add_argument("config", metavar="CONFIG.toml")
    p.add_argument("--out", required=True, help="output folder (result.json, checkpoint, figures)")
    p.add_argument("--steps", type=int, help="iterations (default: the config's)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.set_defaults(run=cmd_tune)

    p = sub.add_parser("settling", help="settling time and its exact derivative against the plant's k_e")
    p.add_argument("name", choices=list(SCENARIOS), metavar="NAME")
    p.add_argument("--channel", choices=("position", "force"), required=True)
    p.add_argument("--ke", required=True, help="plant stiffness values: lo:hi:n (log-spaced) or a comma list [N/m]")
    p.add_argument("--metric", choices=("step", "tracking"), help="step settling (2 %% band; default for stiffness control) or "
                   "tracking-error settling (|e| < 0.01; default for hybrid control)")
    p.add_argument("--gains")
    p.add_argument("--set", help="e.g. k_e_model=1000 (the controller keeps it while the plant's k_e varies)")
    p.add_argument("--duration", type=float)
    p.add_argument("--check-fd", action="store_true", help="add a central finite-difference column dts_dke_fd")
    p.add_argument("--out", required=True)
    p.set_defaults(run=cmd_settling)

    p = sub.add_parser("stability", help="poles and stability margins of the closed loop over the plant's k_e")
    p.add_argument("name", choices=list(SCENARIOS), metavar="NAME")
    p.add_argument("--gains")
    p.add_argument("--set", help="e.g. k_e_model=1000 (the controller keeps it while the plant's k_e varies)")
    p.add_argument("--control", choices=("continuous", "sampled"), default="continuous")
    p.add_argument("--delay", type=int, default=0, help="periods of delay of the sampled controller")
    p.add_argument("--ke", help="plant stiffness values: lo:hi:n (log-spaced) or a comma list [N/m] (default: the scenario's)")
    p.add_argument("--out", required=True)
    p.set_defaults(run=cmd_stability)

    p = sub.add_parser("sweep", help="metrics over a grid or random sample of parameters, sharded over all devices")
    p.add_argument("config", metavar="CONFIG.toml")
    p.add_argument("--out", required=True, help="output folder (sweep.csv, sweep.json, figures)")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out after its last complete row")
    p.add_argument("--chunk", type=int, help="rows per chunk (default: the config's, else 4096); memory grows with it")
    p.add_argument("--figures", help="folder for the figures (default: --out)")
    p.add_argument("--allow-large", action="store_true", help="run sweeps beyond 10^9 rows or 24 h of expected run time")
    p.set_defaults(run=cmd_sweep)
    return parser


CACHE_SWITCH, CACHE_DIR = "DIFFFORCE_COMPILATION_CACHE", "DIFFFORCE_CACHE_DIR"


def compilation_cache_dir() -> Path | None:
    """Where the commands keep JAX's persistent compilation cache; None when switched off.

    $DIFFFORCE_CACHE_DIR, else $XDG_CACHE_HOME/diffforce/jax (~/.cache/diffforce/jax);
    DIFFFORCE_COMPILATION_CACHE=0 switches it off.
    """
    if os.environ.get(CACHE_SWITCH, "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if os.environ.get(CACHE_DIR):
        return Path(os.environ[CACHE_DIR])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "diffforce" / "jax"


def _start_jax(command: str) -> None:
    """Configure what must be set before JAX's backend starts: XLA options and the compilation cache."""
    if command == "sweep":  # takes no gradients: multi-output fusion computes each batched step once
        _xla.configure(_xla.NO_GRADIENT_OPTIONS)
    cache = compilation_cache_dir()
    if cache is not None and jax.config.jax_compilation_cache_dir is None:
        jax.config.update("jax_compilation_cache_dir", str(cache))
        # every compile, however short: a command compiles a few programs of 0.1-1 s each
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        jax.config.update("jax_compilation_cache_max_size", 2**30)  # evicts least recently used beyond 1 GiB


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    _start_jax(args.command)
    try:
        args.run(args)
    except (UsageError, ValueError) as err:
        print(f"diffforce {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"diffforce {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # not the user's mistake: say so, with the traceback for a report
        import traceback
        traceback.print_exc()
        print(f"diffforce {args.command}: internal error ({type(err).__name__}: {err}); this is a bug in "
              "diffforce, please report it with the traceback above", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
