"""What the interactive tuner computes (`diffforce explore`, docs/spec.md §13).

An `Explorer` holds one scenario structure and two compiled programs: `responses` (the current
plant and a family of plants varied along one parameter: the force and position responses, their
step metrics, the arm's pose over time) and `stability` (the poles of the current plant's held
loop and the margin of every plant of the family). Every knob, gain, plant parameter or the
controller's model of it, is a traced argument, so moving one re-runs the compiled programs and
never compiles again. The plants run one after another on each device, split over all devices.

Nothing here knows about the browser: web/explore.py draws what these return.
"""
import dataclasses
import json
import math
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from diffforce.analysis import metrics, stability
from diffforce.control import laws
from diffforce.errors import InputError
from diffforce.fields import Field
from diffforce.physics import spatial, surfaces
from diffforce.physics.arms import CartesianArm
from diffforce.physics.vec import Vec2
from diffforce.simulation.parameters import MODEL_SUFFIX, table, value_of, vary, with_params
from diffforce.simulation.rollout import rollout
from diffforce.simulation.samples import Sample, from_columns
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import system_of
from diffforce.simulation.validation import STABLE_STEP, check, step_rate, valid

FAMILY_SIZE = 8
BUCKETS = 260  # per drawn line (2 samples each, about a pixel of a plot's width): its smallest and largest, so no peak is lost
FRAMES = 121  # poses of the arm over the horizon, scrubbed in the browser without asking the server
SPAN = 100.0  # a log knob spans value/SPAN..value·SPAN
PLANT_DEFAULTS = {"planar": ("k_e", "offset"), "spatial": ("k_e", "offset", "payload")}
# Integrator steps of one rollout the page accepts: every change re-runs the rollout of each plant
# (the current one and the family), so the horizon bounds how soon the page answers. Ten times the
# seed's horizon (10 s at 1 ms): a planar arm's page then answers within a second, a robot's within
# seconds; longer runs belong to `diffforce simulate` or `settling`, which stream to disk.
MAX_STEPS = 100_000


@dataclasses.dataclass(frozen=True)
class Knob:
    """One slider: a parameter of the scenario's table, where it starts, and the slider's range.

    group: "gain", "plant" or "model" (the controller's assumed value of a plant parameter).
    log: the slider moves log10 of the value (positive parameters); else the value itself."""

    field: Field
    group: str
    value: float
    lo: float
    hi: float
    log: bool

    @property
    def name(self) -> str:
        return self.field.name

    def problem(self, value) -> str | None:
        """Why value cannot be this knob's, in words naming the parameter and what is allowed; None if it can."""
        f = self.field
        try:
            v = float(value)
        except (TypeError, ValueError):
            return f"{f.name} = {value!r} is not a number; allowed: {f.allowed}"
        if not math.isfinite(v) or (f.rule is not None and not bool(f.rule.ok(np.float64(v)))):
            return f"{f.name} = {v:g} is not allowed: must be {f.allowed}"
        return None


def _knob(scn: Scenario, field: Field, group: str) -> Knob:
    value = float(value_of(scn, field))
    positive = field.rule is not None and field.rule.text in ("> 0", ">= 0")
    if positive and value > 0:
        return Knob(field, group, value, value / SPAN, value * SPAN, True)
    if positive:  # starts at 0 (an integral switched off, no payload): a linear slider from 0
        return Knob(field, group, value, 0.0, 10.0, False)
    # a length of a robot's cell (a table's offset) moves by centimetres, a planar task's by a fraction of itself
    span = 0.1 if field.unit == "m" and system_of(scn).POSITION_UNIT[0] == "mm" else max(0.5, 0.25 * abs(value))
    return Knob(field, group, value, value - span, value + span, False)


def knobs_of(scn: Scenario, plant: tuple[str, ...]) -> list[Knob]:
    """A knob per gain, per named plant parameter and per model twin of those (NAME_model)."""
    rows = table(scn)
    for name in plant:
        if name not in rows or rows[name].path[0] != "plant":
            plants = [n for n, f in rows.items() if f.path[0] == "plant" and value_of(scn, f) is not None]
            raise InputError(f"--plant: {name!r} is not a plant parameter of {scn.name}; allowed: {', '.join(plants)}")
        if value_of(scn, rows[name]) is None:
            raise InputError(f"--plant: {name!r} is absent from {scn.name} (give it a value with --set {name}=...)")
    knobs = [_knob(scn, rows[f.name], "gain") for f in scn.gains.fields()]
    knobs += [_knob(scn, rows[n], "plant") for n in plant]
    knobs += [_knob(scn, rows[n + MODEL_SUFFIX], "model") for n in plant if n + MODEL_SUFFIX in rows]
    return knobs


class Family(NamedTuple):
    """Plants varied along one plant parameter from the current plant (the model kept)."""

    name: str
    values: np.ndarray


def family_of(scn: Scenario, text: str | None) -> Family:
    """--family NAME=lo:hi[:n] (log-spaced for a positive parameter, else linear); by default k_e
    from a tenth to ten times the scenario's, FAMILY_SIZE plants."""
    rows = table(scn)
    if text is None:
        k_e = float(value_of(scn, rows["k_e"]))
        return Family("k_e", np.geomspace(k_e / 10, k_e * 10, FAMILY_SIZE))
    name, _, span = text.partition("=")
    try:
        parts = [float(p) for p in span.split(":")]
        lo, hi, n = parts[0], parts[1], int(parts[2]) if len(parts) == 3 else FAMILY_SIZE
        if len(parts) not in (2, 3) or not (lo < hi) or not (1 <= n <= 64):
            raise ValueError
    except (ValueError, IndexError):
        raise InputError(f"--family {text!r}: expected NAME=lo:hi or NAME=lo:hi:n with lo < hi and 1 <= n <= 64") from None
    if name not in rows or rows[name].path[0] != "plant":
        raise InputError(f"--family {text!r}: {name!r} is not a plant parameter of {scn.name}")
    field = rows[name]
    for v in (lo, hi):
        if field.rule is not None and not bool(field.rule.ok(np.float64(v))):
            raise InputError(f"--family {text!r}: {name} = {v:g} is not allowed: must be {field.allowed}")
    log = lo > 0 and field.rule is not None and field.rule.text in ("> 0", ">= 0")
    return Family(name, np.geomspace(lo, hi, n) if log else np.linspace(lo, hi, n))


def envelope(t, y, buckets: int = BUCKETS):
    """(t, y) thinned to 2·buckets samples: each bucket's smallest and largest, in time order."""
    n = y.shape[-1]
    width = -(-n // buckets)
    pad = buckets * width - n
    y_ = jnp.concatenate([y, jnp.repeat(y[-1:], pad)]).reshape(buckets, width)
    t_ = jnp.concatenate([t, jnp.repeat(t[-1:], pad)]).reshape(buckets, width)
    i_lo, i_hi = jnp.nanargmin(y_, axis=1), jnp.nanargmax(y_, axis=1)
    first, second = jnp.minimum(i_lo, i_hi), jnp.maximum(i_lo, i_hi)
    pick = lambda a, i: jnp.take_along_axis(a, i[:, None], axis=1)[:, 0]
    return (jnp.stack([pick(t_, first), pick(t_, second)], axis=1).reshape(-1),
            jnp.stack([pick(y_, first), pick(y_, second)], axis=1).reshape(-1))


def diverged_at(traj: Sample) -> jax.Array:
    """The first sample time at which any joint's state is not finite or beyond metrics.DIVERGED;
    inf if never."""
    bad = jnp.zeros(traj.t.shape, bool)
    for x in traj.joint_state():
        bad = bad | ~jnp.isfinite(x) | (jnp.abs(x) >= metrics.DIVERGED)
    return jnp.min(jnp.where(bad, traj.t, jnp.inf))


class View(NamedTuple):
    """How the arm is drawn: planar arms in their own plane; a spatial arm from the side, in the
    vertical plane through its base and its tool's start (horizontal axis `across`)."""

    across: np.ndarray | None


def _view(scn: Scenario) -> View:
    if system_of(scn).NAME == "planar":  # drawn in its own plane
        return View(None)
    (_, _), (_, tip) = spatial.forward_kinematics(scn.plant.arm, scn.q0)
    horizontal = np.array([float(tip[0]), float(tip[1]), 0.0])
    norm = np.linalg.norm(horizontal)
    return View(horizontal / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0]))


def _arm_points(scn: Scenario, view: View, q):
    """(joints + 2, 2) points of the arm drawn at joint positions q: base, joints, tool."""
    arm = scn.plant.arm
    if isinstance(arm, CartesianArm):  # the rail along y, then the slide along x
        return jnp.stack([jnp.zeros(2), jnp.stack([jnp.zeros_like(q[1]), q[1]]), jnp.stack([q[0], q[1]])])
    if view.across is None:
        return jnp.stack([jnp.zeros(2), *[jnp.stack(p) for p in arm.points(Vec2.of(q))]])
    (_, origins), (_, tip) = spatial.forward_kinematics(scn.plant.arm, q)
    pts = jnp.concatenate([jnp.zeros((1, 3)), origins, tip[None]])
    return jnp.stack([pts @ jnp.asarray(view.across), pts[:, 2]], axis=1)


def _surface_line(scn: Scenario, view: View, traj):
    """(k, 2) points of the plant's surface in the drawing's plane, around the tool's path."""
    surface = scn.plant.surface
    if view.across is None and isinstance(surface, surfaces.Plane):
        v = traj["v"]
        s = jnp.stack([jnp.nanmin(v) - 1.0, jnp.nanmax(v) + 1.0])
        tangent = jnp.stack(surface.tangent)
        normal = jnp.stack([tangent[1], -tangent[0]])
        return surface.offset * normal + s[:, None] * tangent
    if view.across is None:  # an ellipse
        phi = jnp.deg2rad(jnp.linspace(-60.0, 60.0, 61))
        return jnp.stack(surface.point(phi), axis=1)
    # a solid's trace in the plane spanned by `across` and z, around the tool's path
    across = jnp.asarray(view.across)
    path = jnp.stack([traj["x"] * across[0] + traj["y"] * across[1], traj["z"]], axis=1)
    return surface.section(across, jnp.nanmean(path, axis=0))


class Responses(NamedTuple):
    """What `Explorer.responses` returns (NumPy): a leading axis over plants, the current plant
    first, then the family.

    lines: {channel key: (t (p, 2·BUCKETS), y (p, 2·BUCKETS))} for v, v_d, f_n, f_d, thinned by
    `envelope`; metrics: {channel: {metric: (p,)}} of metrics.step_metrics on the full samples, and
    largest_error (max |y - y_d| until a divergence) and rms_error (sqrt(ise / duration));
    diverged_at: (p,) [s] (inf: never); valid: (p,) the parameters obey their rules; step_ok: (p,)
    the step-size rule holds; start_depth: (p,) [m] how deep the start is inside the surface;
    frames: (FRAMES,) times [s] and (FRAMES, joints + 2, 2) poses of the current plant's arm;
    surface: (k, 2) the current plant's surface in the drawing's plane."""

    lines: dict
    metrics: dict
    diverged_at: np.ndarray
    valid: np.ndarray
    step_ok: np.ndarray
    start_depth: np.ndarray
    frame_times: np.ndarray
    frames: np.ndarray
    surface: np.ndarray


class Stability(NamedTuple):
    """What `Explorer.stability` returns (NumPy): the poles of the current plant's held loop (s
    for continuous control, z for sampled), its margin (spectral abscissa or radius), the level
    where stability changes, and the margin of each plant of the family."""

    poles: np.ndarray
    margin: float
    level: float
    kind: str
    family_margins: np.ndarray


LINE_KEYS = ("v", "v_d", "f_n", "f_d")
ERROR_KEYS = {"position": ("v", "v_d"), "force": ("f_n", "f_d")}  # channel: response, reference


def _start_depth(s: Scenario):
    return system_of(s).start_depth(s)


class Explorer:
    """One scenario structure and its two compiled programs, for any values of its knobs.

    Arguments:
        scn: the scenario (checked); its values are where the knobs start.
        plant: the plant parameters that get knobs (each with its model twin where it has one).
        family: the plants drawn beside the current one (`family_of`).
        file: the scenario file scn was read from (None for a built-in): what the exports name.
    """

    def __init__(self, scn: Scenario, plant: tuple[str, ...] | None = None, family: Family | None = None,
                 file: str | Path | None = None):
        steps = scn.steps * scn.substeps
        if steps > MAX_STEPS:  # before anything compiles (the checks included): such a page would never answer
            per = f" of {scn.substeps} substeps each ({steps} in all)" if scn.substeps != 1 else ""
            raise InputError(f"--duration={scn.duration:g} s at --dt={float(scn.dt):g} s is {scn.steps} steps{per}; the "
                             f"explorer re-runs them at every change and allows at most {MAX_STEPS}: shorten "
                             "--duration or lengthen --dt")
        self.base = check(scn)
        self.file = None if file is None else Path(file).expanduser().resolve()
        kind = system_of(scn).NAME
        present = [n for n in PLANT_DEFAULTS[kind] if n in table(scn) and value_of(scn, table(scn)[n]) is not None]
        self.knobs = knobs_of(scn, tuple(present) if plant is None else tuple(plant))
        self.family = family_of(scn, None) if family is None else family
        # settling as `diffforce settling` measures it by default: into a 2 % band for set points
        # (stiffness control), the tracking error below 0.01 otherwise
        self.settling_metric = "settling_time" if laws.settling_metric(scn.gains) == "step" else "error_settling_time"
        self.view = _view(scn)
        self.points_per_frame = system_of(scn).dof(scn.plant.arm) + (1 if system_of(scn).NAME == "planar" else 2)  # base, joints, tool
        devices = jax.devices()
        plants = 1 + len(self.family.values)
        self._mesh = Mesh(np.array(devices[:min(len(devices), plants)]), ("plants",))
        self._padded = -(-plants // self._mesh.size) * self._mesh.size
        self._responses = jax.jit(self._responses_program)
        self._stability = jax.jit(self._stability_program)

    @property
    def scenario_ref(self) -> str:
        """How a config names this scenario: a file by its absolute path (a config saved anywhere
        reads it: an absolute path stays itself beside the config), a built-in by its name."""
        return str(self.file) if self.file is not None else self.base.name

    def names_this(self, scenario) -> bool:
        """Whether a config's `scenario` (as `reader.load` gives it: a file's path joined to the
        config's folder) is this one."""
        if self.file is None or not isinstance(scenario, str) or not scenario.endswith(".toml"):
            return self.file is None and scenario == self.base.name
        return Path(scenario).expanduser().resolve() == self.file

    def field_unit(self, name: str) -> str:
        """The unit of a parameter of the scenario's table ("" for a pure number)."""
        field = table(self.base).get(name)
        return field.unit if field is not None else ""

    @property
    def names(self) -> list[str]:
        return [k.name for k in self.knobs]

    def initial(self) -> dict[str, float]:
        return {k.name: k.value for k in self.knobs}

    def problems(self, values: dict) -> dict[str, str]:
        """{knob: what is wrong with its value} for every knob whose value breaks its own rule."""
        unknown = [k for k in values if k not in self.names]
        if unknown:
            raise InputError(f"unknown knob(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(self.names)}")
        by_name = {k.name: k for k in self.knobs}
        return {n: p for n, v in values.items() if (p := by_name[n].problem(v)) is not None}

    def scenario(self, values: dict) -> Scenario:
        """The base scenario with the knobs' values (the model twins as given: `vary`'s fixed rule)."""
        return vary(self.base, values, "fixed")

    def diagnose(self, values: dict) -> str | None:
        """`check`'s message for these values (the step-size rule apart), or None: the slow path,
        taken only where the compiled program flagged the current plant."""
        try:
            check(self.scenario(values), step_size=False)
        except InputError as err:
            return str(err)
        return None

    def flagged(self, r: Responses) -> bool:
        """Whether the compiled program saw the current plant break a rule (a parameter's, or the
        start too deep inside the surface): then `diagnose` says which."""
        limit = system_of(self.base).START_DEPTH
        return not (bool(r.valid[0]) and r.start_depth[0] <= limit)

    def _vector(self, values: dict):
        missing = [n for n in self.names if n not in values]
        full = {**self.initial(), **values} if missing else values
        return jnp.asarray([float(full[n]) for n in self.names], dtype=self.base.dt.dtype)

    def _plants(self, x):
        """Values of the family parameter for each plant: the current plant's first, padded."""
        current = self.scenario(dict(zip(self.names, x)))
        now = value_of(current, table(current)[self.family.name])
        fam = jnp.asarray(self.family.values, x.dtype)
        values = jnp.concatenate([now[None], fam, jnp.repeat(fam[-1:], self._padded - 1 - fam.shape[0])])
        return current, values

    def _over_plants(self, one, current, values):
        """one(scenario) for each plant, split over the devices, one after another on each."""
        per_device = lambda vs: jax.lax.map(lambda v: one(vary(current, {self.family.name: v}, "fixed")), vs)
        spec = PartitionSpec("plants")
        run = jax.shard_map(per_device, mesh=self._mesh, in_specs=spec, out_specs=spec, check_vma=False)
        return run(values)

    def _responses_program(self, x):
        current, values = self._plants(x)
        frame_idx = np.linspace(0, self.base.steps, FRAMES).round().astype(int)

        def one(s):
            traj = rollout(s)
            sampled = from_columns(traj)
            t_div = diverged_at(sampled)
            shown = {k: jnp.where(traj["t"] < t_div, traj[k], jnp.nan) for k in LINE_KEYS}
            lines = {k: envelope(traj["t"], shown[k]) for k in LINE_KEYS}
            m = {ch: metrics.trajectory_metrics(traj, ch) for ch in metrics.CHANNELS}
            for ch, (y, y_d) in ERROR_KEYS.items():  # how far a channel held at (or tracking) its reference is off
                error = jnp.where(traj["t"] < t_div, jnp.abs(traj[y] - traj[y_d]), jnp.nan)
                m[ch] = {**m[ch], "largest_error": jnp.nanmax(error), "rms_error": jnp.sqrt(m[ch]["ise"] / self.base.duration)}
            q = jnp.stack(sampled.q, axis=1)[frame_idx]
            ok = jnp.all(jnp.isfinite(q))
            frames = jax.vmap(lambda qi: _arm_points(s, self.view, qi))(jnp.where(ok, q, jnp.asarray(self.base.q0)))
            return (lines, m, t_div, valid(s), step_rate(s) <= STABLE_STEP[s.integrator], _start_depth(s),
                    frames, _surface_line(s, self.view, traj))

        return self._over_plants(one, current, values)

    def responses(self, values: dict) -> Responses:
        """The responses for the knobs' values (missing ones at their start)."""
        out = jax.device_get(self._responses(self._vector(values)))
        n = 1 + len(self.family.values)
        lines, m, t_div, ok, step_ok, depth, frames, surface = jax.tree.map(lambda a: np.asarray(a)[:n], out)
        times = np.linspace(0, self.base.steps, FRAMES).round() * float(self.base.dt)
        return Responses(lines, m, t_div, ok, step_ok, depth, times, frames[0], surface[0])

    def _stability_program(self, x):
        current, values = self._plants(x)

        def one(s):
            lam = stability.poles(s)
            return lam, stability.margin(s, lam).value
        return self._over_plants(one, current, values)

    def stability(self, values: dict) -> Stability:
        """Poles of the current plant's held loop and the margin of each plant of the family."""
        lam, value = jax.device_get(self._stability(self._vector(values)))
        n = 1 + len(self.family.values)
        kind = stability.MARGIN_KINDS[self.base.control]
        return Stability(np.asarray(lam[0]), float(value[0]), kind.level, kind.name, np.asarray(value[1:n]))

    def gains_text(self, values: dict) -> str:
        """The gains as `--gains` takes them."""
        return ",".join(f"{k.name}={float(values[k.name]):.6g}" for k in self.knobs if k.group == "gain")

    def moved_plant(self, values: dict) -> dict[str, float]:
        """The plant and model knobs to state so that `with_params` gives back these values: each
        plant parameter whose plant or model value moved, with its model twin (which would follow
        the plant's otherwise), and each moved model value."""
        names = {k.name for k in self.knobs}
        moved = {k.name for k in self.knobs if k.group != "gain" and float(values[k.name]) != k.value}
        state = set()
        for name in moved:
            plant = name.removesuffix(MODEL_SUFFIX)
            state |= {name} | ({plant, plant + MODEL_SUFFIX} & names if plant in names else set())
        return {k.name: float(values[k.name]) for k in self.knobs if k.name in state}

    def deployed_files(self, values: dict) -> dict[str, str] | None:
        """{file name: text} the deployed controller of the scenario's law loads with these gains
        (control/deployed: Franka's rosparam file, the ROS 2 parameter files of Mayr's and FZI's
        controllers); None for a law no package deploys."""
        return deployed_export(self.base, {k.name: float(values[k.name]) for k in self.knobs if k.group == "gain"})

    def toml_snippet(self, values: dict) -> str:
        """The knobs as a tuning config takes them: the scenario and its timing, the plant and model
        values that moved in [set] (`moved_plant`), the gains as the tuner's start in [tune.initial]."""
        b = self.base
        lines = [f"scenario = {json.dumps(self.scenario_ref, ensure_ascii=False)}",  # a JSON string is a TOML one
                 f"duration = {b.duration!r}", f"dt = {float(b.dt)!r}", f'control = "{b.control}"']
        lines += [f"delay = {b.delay}"] if b.delay else []
        lines += [f"substeps = {b.substeps}"] if b.substeps != 1 else []
        moved = self.moved_plant(values)
        if moved:
            lines += ["", "[set]", *(f"{name} = {value!r}" for name, value in moved.items())]
        lines += ["", "[tune.initial]", *(f"{k.name} = {float(values[k.name])!r}" for k in self.knobs if k.group == "gain")]
        return "\n".join(lines) + "\n"


def deployed_export(base: Scenario, gains: dict) -> dict[str, str] | None:
    """The deployed controller's parameter files for `gains` on `base` (None: no deployed law)."""
    from diffforce.control import deployed
    return deployed.ros_parameters(with_params(base, **gains))
