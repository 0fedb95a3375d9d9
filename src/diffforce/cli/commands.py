"""The commands: each reads its arguments, calls the computation, writes its files and draws its
figures from the results (docs/spec.md §7)."""
from pathlib import Path

import jax
import numpy as np

from diffforce import _io, plots
from diffforce.analysis import stability
from diffforce.cli import reproduce
from diffforce.control import laws
from diffforce.errors import UsageError
from diffforce.progress import ANNOUNCE_S, phase
from diffforce.simulation.library import scenario
from diffforce.simulation.parameters import get_param, table, value_of, with_params
from diffforce.simulation.rollout import simulate
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import system_of
from diffforce.simulation.validation import check
from diffforce.studies import budget, records, settling
from diffforce.studies.sweeps import run as sweep_run
from diffforce.studies.tuning import loop as tuning
from diffforce.studies.tuning import margins

MEMORY_SHARE = 0.5  # a trajectory may take at most this share of the machine's memory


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


MAX_KE_POINTS = 10_000  # each a linearisation or a rollout with its derivative


def parse_ke(text: str) -> np.ndarray:
    """'lo:hi:n' (n log-spaced values) or a comma list of k_e values [N/m]."""
    try:
        if ":" in text:
            lo, hi, n = text.split(":")
            lo, hi, n = float(lo), float(hi), int(n)
            if not (0 < lo < hi < np.inf and n >= 2):
                raise ValueError
        else:
            values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise UsageError(f"--ke={text!r} must be lo:hi:n with 0 < lo < hi finite and n >= 2, or a comma list of positive "
                         "finite numbers [N/m]") from None
    if ":" in text:
        if n > MAX_KE_POINTS:
            raise UsageError(f"--ke={text!r} asks for {n:,} plants; at most {MAX_KE_POINTS:,}")
        return np.geomspace(lo, hi, n)
    if values.size == 0 or np.any(values <= 0) or not np.all(np.isfinite(values)):
        raise UsageError(f"--ke={text!r}: stiffness values must be positive and finite")
    if values.size > MAX_KE_POINTS:
        raise UsageError(f"--ke={text!r} asks for {values.size:,} plants; at most {MAX_KE_POINTS:,}")
    return values


def writable_file(path: str, option: str = "--out") -> Path:
    """Check, before any work, that a result file can be written at path: its folder by the rules of
    an output folder (a loop of symbolic links, a file in the way, no write permission), the file
    itself neither a folder nor a link to nothing."""
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{option}={path!r} is a directory: name the file to write")
    if p.is_symlink() and not p.exists():
        raise UsageError(f"{option}={path!r} is a symbolic link to nothing (dangling, or a loop)")
    _io.output_folder(p.parent if str(p.parent) else Path("."), option, create=False)
    return p


def configured(args, **static) -> Scenario:
    """The named scenario with the command line's --duration, --dt, --gains and --set applied."""
    static = {k: v for k, v in static.items() if v is not None}  # None: the scenario's own
    scn = scenario(args.name, getattr(args, "duration", None), getattr(args, "dt", None), **static)
    gains = parse_assignments(args.gains, "--gains")
    allowed = [f.name for f in scn.gains.fields()]
    for key in gains:
        if key not in allowed:
            raise UsageError(f"--gains: unknown gain {key!r} for {args.name}; allowed: {', '.join(allowed)}")
    return with_params(scn, **gains, **parse_assignments(args.set, "--set"))


def parameters(args) -> None:
    """The scenario's parameter table: what --set, --gains, [set], [batch] and [axes] take."""
    scn = scenario(args.name)
    delay = f", delayed {scn.delay} period(s)" if scn.control == "sampled" and scn.delay else ""
    print(f"{args.name}: horizon (--duration) {scn.duration:g} s, period (--dt) {1e3 * float(scn.dt):g} ms, "
          f"{scn.control} control{delay}, {scn.integrator} in {scn.substeps} step(s) per period")
    rows = [(f.name, _shown(value_of(scn, f)), f.unit, f.allowed.removesuffix(f.unit).strip(), f.help)
            for f in table(scn).values()]
    head = ("name", "value", "unit", "valid", "what it is")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(4)]
    for r in [head, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4])


def _shown(value) -> str:
    return "absent" if value is None else f"{float(value):.6g}"


def simulate_command(args) -> None:
    scn = configured(args, control=args.control)
    writable_file(args.out)
    system = system_of(scn)
    columns = system.sample_width(scn.plant.arm)
    need = (scn.steps + 1) * columns * 8 * 4  # the stored samples, with XLA's and the CSV's copies
    if need > MEMORY_SHARE * budget.machine_memory():
        raise UsageError(f"--duration {scn.duration:g} s at dt {float(scn.dt):g} s is {float(scn.steps):.3g} samples, about "
                         f"{need / 2**30:.3g} GiB to store, beyond {MEMORY_SHARE:.0%} of this machine's memory: "
                         "shorten the horizon or lengthen dt")
    planned = budget.plan(scn, "simulate", allow_large=args.allow_large)
    with phase(f"{args.name}: {scn.steps:,} samples", enabled=planned >= ANNOUNCE_S, planned_s=planned):
        traj = simulate(scn)
    keys = system.columns(traj)
    _io.write_csv(args.out, {k: np.asarray(traj[k]) for k in keys})
    print(f"wrote {args.out}: {scn.steps + 1} samples of {args.name}, f_n(T) = {float(traj['f_n'][-1]):.6f} N, "
          f"v(T) = {float(traj['v'][-1]):.6f} m")
    if system.EFFORT_LIMITED:
        held = {name: float(np.sum(np.asarray(traj[f"sat{i + 1}"]))) * float(scn.dt)
                for i, name in enumerate(scn.plant.arm.names)}
        if any(held.values()):
            print("at the effort limit: " + ", ".join(f"{name} {t:.3g} s" for name, t in held.items() if t))


def reproduce_command(args) -> None:
    print(reproduce.run(args.out, args.scenarios or None))


def tune(args) -> None:
    if args.check_gradient:
        return check_gradient(args)
    result = tuning.tune(args.config, args.out, steps=args.steps, resume=args.resume, allow_large=args.allow_large,
                          force=args.force)
    task, out = result.task, Path(args.out)
    initial, final = result.initial_values, result.final_values
    plots.plot_loss_history(result.history, task.name, out / f"tuning_{task.name}_loss.png")
    plots.plot_tuning_responses(task, initial, final, task.trajectories(initial), task.trajectories(final),
                                out / f"tuning_{task.name}.png")
    fmt = lambda g: ", ".join(f"{k}={v:.4g}" for k, v in g.items())
    print(f"{task.name}: J {result.initial.loss:.6g} -> {result.final.loss:.6g} "
          f"in {result.evaluations} evaluations ({result.counts['rollouts']} rollouts, {result.wall_s:.1f} s, + "
          f"{result.compile_s:.1f} s compiling); gains {fmt(result.final.gains)}")
    searched = sum(1 for h in result.history if h.get("kind") == "search")
    print(f"stopped: {result.stopped}" + (f"\n  ({searched} of the evaluations were CMA-ES's loss values; "
                                          f"{result.loss_equivalents:.0f} loss-equivalents in all)" if searched else ""))
    if result.gradient_check is not None:
        print(f"gradient at the tuned gains: {result.gradient_check.summary()}")
    print(margins.summary(result.stability)  # the command always reports it
          + f"\n  (the report: {result.report_s:.1f} s, of it {result.report_compile_s:.1f} s making its programs)")
    if result.transients is not None and any(r is not None for r in result.transients["impact_ratio"]):
        worst = max(r for r in result.transients["impact_ratio"] if r is not None)
        print(f"transients: impact peak up to {worst:.3g} x the force set-point; chatter up to "
              f"{max(c for c in result.transients['chatter'] if c is not None):.3g} N² m²/s (result.json: transients)")
    for warning in result.warnings:
        print(f"warning: {warning}")
    print(f"wrote {out / 'result.json'}, {out / f'tuning_{task.name}.png'}, {out / f'tuning_{task.name}_loss.png'}")


def check_gradient(args) -> None:
    """`tune CONFIG --check-gradient`: the table of slopes, and gradient_check.json."""
    out = _io.output_folder(args.out, create=False)
    check = tuning.check_gradient(args.config)
    steps = check.steps
    print(f"J = {check.loss:.8g}, |grad J| = {check.gradient_norm:.4g}; slopes along each direction (decision variables: "
          f"log-gains), agreement within {check.rtol:.0%}:")
    print(f"  {'direction':<20} {'gradient':>12} " + " ".join(f"{'h=' + format(h, 'g'):>11}" for h in steps) + "  verdict")
    for d in check.directions:
        print(f"  {d.direction:<20} {d.gradient:>+12.5g} " + " ".join(f"{v:>+11.5g}" for v in d.differences)
              + f"  {d.verdict()}")
    print(check.summary())
    out = _io.output_folder(args.out)
    _io.write_json(out / "gradient_check.json", records.builtins(check))
    print(f"wrote {out / 'gradient_check.json'} ({check.loss_calls} loss calls)")


def settling_command(args) -> None:
    scn = configured(args)
    k_e = parse_ke(args.ke)
    metric = args.metric or laws.settling_metric(scn.gains)
    _io.output_folder(args.out, create=False)
    # each plant's rollout with its tangent (forward mode): about two rollouts' work
    planned = budget.plan(scn, "settling", rollouts=len(k_e), cost=2.0, batched=True, allow_large=args.allow_large)
    with phase(f"{args.name}: {args.channel} settling time and its derivative at {len(k_e)} plant stiffnesses (compiling, then "
               "rolling out)", planned_s=planned):
        curve = settling.settling_curve(scn, args.channel, k_e, metric, model=args.model, where="--ke")  # checks every plant first
    out = _io.output_folder(args.out)
    columns = curve.columns(args.check_fd)
    _io.write_csv(out / "settling.csv", columns)
    plots.plot_settling(curve, out / "settling.png")
    n_jumps = int(columns["jump_to_next"].sum())
    settled = columns["t_s"][columns["settled"] == 1]
    span = (f"t_s from {settled.min():.4g} to {settled.max():.4g} s" if settled.size
            else f"no point settles within the {scn.duration:g} s horizon")
    print(f"{args.name} {args.channel} ({metric}): {span} over k_e = {columns['k_e'][0]:g}..{columns['k_e'][-1]:g} N/m, "
          f"{n_jumps} jumps, {int((1 - columns['settled']).sum())} points never settle")
    print(f"wrote {out / 'settling.csv'} and {out / 'settling.png'}")


def stability_command(args) -> None:
    scn = check(configured(args, control=args.control, delay=args.delay))
    k_e = parse_ke(args.ke) if args.ke else np.array([float(get_param(scn, "k_e"))])
    _io.output_folder(args.out, create=False)
    if args.delays:
        if args.delay is not None:
            raise UsageError(f"--delay {args.delay} and --delays {args.delays!r}: give one (--delay: poles and margins "
                             "at one delay; --delays: the largest stable k_e at each of several)")
        return _stiffness_limits(args, scn, k_e)
    planned = _planned_approaches(args, scn, k_e)
    with phase(f"{args.name}: linearising the held loop at {len(k_e)} plant stiffnesses and solving its boundaries",
               planned_s=planned):
        curve = stability.stability_curve(scn, k_e, args.model, where="--ke")  # checks every plant first
    out = _io.output_folder(args.out)
    poles, margins = curve.tables()
    _io.write_csv(out / "poles.csv", poles)
    _io.write_csv(out / "stability.csv", margins)
    plots.plot_poles(curve, out / "stability_poles.png")
    plots.plot_margin(curve, out / "stability_margin.png")
    m = curve.margin
    held = "" if args.name.startswith("stiffness") else " (references held at their final values)"
    changes = "; ".join(f"stability {'lost' if b.lost else 'regained'} at k_e = {b.value:.8g} N/m (solved to {b.tolerance:.0e} relative)"
                        for b in curve.boundaries)
    print(f"{args.name}, {scn.control} control{held}: {m.kind.name} from {m.value.min():.4g} to {m.value.max():.4g} over "
          f"k_e = {k_e[0]:g}..{k_e[-1]:g} N/m; " + (changes or "no change of stability"))
    print(f"wrote {out / 'poles.csv'}, {out / 'stability.csv'}, stability_poles.png, stability_margin.png")


def _planned_approaches(args, scn, k_e) -> float:
    """The seconds planned for the margins' approaches to their fixed points (a robot's rollouts of
    two horizons each, one at a time), refused beyond an hour unless --allow-large."""
    horizons = stability.approach_horizons(scn)
    if not horizons:
        return 0.0
    return budget.plan(scn, "stability", rollouts=len(k_e), cost=horizons, allow_large=args.allow_large)


def _stiffness_limits(args, scn, k_e) -> None:
    try:
        delays = [int(d) for d in args.delays.split(",")]
    except ValueError:
        raise UsageError(f"--delays {args.delays!r}: expected whole periods such as 0,1,2") from None
    if any(d < 0 for d in delays):
        raise UsageError(f"--delays {args.delays!r} needs delays >= 0 (whole periods)")
    if len(k_e) < 2:
        raise UsageError(f"--delays needs --ke to give at least two values to search between, not {args.ke!r}")
    check(scn.replace(control="sampled", delay=max(delays)))  # a delay too long is named as such
    gains = [f.name for f in scn.gains.fields()]
    planned = _planned_approaches(args, scn, k_e)
    with phase(f"{args.name}: the largest stable k_e for {len(delays)} delay(s) over {len(k_e)} plant stiffnesses, with "
               f"its derivatives in {len(gains)} gains", planned_s=planned):
        limits = stability.stiffness_limits(scn, k_e, delays, gains, args.model)
    out = _io.output_folder(args.out)
    columns = {"delay": np.array([r.delay for r in limits]),
               "k_e_max": np.array([np.inf if r.k_e is None else r.k_e for r in limits]),
               "k_e_stable_at_least": np.array([np.nan if r.at_least is None else r.at_least for r in limits]),
               "substeps": np.array([r.substeps for r in limits])}
    columns |= {f"dk_e_max_d{g}": np.array([r.derivative.get(g, np.nan) for r in limits]) for g in gains}
    _io.write_csv(out / "stiffness_limits.csv", columns)
    plots.plot_stiffness_limits(scn, limits, k_e, out / "stiffness_limits.png")
    for r in limits:
        what = (f"stable up to k_e = {r.k_e:.6g} N/m" if r.k_e is not None and np.isfinite(r.k_e)
                else r.note or f"stable over all k_e searched (to {k_e[-1]:g} N/m)")
        top = sorted(r.derivative.items(), key=lambda kv: -abs(kv[1]))[:3]
        print(f"{args.name}, {r.delay} period(s) of delay: {what}"
              + ("; most sensitive to " + ", ".join(f"{g} ({v:+.3g} per unit)" for g, v in top) if top else ""))
    if limits and limits[0].substeps > scn.substeps:
        print(f"  (the plant integrated in {limits[0].substeps} {scn.integrator} steps per {1e3 * float(scn.dt):g} ms control period, "
              f"so that k_e = {k_e[-1]:g} N/m stays within the integrator's accurate step)")
    print(f"wrote {out / 'stiffness_limits.csv'}, {out / 'stiffness_limits.png'}")


def sweep(args) -> None:
    if args.figures is not None:
        _io.output_folder(args.figures, "--figures", create=False)  # before any work
    result = sweep_run.run(args.config, args.out, resume=args.resume, chunk=args.chunk, allow_large=args.allow_large,
                           force=args.force)
    if jax.process_index() != 0:  # several hosts: process 0 reports and writes
        return
    definition, summary = result.sweep, result.summary
    fig_dir = Path(args.figures) if args.figures is not None else Path(args.out)
    files = [fig_dir / f.file for f in definition.figures]
    if files:
        fig_dir.mkdir(parents=True, exist_ok=True)
        needed = {"row", "stable", "dt_ok", *definition.margin_columns}
        needed |= {"singular"} & set(definition.columns)  # a robot's rows near a singular J: metrics withheld
        needed |= {n for f in definition.figures for n in (f.x, f.y, f.metric, f.facet, *f.at) if n is not None}
        rows = result.table(needed)
        for fig, path in zip(definition.figures, files):
            plots.plot_sweep(rows, definition, fig, path)
    rate = summary.rollout_steps_per_s
    print(f"{summary.scenario}: {summary.rows} rows ({summary.evaluated_rows} evaluated now, from row "
          f"{summary.resumed_at_row}) in {summary.wall_s:.1f} s (+ {summary.compile_s:.1f} s compile) on {len(summary.devices)} device(s)"
          + (f", {rate:.3g} rollout-steps/s" if rate else "") + f"; {summary.unstable_rows} rows diverged")
    print(f"wrote {Path(args.out) / 'sweep.csv'}" + "".join(f", {f}" for f in files))


def explore(args) -> None:
    from diffforce.studies.explore import Explorer, family_of
    from diffforce.web.explore import serve
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port={args.port}: must be 0 (any free port) to 65535")
    scn = check(configured(args))
    plant = None if args.plant is None else tuple(filter(None, (p.strip() for p in args.plant.split(","))))
    file = args.name if args.name.endswith(".toml") else None  # a scenario file: the exports name its path
    serve(Explorer(scn, plant, family_of(scn, args.family), file), port=args.port, address=args.address)
