"""`diffforce identify` and `df.identify`: logs in, the identified arm (and surface) out.

    diffforce identify --robot ROBOT --log FILE [--validate FILE] [--armature 0] [--end-link LINK] --out DIR
    diffforce identify CONFIG.toml --out DIR

Writes DIR/result.json (identified values, standard errors, RMS torque errors of the prior and the
identified model on training and validation data, the poorly excited directions), DIR/model.urdf
(the identified robot), DIR/parameters.toml (the parameters by the names `--set` and scenario files
use) and DIR/torques.png (measured against predicted torque per joint). docs/identify.md.
"""
from pathlib import Path
from typing import Annotated, Literal

import msgspec
import numpy as np
from msgspec import Meta, Struct

from diffforce import _io
from diffforce.errors import InputError, UsageError

# the modules that import JAX are imported where they run: the parser (add_arguments) stays light

Positive = Annotated[float, Meta(gt=0)]


class Surface(Struct, forbid_unknown_fields=True):
    """A contact segment's spring: the log's f_n (or fx, fy, fz along `normal`)."""
    logs: list[str] = []  # default: the arm's logs
    normal: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 1.0])
    threshold: float | None = None  # [N]; default 5 % of the largest force
    method: Literal["output_error", "equation_error"] = "output_error"
    window: Annotated[int, Meta(ge=5)] = 100  # samples per simulated window of the output-error fit
    substeps: Annotated[int, Meta(ge=1)] = 1  # integrator steps per sample (stiff surfaces)
    mu: bool = False  # fit the friction coefficient too (output error; needs fx, fy, fz and sliding)


class Config(Struct, forbid_unknown_fields=True):
    robot: str
    logs: Annotated[list[str], Meta(min_length=1)]
    validate: list[str] = []
    validation_fraction: Annotated[float, Meta(ge=0, lt=1)] = 0.3
    end_link: str | None = None
    columns: dict[str, str] = {}
    gap: Annotated[float, Meta(gt=1)] = 5.0
    window: Positive = 0.04  # [s]
    degree: Annotated[int, Meta(ge=1, le=6)] = 2
    smooth_velocity: bool = True
    links: list[str] | None = None  # default: all
    armature: Annotated[float, Meta(ge=0)] | None = None  # None: identified from 0; 0: off; > 0: identified from it
    payload: bool = False
    slip_speed: Positive = 0.01  # [rad/s]
    friction: Literal["coulomb", "stribeck"] = "coulomb"  # "stribeck": plus the static excess at low speed
    stribeck_speed: Positive | None = None  # [rad/s]; None: identified (arm.stribeck_speed)
    iterations: Annotated[int, Meta(ge=1)] = 100
    prior: dict[str, Positive] = {}  # standard deviations, arm.PRIOR_SCALES
    surface: Surface | None = None


def _robot_path(robot: str) -> Path:
    from diffforce.physics import urdf
    path = Path(robot)
    if path.suffix.lower() == ".urdf" and path.is_file():
        return path
    if path.is_absolute() or path.exists():
        raise InputError(f"robot={robot!r}: not a URDF file (.urdf)")
    return urdf.robot_description(robot)


def identify(robot, logs_=None, validate=(), out=None, *, log=None, end_link=None, armature=None, force=False,
             allow_unexcited=False, **options) -> dict:
    """Identify `robot` (an example-robot-data path or a URDF file) from log files; with `out`, write
    the folder's files (force: replace an identification there). Keyword options are the config's
    keys (docs/identify.md). Returns the result (what result.json holds), plus "arm": the identified
    SpatialArm."""
    files = [log] if log is not None else logs_
    files = [files] if isinstance(files, str | Path) else list(files or [])
    validate = [validate] if isinstance(validate, str | Path) else list(validate)
    raw = dict(robot=str(robot), logs=[str(f) for f in files], validate=[str(f) for f in validate], end_link=end_link,
               armature=armature, **options)
    from diffforce.studies.config.schema import decode
    cfg = decode({k: v for k, v in raw.items() if v is not None}, Config)
    return run(cfg, out, force, allow_unexcited)


# A fit with more than this share of its parameters in directions the data did not excite
# (information < 1: the prior's own) is mostly the prior, not an identification of the robot.
MOSTLY_PRIOR = 0.5
MEMORY_SHARE = 0.5  # the regressors may take at most this share of the machine's memory


def finished(folder: Path, force: bool) -> None:
    """Refuse an --out that holds a finished identification, unless force (`tune` and `sweep`
    refuse a folder that holds their run alike; an identification has no checkpoint to resume)."""
    if not force and (folder / "result.json").exists():
        raise InputError(f"{folder} holds an identification already ({folder / 'result.json'}): pass --force to "
                         "replace it, or choose another --out")


def _fits_in_memory(samples: int, n: int) -> None:
    from diffforce.studies import budget
    need = samples * n * 15 * n * 8 * 2  # the regressor Y (k, n, 15 n) and its products
    if need > MEMORY_SHARE * budget.machine_memory():
        raise InputError(f"logs of {samples:,} samples: the regressor of {n} joints takes about {need / 2**30:.3g} GiB, "
                         f"beyond {MEMORY_SHARE:.0%} of this machine's memory: give a shorter stretch of the log, or every k-th "
                         "sample of it (its motion, not its length, identifies the arm)")


def run(cfg: Config, out=None, force: bool = False, allow_unexcited: bool = False) -> dict:
    from diffforce.identification import arm as arm_fit
    from diffforce.identification import logs, smoothing
    from diffforce.physics import spatial, urdf
    if cfg.surface is not None and cfg.surface.mu and cfg.surface.method == "equation_error":
        raise InputError("surface.mu = true needs surface.method = \"output_error\" (μ is fitted through simulated sliding)")
    folder = _io.output_folder(out) if out is not None else None
    if folder is not None:
        finished(folder, force)
    source = _robot_path(cfg.robot)
    prior = urdf.load(source, end_link=cfg.end_link, slip_speed=cfg.slip_speed,
                      **({} if cfg.stribeck_speed is None else dict(stribeck_speed=cfg.stribeck_speed)))
    n = prior.dof
    training, validation = logs.split(cfg.logs, n, cfg.columns, cfg.validate, cfg.validation_fraction, cfg.gap)
    prepare = lambda segs: smoothing.samples(segs, cfg.window, cfg.degree, cfg.smooth_velocity)
    train, valid = prepare(training), prepare(validation) if validation else None
    if train is None:
        raise InputError(f"logs {', '.join(cfg.logs)}: no segment is longer than the smoothing window "
                         f"({cfg.window} s plus {cfg.degree} samples)")
    _fits_in_memory(len(train["t"]) + (0 if valid is None else len(valid["t"])), n)
    lay = arm_fit.layout(prior, cfg.links, armature=cfg.armature != 0.0, payload=cfg.payload, scales=cfg.prior,
                         armature_prior=cfg.armature, friction=cfg.friction)
    fitted = arm_fit.fit(lay, train["q"], train["dq"], train["ddq"], train["tau"], cfg.iterations,
                         fit_stribeck_speed=cfg.stribeck_speed is None)
    theta, lay = fitted["theta"], fitted["layout"]
    problems = {"training": fitted["problem"]}
    if valid is not None:
        problems["validation"] = arm_fit.Problem(lay, valid["q"], valid["dq"], valid["ddq"], valid["tau"])
    errors = {model: {part: {"rms_tau": (problems[part].rms(th).tolist() if part in problems else None)}
                      for part in ("training", "validation")}
              for model, th in (("prior", lay.theta0), ("identified", theta))}
    identified, _ = arm_fit.arm_of(lay, theta)
    mass_ok, inertia_ok, _ = spatial.consistent_bodies(
        identified.replace(mass=np.asarray(identified.mass), armature=np.asarray(identified.armature),
                           inertia=np.asarray(identified.inertia), payload_mass=np.asarray(identified.payload_mass)))
    result = dict(
        robot=cfg.robot, joints=list(prior.names), links=list(prior.links), identified_links=[prior.links[k] for k in lay.links],
        samples=dict(training=len(train["t"]), validation=0 if valid is None else len(valid["t"]),
                     training_segments=len(train["segments"]), validation_segments=0 if valid is None else len(valid["segments"])),
        noise_tau=fitted["sigma"].tolist(),
        values=fitted["values"], standard_errors=fitted["standard_errors"], covariance=fitted["covariance"],
        prior_values=fitted["prior_values"],
        prior=errors["prior"], identified=errors["identified"],
        consistent=[bool(a and b) for a, b in zip(np.asarray(mass_ok), np.asarray(inertia_ok))],
        poorly_excited=fitted["poorly_excited"], unexcited_directions=fitted["unexcited"],
        iterations=fitted["iterations"], settings=msgspec.to_builtins(cfg))
    if lay.stribeck:
        speed = fitted["stribeck_speed"]
        result["stribeck_speed"] = (dict(value=cfg.stribeck_speed, standard_error=0.0, method="fixed by the config")
                                    if speed is None else dict(speed, method="profile likelihood"))
    if cfg.surface is not None:
        result["surface"] = _surface(cfg, identified, n, fitted["values"])
    if folder is not None and not allow_unexcited and fitted["unexcited"] > MOSTLY_PRIOR * lay.size:
        raise InputError(f"logs {', '.join(cfg.logs)}: {fitted['unexcited']} of the {lay.size} parameters lie in "
                         "directions the logs do not excite (information < 1): the model would be mostly the prior; "
                         "log motion that excites the arm (docs/identify.md), or pass --allow-unexcited to write it")
    if folder is not None:
        _write(folder, source, cfg, result, identified, lay, problems, theta, train, valid)
    result["arm"] = identified
    return result


def _surface(cfg: Config, arm, n: int, values: dict) -> dict:
    from diffforce.identification import logs, smoothing, surface
    files = cfg.surface.logs or cfg.logs
    segs = [s for f in files for s in logs.segments(f, logs.read(f, n, cfg.columns), cfg.gap)]
    data = smoothing.samples(segs, cfg.window, cfg.degree, cfg.smooth_velocity)
    f_n = None if data is None else surface.normal_force(data["force"], cfg.surface.normal)
    if f_n is None:
        raise InputError(f"surface: logs {', '.join(files)} have no force columns (f_n, or fx, fy and fz)")
    start = surface.fit(arm, data["q"], data["dq"], f_n, cfg.surface.normal, cfg.surface.threshold)
    if cfg.surface.method == "equation_error":
        return start
    offsets = [values[f"offset_{j + 1}"] for j in range(n)]
    force = data["force"]
    vector = np.stack([force[k] for k in ("fx", "fy", "fz")], axis=1) if all(k in force for k in ("fx", "fy", "fz")) else None
    fitted = surface.output_error(arm, data["t"], data["q"], data["dq"], data["tau"], f_n, start, cfg.surface.normal,
                                  offsets, cfg.surface.window, cfg.surface.substeps, force=vector, mu=cfg.surface.mu)
    return dict(fitted, normal=start["normal"], contact_samples=start["contact_samples"], threshold=start["threshold"],
                method="output error: the force of the arm simulated under the logged torques", equation_error=start)


def _write(folder, source, cfg, result, arm, lay, problems, theta, train, valid):
    from diffforce.identification import urdf_out
    urdf_out.write(source, folder / "model.urdf", arm, lay.links, cfg.end_link)
    values = result["values"]
    lines = [f"# identified from {', '.join(cfg.logs)}: the arm's parameters by name (diffforce parameters)"]
    for j in range(arm.dof):
        lines.append(f"mass_{j + 1} = {float(arm.mass[j])!r}")
        for key in ("damping", "friction", *(("stribeck",) if lay.stribeck else ()), "armature"):
            lines.append(f"{key}_{j + 1} = {float(getattr(arm, key)[j])!r}")
    if lay.stribeck:
        lines.append(f"stribeck_speed = {float(arm.stribeck_speed)!r}")
    if lay.payload:
        lines += [f"payload = {values['payload_mass']!r}"] + [f"payload_{c} = {values[f'payload_{c}']!r}" for c in "xyz"]
    lines.append("[offsets]  # N m per joint, added to the model's torques (no arm parameter)")
    lines += [f"offset_{j + 1} = {values[f'offset_{j + 1}']!r}" for j in range(arm.dof)]
    if "surface" in result:
        s = result["surface"]
        lines += ["[surface]"] + [f"{k} = {s[k]!r}" for k in ("k_e", "b_e", "offset", "mu") if k in s]
    _io.atomic_write_text(folder / "parameters.toml", "\n".join(lines) + "\n")
    _io.write_json(folder / "result.json", result)
    _figure(folder / "torques.png", lay, problems, theta, train, valid, result)


def _figure(path, lay, problems, theta, train, valid, result):
    """Measured against predicted torque per joint on the first segment of the validation data (or
    of the training data), prior and identified."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    part, data = ("validation", valid) if valid is not None else ("training", train)
    count = data["segments"][0][1]
    problem = problems[part]
    t = data["t"][:count]
    measured = data["tau"][:count]
    prior_tau, ident_tau = (problem.predict(th)[:count] for th in (lay.theta0, theta))
    n = lay.prior.dof
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.7 * n + 0.8), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        ax.plot(t, measured[:, j], color="0.6", lw=1.4, label="measured")
        ax.plot(t, prior_tau[:, j], color="tab:red", lw=0.9, label=f"prior (RMS {result['prior'][part]['rms_tau'][j]:.3g})")
        ax.plot(t, ident_tau[:, j], color="tab:blue", lw=0.9, ls="--",
                label=f"identified (RMS {result['identified'][part]['rms_tau'][j]:.3g})")
        ax.set_ylabel(f"τ{j + 1} [N m]")
        ax.legend(loc="best", fontsize=7, ncol=3, framealpha=0.6)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{lay.prior.name}: measured and predicted joint torques ({part} data, {Path(data['segments'][0][0]).name})",
                 fontsize=10)
    fig.tight_layout()
    _io.save_figure(fig, path, dpi=110)
    plt.close(fig)


def add_arguments(p) -> None:
    """The subcommand's arguments (cli/__init__.py's build_parser)."""
    p.add_argument("config", metavar="CONFIG.toml", nargs="?", help="an identification config (docs/identify.md); "
                   "or give --robot and --log")
    p.add_argument("--robot", help="an example-robot-data path (e.g. panda_description/urdf/panda.urdf) or a URDF file")
    p.add_argument("--log", action="append", help="a log file, CSV or Parquet (repeat for several)")
    p.add_argument("--validate", action="append", help="a log file for validation only (default: the last 30 %% of each log)")
    p.add_argument("--armature", type=float, help="0: no armature (link-side torque logs); > 0: identify it from this "
                   "value (default: identify it from 0)")
    p.add_argument("--end-link", help="the arm's last link where the URDF branches")
    p.add_argument("--out", required=True, help="output folder (result.json, model.urdf, parameters.toml, torques.png)")
    p.add_argument("--force", action="store_true", help="replace an identification that --out holds already")
    p.add_argument("--allow-unexcited", action="store_true", help="write the model even where the logs leave most of "
                   "its parameters at the prior (poorly excited)")
    p.set_defaults(run=command)


def command(args) -> None:
    from diffforce.studies.config import reader
    from diffforce.studies.config.schema import decode
    if args.config is not None:
        if args.robot or args.log or args.validate or args.armature is not None or args.end_link:
            raise UsageError("give a CONFIG.toml or --robot/--log/--validate/--armature/--end-link, not both")
        path = Path(args.config)
        table = reader.load(path)
        cfg = decode(table, Config)
        here = lambda f: str(f if Path(f).is_absolute() else path.parent / f)
        robot = cfg.robot if not cfg.robot.lower().endswith(".urdf") or Path(cfg.robot).is_absolute() or \
            not (path.parent / cfg.robot).is_file() else here(cfg.robot)
        surface_cfg = cfg.surface if cfg.surface is None else msgspec.structs.replace(
            cfg.surface, logs=[here(f) for f in cfg.surface.logs])
        cfg = msgspec.structs.replace(cfg, robot=robot, logs=[here(f) for f in cfg.logs],
                                      validate=[here(f) for f in cfg.validate], surface=surface_cfg)
    else:
        if not args.robot or not args.log:
            raise UsageError("identify needs a CONFIG.toml, or --robot ROBOT and --log FILE")
        raw = dict(robot=args.robot, logs=args.log, validate=args.validate or [], end_link=args.end_link,
                   armature=args.armature)
        cfg = decode({k: v for k, v in raw.items() if v is not None}, Config)
    with _io.owned(args.out) as folder:
        result = run(cfg, folder, args.force, args.allow_unexcited)
    rows = zip(result["prior"]["validation"]["rms_tau"] or result["prior"]["training"]["rms_tau"],
               result["identified"]["validation"]["rms_tau"] or result["identified"]["training"]["rms_tau"])
    part = "validation" if result["samples"]["validation"] else "training"
    print(f"RMS torque error on the {part} data [N m], prior -> identified: "
          + ", ".join(f"{a:.3g} -> {b:.3g}" for a, b in rows))
    weak = result["unexcited_directions"]
    if weak:
        print(f"poorly excited: {weak} direction(s) of the parameters with information < 1 (their values are the "
              "prior's; result.json: poorly_excited): "
              + "; ".join(", ".join(f"{k} {v:+.2f}" for k, v in d["parameters"].items()) for d in
                          result["poorly_excited"] if d["information"] < 1))
    print(f"wrote {folder}/result.json, model.urdf, parameters.toml, torques.png")
