"""The `diffforce` command line (docs/spec.md §7): the parser, JAX's set-up and error reporting.

Each command lives in commands.py; nothing here runs at import but the definitions.
"""
import argparse
import os
import re
import sys
import warnings
from pathlib import Path

from diffforce import _io, _xla, progress
from diffforce.errors import InputError
from diffforce.modes import CONTROL_TIMINGS, MODEL_RULES
from diffforce.simulation.catalog import ALL as SCENARIOS
from diffforce.simulation.catalog import ROBOTS


class Parser(argparse.ArgumentParser):
    """argparse with the project's error style: one line naming the option (not the usage block), and
    values that start with a minus sign (`--delays -1,2`, `--ke -5,1e4`) read as values, so that the
    command's own check names what is wrong with them; no option of diffforce looks like a number."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def scenario_name(text: str) -> str:
    """NAME: a built-in scenario, or a path to a scenario file (docs/scenarios.md), by its .toml ending."""
    if text in SCENARIOS or text.endswith(".toml"):
        return text
    raise argparse.ArgumentTypeError(f"invalid choice: {text!r}: must be a built-in scenario ({', '.join(SCENARIOS)}) "
                                     "or a path to a .toml scenario file")


def _name(p, what: str = "a built-in scenario") -> None:
    p.add_argument("name", type=scenario_name, metavar="NAME", help=f"{what}: one of {', '.join(SCENARIOS)} "
                   "(`diffforce scenarios` says what each is), or a scenario file FILE.toml (docs/scenarios.md)")


def _changes(p, set_help: str = "parameter changes, e.g. k_e=3000,k_e_model=1000,m1=2 (a plant parameter sets the "
             "controller's model too, unless NAME_model is given)") -> None:
    p.add_argument("--gains", help="gain changes by name in the law's own units, e.g. kp=25,kv=7 or kTp=20,kNv=8 "
                   "(`diffforce parameters NAME` lists them with units; default: the scenario's)")
    p.add_argument("--set", help=f"{set_help}; `diffforce parameters NAME` lists the names, units and valid ranges")


def _allow_large(p, what: str) -> None:
    p.add_argument("--allow-large", action="store_true", help=f"run {what}")


HORIZON = "(default: the scenario's own, which `diffforce parameters NAME` prints)"


def build_parser() -> argparse.ArgumentParser:
    """The parser; each command's function is named by `run` and imported only when it runs, so that
    --help and `scenarios` answer without starting JAX."""
    parser = Parser(prog="diffforce", description="Differentiable simulator of robot force control (Lewis, Dawson & Abdallah, ch. 9).")
    parser.add_argument("--debug", action="store_true", help=f"print the traceback of an internal error (or set {DEBUG}=1)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("scenarios", help="list the built-in scenarios and their source in the seed, or write one as a file")
    p.add_argument("--export", metavar="NAME", help="write the built-in robot scenario NAME as a scenario file "
                   f"(one of {', '.join(ROBOTS)}; docs/scenarios.md)")
    p.add_argument("--out", help="with --export: the file to write (default: NAME.toml here)")
    p.set_defaults(run=list_scenarios)

    p = sub.add_parser("parameters", help="a scenario's horizon and parameters by name: value, unit, valid range, meaning")
    _name(p)
    p.set_defaults(run="parameters")

    p = sub.add_parser("simulate", help="simulate a scenario and write its trajectory as CSV")
    _name(p)
    _changes(p)
    p.add_argument("--duration", type=float, help=f"horizon [s], a whole multiple of dt {HORIZON}")
    p.add_argument("--dt", type=float, help=f"sample and control period [s] {HORIZON}")
    p.add_argument("--control", choices=CONTROL_TIMINGS,
                   help="controller timing: continuous (at every integrator stage) or sampled (held over each period dt) "
                        "(default: the scenario's: continuous for the planar arms, sampled for robots)")
    p.add_argument("--out", required=True, help="the CSV file to write (one row per sample from t = 0)")
    _allow_large(p, "a horizon planned beyond an hour")
    p.set_defaults(run="simulate_command")

    p = sub.add_parser("reproduce", help="the seed's figures, the robots' figures and a summary table (or those of "
                       "the scenarios named)")
    p.add_argument("scenarios", nargs="*", type=scenario_name, metavar="SCENARIO",
                   help="only these: built-in scenarios (NAME) or scenario files (FILE.toml, docs/scenarios.md; a "
                        "file's figure is fig_file_STEM.png, drawn as a robot's, its row named by its path); the other "
                        "rows of summary.md are kept, marked as not recomputed (default: every built-in)")
    p.add_argument("--out", default="figures", help="folder for the figures and summary.md (default: figures)")
    p.set_defaults(run="reproduce_command")

    p = sub.add_parser("tune", help="tune gains by gradient descent through the simulator")
    p.add_argument("config", metavar="CONFIG.toml", help="a tuning config (see tuning/ for examples)")
    p.add_argument("--out", required=True, help="output folder: result.json, gains.yaml, checkpoint.json, figures")
    p.add_argument("--steps", type=int, help="the most evaluations of value and gradient, line-search trials "
                   "included, for the whole run: a CMA-ES phase's loss calls count as a value and gradient's share "
                   "(5 to one for a planar arm, 6.5 for a robot) (default: the config's [tune] steps)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--force", action="store_true", help="replace a tuning run that --out holds already")
    _allow_large(p, "tunings planned beyond 24 h or half the memory, or one horizon beyond an hour")
    p.add_argument("--check-gradient", action="store_true", help="instead of tuning: the loss's gradient at the initial "
                   "gains against central differences at several steps, along each gain and 3 random directions "
                   "(gradient_check.json in --out)")
    p.set_defaults(run="tune")

    p = sub.add_parser("settling", help="settling time and its exact derivative against the plant's k_e")
    _name(p)
    p.add_argument("--channel", choices=("position", "force"), required=True,
                   help="the response that settles: position (the tangent coordinate v [m]) or force (f_n [N])")
    p.add_argument("--ke", required=True, help="plant stiffness values [N/m]: lo:hi:n (n log-spaced) or a comma list")
    p.add_argument("--metric", choices=("step", "tracking"), help="step settling (2 %% band around the final value; "
                   "default for stiffness control) or tracking-error settling (|e| < 0.01 m or N; default for hybrid control)")
    _changes(p, "parameter changes, e.g. k_e_model=1000 (the controller keeps it while the plant's k_e varies)")
    p.add_argument("--duration", type=float, help=f"horizon [s] over which the response is measured {HORIZON}")
    p.add_argument("--check-fd", action="store_true", help="add a central finite-difference column dts_dke_fd [s m/N]")
    p.add_argument("--model", choices=MODEL_RULES, default="fixed", help="while the plant's k_e varies, the controller "
                   "keeps its model's k_e (fixed, default) or knows each plant's (follows)")
    p.add_argument("--out", required=True, help="output folder: settling.csv and settling.png")
    _allow_large(p, "rollouts planned beyond an hour")
    p.set_defaults(run="settling_command")

    p = sub.add_parser("stability", help="poles and stability margins of the closed loop over the plant's k_e, or "
                       "the largest stable k_e per delay of the sampled controller (--delays)")
    _name(p)
    _changes(p, "parameter changes, e.g. k_e_model=1000 (the controller keeps it while the plant's k_e varies)")
    p.add_argument("--control", choices=CONTROL_TIMINGS, help="controller timing (default: the scenario's own)")
    p.add_argument("--delay", type=int, help="the sampled controller's delay [whole control periods] for the poles "
                   "and margins over --ke (default: the scenario's)")
    p.add_argument("--delays", help="instead of poles and margins: for each of these delays [whole control periods], "
                   "e.g. 0,1,2,4, the largest k_e over --ke at which the sampled loop is stable, and its derivatives "
                   "with respect to the gains")
    p.add_argument("--ke", help="plant stiffness values [N/m]: lo:hi:n (n log-spaced) or a comma list (default: the "
                   "scenario's k_e)")
    p.add_argument("--duration", type=float, help="the horizon [s] whose end the references are held at (and over "
                   f"which a spatial loop approaches its fixed point) {HORIZON}")
    p.add_argument("--model", choices=MODEL_RULES, default="fixed", help="while the plant's k_e varies, the controller "
                   "keeps its model's k_e (fixed, default) or knows each plant's (follows)")
    p.add_argument("--out", required=True, help="output folder: poles.csv, stability.csv and figures (with --delays: "
                   "stiffness_limits.csv and its figure)")
    _allow_large(p, "approaches (a robot's rollouts to its fixed point) planned beyond an hour")
    p.set_defaults(run="stability_command")

    p = sub.add_parser("explore", help="an interactive tuner in the browser: sliders for the gains and the plant, live "
                       "responses, metrics and poles")
    _name(p)
    p.add_argument("--gains", help="where the gain sliders start, e.g. kp=25,kv=7 (default: the scenario's gains)")
    p.add_argument("--set", help="where the plant and model start, e.g. k_e=3000,k_e_model=1000 (default: the scenario's)")
    p.add_argument("--plant", help="plant parameters that get sliders (each with its model twin), e.g. k_e,offset,payload "
                   "(default: k_e and the surface's offset, and the payload of a robot)")
    p.add_argument("--family", help="plants drawn beside the current one: NAME=lo:hi[:n] (default: k_e from a tenth to ten "
                   "times the scenario's, 8 plants)")
    p.add_argument("--duration", type=float, help=f"horizon [s] {HORIZON}")
    p.add_argument("--dt", type=float, help=f"sample and control period [s] {HORIZON}")
    p.add_argument("--port", type=int, default=5006, help="port to serve on (default 5006; 0: any free port)")
    p.add_argument("--address", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.set_defaults(run="explore")

    p = sub.add_parser("sweep", help="metrics over a grid or random sample of parameters, sharded over all devices")
    p.add_argument("config", metavar="CONFIG.toml", help="a sweep config (see sweeps/ for examples)")
    p.add_argument("--out", required=True, help="output folder: sweep.csv, sweep.json, chunks/, figures")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out after its last complete chunk")
    p.add_argument("--force", action="store_true", help="replace a sweep that --out holds already")
    p.add_argument("--chunk", type=int, help="rows per chunk (default: the config's, else 4096); memory grows with it")
    p.add_argument("--figures", help="folder for the figures (default: --out)")
    _allow_large(p, "sweeps beyond 10^9 rows or 24 h of expected run time, or one row's horizon beyond an hour")
    p.set_defaults(run="sweep")

    p = sub.add_parser("identify", help="identify the arm (and a surface) from the robot's own logs: inertials, friction, "
                       "offsets, with standard errors (docs/identify.md)")
    from diffforce.identification.command import add_arguments
    add_arguments(p)
    return parser


def list_scenarios(args) -> None:
    if args.export is not None:
        export_scenario(args.export, args.out)
        return
    if args.out is not None:
        raise InputError(f"--out={args.out!r} needs --export NAME")
    width = max(map(len, SCENARIOS))
    for name, source in SCENARIOS.items():
        print(f"{name:<{width}}  {source}")


def export_scenario(name: str, out: str | None) -> None:
    """Write a built-in robot scenario's shipped file (no JAX: the file is copied as shipped)."""
    from diffforce import _io
    from diffforce.simulation.scenario_file import shipped
    if name not in ROBOTS:
        raise InputError(f"--export={name!r}: not a built-in robot scenario; allowed: {', '.join(ROBOTS)} (the planar "
                         "seed scenarios are Python, not files)")
    target = Path(out if out is not None else f"{name}.toml")
    if target.is_dir():
        raise InputError(f"--out={str(target)!r} is a directory: name the file to write")
    _io.output_folder(target.parent if str(target.parent) else Path("."), "--out", create=False)
    _io.atomic_write_text(target, shipped(name).read_text())
    print(f"wrote {target}: the scenario {name} (`diffforce simulate {target} --out traj.csv` runs it)")


NO_JAX = ("scenarios",)  # commands that answer without JAX


CACHE_SWITCH, CACHE_DIR, DEBUG = "DIFFFORCE_COMPILATION_CACHE", "DIFFFORCE_CACHE_DIR", "DIFFFORCE_DEBUG"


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


def repair_compilation_cache(folder: Path) -> int:
    """Remove the entries that a process stopped while writing them left behind; their number.

    JAX writes an entry (KEY-cache) and then its access time (KEY-atime). A process killed between
    the two leaves an entry without its time, possibly cut short, and from then on every write to
    the cache fails (eviction reads every entry's time): a cache that only ever misses. Done under
    JAX's own lock on the folder, so no entry being written by another process is touched."""
    import filelock  # what JAX's eviction locks the folder with

    if not folder.is_dir():
        return 0
    removed = 0
    try:
        with filelock.FileLock(folder / ".lockfile", timeout=10):
            for entry in folder.glob("*-cache"):
                if not (folder / (entry.name.removesuffix("-cache") + "-atime")).exists():
                    entry.unlink(missing_ok=True)
                    removed += 1
    except (OSError, filelock.Timeout):  # a cache that cannot be repaired is only a slower start
        pass
    return removed


def _multi_output_fusion(args) -> bool:
    """Whether a sweep gets XLA's multi-output fusion: for the planar arms it computes each batched
    step once instead of once per carried array; a robot's batched program did not finish compiling
    with it in 6 minutes (the Panda press, jaxlib 0.10.2), against 26 s without. An unreadable
    config gets the option; the sweep then reports what is wrong with it."""
    import tomllib

    from diffforce.simulation import catalog
    try:
        with open(args.config, "rb") as file:
            name = tomllib.load(file).get("scenario")
        return not (name in catalog.ROBOTS or str(name).endswith(".toml"))  # a scenario file is a robot's
    except (OSError, ValueError, RecursionError, AttributeError):  # TOMLDecodeError is a ValueError
        return True


def _start_jax(command: str, args=None) -> None:
    """Configure JAX for a command before its backend starts: float64, devices, XLA options, the
    compilation cache."""
    import jax

    from diffforce import runtime
    # float64, as the reference values are; a sweep shards its rows over one CPU device per core.
    # In a process of its own the backend has not started yet; called from a running program
    # (tests, scripts), the devices and options stay as that program set them, without a warning.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        runtime.configure(float64=True, cpu_devices="cores" if command in ("sweep", "explore") else None)
        if command == "sweep" and _multi_output_fusion(args):  # a sweep takes no gradients
            _xla.configure(_xla.NO_GRADIENT_OPTIONS)
    cache = compilation_cache_dir()
    if cache is not None and jax.config.jax_compilation_cache_dir is None:
        repair_compilation_cache(cache)
        jax.config.update("jax_compilation_cache_dir", str(cache))
        # every compile, however short: a command compiles a few programs of 0.1-1 s each
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        jax.config.update("jax_compilation_cache_max_size", 2**30)  # evicts least recently used beyond 1 GiB


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():  # the caller's warning display is restored afterwards
        # warnings about results (a singular configuration, a divergence): one line each
        warnings.showwarning = _one_line_warnings(args.command)
        return _run(args)


CACHE_WRITE = "Error writing persistent compilation cache entry"


def _one_line_warnings(command: str):
    """Warnings as one line each; JAX's failures to write its compilation cache once only (a damaged
    or shared cache folder makes every compile say so; results are unaffected)."""
    said = set()

    def show(message, *_):
        text = str(message)
        if text.startswith(CACHE_WRITE):
            if CACHE_WRITE in said:
                return
            said.add(CACHE_WRITE)
            text += (f" (said once; results are unaffected, compiles are just not kept: remove {compilation_cache_dir()} "
                     f"or set {CACHE_SWITCH}=0)")
        print(f"diffforce {command}: warning: {text}", file=sys.stderr)
    return show


def _run(args) -> int:
    if args.command not in NO_JAX:
        _start_jax(args.command, args)
    try:
        if isinstance(args.run, str):
            from diffforce.cli import commands
            args.run = getattr(commands, args.run)
        with progress.fold_xla_alarms():
            args.run(args)
    except InputError as err:  # the user's mistakes (usage, configs, parameters, folders)
        print(f"diffforce {args.command}: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # the disk, not diffforce: full, read-only, a bad path
        where = f"{err.filename}: " if err.filename else ""
        resume = "; the run then continues with --resume" if args.command in ("tune", "sweep") else ""
        print(f"diffforce {args.command}: error: {where}{err.strerror or err}; {_io.remedy(err)}{resume}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"diffforce {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # not the user's mistake: say so, with the traceback on request
        debug = args.debug or os.environ.get(DEBUG, "").strip().lower() in ("1", "true", "yes", "on")
        if debug:
            import traceback
            traceback.print_exc()
        where = "the traceback above" if debug else f"the traceback that --debug (or {DEBUG}=1) prints"
        print(f"diffforce {args.command}: internal error ({type(err).__name__}: {err}); this is a bug in "
              f"diffforce, please report it with {where}", file=sys.stderr)
        return 1
    return 0

