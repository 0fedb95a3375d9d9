"""Scenario files (docs/scenarios.md): a robot, its tool, a surface, a controller, a reference and a
horizon, in TOML, read into a `Scenario` and written back from one.

The schema is declared once, as msgspec structs whose fields carry their unit and meaning; the
reference of docs/scenarios.md is generated from it (`format_reference`). msgspec checks types,
ranges, enums and unknown keys and names the key; what needs the robot (joint counts, links, gain
names, the start) is checked here, each fault one line naming the file, the key and its value. The
built-in robot scenarios are such files (src/diffforce/scenarios/), read by the same code.
"""
import dataclasses
import json
import math
import tomllib
from pathlib import Path
from typing import Annotated, Literal, Union

import msgspec
import numpy as np
from msgspec import Meta, Struct

from diffforce import decoding
from diffforce.errors import ConfigError, InputError
from diffforce.modes import CONTROL_TIMINGS, INTEGRATORS

SHIPPED = Path(__file__).resolve().parent.parent / "scenarios"  # the built-in robot scenarios


def _doc(text: str, **meta):
    return Meta(description=text, **meta)


Number = float
Vec2 = Annotated[list[float], Meta(min_length=2, max_length=2)]
Vec3 = Annotated[list[float], Meta(min_length=3, max_length=3)]
Mat3 = Annotated[list[Vec3], Meta(min_length=3, max_length=3)]
Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
PerJoint = Union[float, list[float]]


class Table(Struct, forbid_unknown_fields=True, kw_only=True):
    """A TOML table: unknown keys are errors."""


class Tool(Table, kw_only=True):
    xyz: Annotated[Vec3, _doc("[m] the tool frame's origin in the end link's frame (the flange transform)")] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: Annotated[Vec3 | None, _doc("[rad] the tool frame's roll, pitch, yaw in the end link's frame (URDF's convention)")] = None
    rotation: Annotated[Mat3 | None, _doc("the tool frame's rotation matrix in the end link's frame, instead of rpy")] = None
    length: Annotated[NonNegative, _doc("[m] a probe along the tool frame's z axis; its end is the tool point")] = 0.0
    tip_radius: Annotated[NonNegative, _doc("[m] radius of the probe's spherical tip, centred at the tool point")] = 0.0
    payload: Annotated[NonNegative, _doc("[kg] a point mass held by the tool")] = 0.0
    payload_xyz: Annotated[Vec3, _doc("[m] where the payload is, in the tool frame")] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])


class Pose(Table, kw_only=True):
    xyz: Annotated[Vec3, _doc("[m] position in the world")] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy: Annotated[Vec3 | None, _doc("[rad] roll, pitch, yaw in the world (URDF's convention)")] = None
    rotation: Annotated[Mat3 | None, _doc("rotation matrix in the world, instead of rpy")] = None


class Robot(Table, kw_only=True):
    description: Annotated[str | None, _doc("a URDF inside example-robot-data's robots folder, e.g. "
                                            "\"ur_description/urdf/ur10_robot.urdf\"")] = None
    urdf: Annotated[str | None, _doc("a URDF file, relative to the scenario file (instead of description)")] = None
    end_link: Annotated[str | None, _doc("the link the arm's chain ends at (the flange); needed where the tree branches")] = None
    q0: Annotated[list[float], _doc("[rad or m] joint positions at the start, one per joint of the chain")]
    armature: Annotated[PerJoint, _doc("[kg m² or kg] rotor inertia reflected to the joints: one value or one per joint")] = 0.0
    damping: Annotated[PerJoint | None, _doc("[N m s/rad or N s/m] viscous joint friction, replacing the URDF's "
                                             "<dynamics damping>: one value or one per joint")] = None
    friction: Annotated[PerJoint | None, _doc("[N m or N] Coulomb joint friction, replacing the URDF's <dynamics "
                                              "friction>: one value or one per joint")] = None
    stribeck: Annotated[PerJoint | None, _doc("[N m or N] static friction's excess over the Coulomb level, decaying "
                                              "as exp(-(q̇/stribeck_speed)²): one value or one per joint")] = None
    stribeck_speed: Annotated[Positive, _doc("[rad/s or m/s] the speed over which the Stribeck excess decays")] = 0.1
    gravity: Annotated[Vec3, _doc("[m/s²] gravitational acceleration in the world")] = msgspec.field(default_factory=lambda: [0.0, 0.0, -9.81])
    tool: Annotated[Tool, _doc("the tool on the end link: [robot.tool]")] = msgspec.field(default_factory=Tool)
    base: Annotated[Pose, _doc("the arm's base in the world: [robot.base]")] = msgspec.field(default_factory=Pose)
    start: Annotated[Pose | None, _doc("a start given as a tool pose (xyz, and rpy or rotation: default q0's), solved by "
                                       "inverse kinematics from q0: [robot.start]")] = None


SURFACES = ("table", "plane", "sphere", "cylinder")


class Surface(Table, kw_only=True):
    type: Annotated[Literal[SURFACES], _doc("table (horizontal, material below), plane, sphere or cylinder")]  # type: ignore[valid-type]
    height: Annotated[float | None, _doc("[m] a table's top, world z")] = None
    clearance: Annotated[float | None, _doc("[m] a table or plane placed this far from the tip at the home pose "
                                            "(>= 0: the tip above it), instead of height, offset or point")] = None
    normal: Annotated[Vec3 | None, _doc("a plane's outward normal (out of the material, toward the robot)")] = None
    point: Annotated[Vec3 | None, _doc("[m] a point on a plane, or on a cylinder's axis")] = None
    offset: Annotated[float | None, _doc("[m] a plane's position along its normal: normal·x = offset on it")] = None
    center: Annotated[Vec3 | None, _doc("[m] a sphere's centre")] = None
    axis: Annotated[Vec3 | None, _doc("a cylinder's axis direction")] = None
    radius: Annotated[Positive | None, _doc("[m] a sphere's or cylinder's radius")] = None
    k_e: Annotated[Positive, _doc("[N/m] the surface's stiffness")]
    b_e: Annotated[NonNegative | None, _doc("[N s/m] contact damping, in contact only (default: none)")] = None
    mu: Annotated[NonNegative | None, _doc("Coulomb friction coefficient of the surface (default: none)")] = None
    slip_speed: Annotated[Positive, _doc("[m/s] velocity scale smoothing the friction's sign")] = 1e-3


class Controller(Table, kw_only=True):
    law: Annotated[str, _doc("the control law by name (see the list below)")]
    gains: Annotated[dict[str, PerJoint], _doc("the law's gains: each by its field (a vector field as a list) or by "
                                               "its parameter name (`diffforce parameters` lists them)")]
    model: Annotated[dict[str, float], _doc("the controller's model where it differs from the plant: parameter "
                                            "names without `_model`, e.g. {k_e = 1000}")] = {}
    control: Annotated[Literal[CONTROL_TIMINGS], _doc("continuous (at every integrator stage) or sampled (held over "  # type: ignore[valid-type]
                                                      "each period)")] = "sampled"
    rate: Annotated[Positive | None, _doc("[Hz] the control rate, instead of [horizon] dt")] = None
    delay: Annotated[int, _doc("[periods] delay of the sampled controller", ge=0)] = 0
    substeps: Annotated[int, _doc("integrator steps per control period", ge=1)] = 1


PROFILES = ("constant", "step", "ramp", "table", "signal")
LAWS_OF_TIME = ("smooth", "linear")


class Profile(Table, kw_only=True):
    type: Annotated[Literal[PROFILES], _doc("constant; step (a first-order rise from start to value at rate); "  # type: ignore[valid-type]
                                            "ramp (start to value over time); table (t, values); signal (the "
                                            "closed form every other type becomes)")] = "constant"
    value: Annotated[float, _doc("the final (or constant) value [N or m]")] = 0.0
    start: Annotated[float, _doc("the value at t = 0 (step, ramp)")] = 0.0
    rate: Annotated[Positive, _doc("[1/s] a step's rise rate: start + (value - start)(1 - e^(-rate t))")] = 1.0
    time: Annotated[Positive | None, _doc("[s] a ramp's duration")] = None
    t: Annotated[list[float] | None, _doc("[s] a table's times, increasing")] = None
    values: Annotated[list[float] | None, _doc("a table's values at those times")] = None
    law: Annotated[Literal[LAWS_OF_TIME], _doc("between table points: smooth (5th-order, at rest at each) or linear")] = "linear"  # type: ignore[valid-type]
    offset: Annotated[float, _doc("signal: y = offset + amplitude sin(omega t + phase) + rise (1 - e^(-rate t)) "
                                  "+ Σ knots_i B(t/knot_step - i)")] = 0.0
    amplitude: Annotated[float | None, _doc("signal: the sine's amplitude (default: no sine)")] = None
    omega: Annotated[float, _doc("[rad/s] signal: the sine's frequency")] = 1.0
    phase: Annotated[float, _doc("[rad] signal: the sine's phase")] = 0.0
    rise: Annotated[float | None, _doc("signal: the exponential rise (default: none)")] = None
    knots: Annotated[list[float] | None, _doc("signal: cubic B-spline coefficients (default: none)")] = None
    knot_step: Annotated[Positive, _doc("[s] signal: their spacing")] = 0.1


PATHS = ("hold", "line", "circle", "polyline", "waypoints", "csv", "signals")


class Path2(Table, kw_only=True):
    type: Annotated[Literal[PATHS], _doc("hold; line (to, time); circle (radius, frequency, center); polyline "  # type: ignore[valid-type]
                                         "(points, speed); waypoints (points, times); csv (file of t, x, y); "
                                         "signals (c1, c2 as [reference.force]'s signal type)")] = "hold"
    to: Annotated[Vec2 | None, _doc("[m] a line's end")] = None
    time: Annotated[Positive | None, _doc("[s] a line's duration")] = None
    begin: Annotated[NonNegative, _doc("[s] when a line or polyline starts moving")] = 0.0
    radius: Annotated[Positive | None, _doc("[m] a circle's radius")] = None
    frequency: Annotated[float | None, _doc("[Hz] turns per second of a circle (negative: clockwise)")] = None
    center: Annotated[Vec2 | None, _doc("[m] a circle's centre (default [-radius, 0]: it starts at the origin)")] = None
    points: Annotated[list[Vec2] | None, _doc("[m] polyline or waypoint positions (c1, c2) in the surface frame")] = None
    times: Annotated[list[float] | None, _doc("[s] when each waypoint is reached, increasing")] = None
    speed: Annotated[Positive | None, _doc("[m/s] a polyline's speed along each segment (its mean, with the smooth law)")] = None
    file: Annotated[str | None, _doc("a CSV with the header t,x,y (s, m, m), relative to the scenario file")] = None
    law: Annotated[Literal[LAWS_OF_TIME], _doc("between points: smooth (5th-order, at rest at each point) or "  # type: ignore[valid-type]
                                               "linear (a csv is always linear)")] = "smooth"
    c1: Annotated[Profile | None, _doc("signals: the path along t1")] = None
    c2: Annotated[Profile | None, _doc("signals: the path along t2")] = None


class Reference(Table, kw_only=True):
    force: Annotated[Profile, _doc("the desired normal force f_d [N]: [reference.force]")] = msgspec.field(default_factory=Profile)
    height: Annotated[Profile, _doc("the tip's desired height above the surface h_d [m] (the approach): "
                                    "[reference.height]")] = msgspec.field(default_factory=Profile)
    path: Annotated[Path2, _doc("the tool path in the surface frame, from the origin: [reference.path]")] = \
        msgspec.field(default_factory=Path2)
    home: Annotated[list[float] | None, _doc("[rad or m] the joint positions whose tool pose is the task's origin and "
                                             "orientation and the clearances' reference (default: q0)")] = None
    origin: Annotated[Vec3 | None, _doc("[m] the task frame's origin (default: the tool point at home)")] = None
    frame: Annotated[Mat3 | None, _doc("rows t1, t2, n of the task frame (default: n the surface's normal at the "
                                       "origin, t1 the first world axis not along n, made orthogonal)")] = None
    rpy: Annotated[Vec3 | None, _doc("[rad] the desired tool orientation (default: hold home's)")] = None
    rotation: Annotated[Mat3 | None, _doc("the desired tool orientation as a matrix, instead of rpy")] = None
    posture: Annotated[list[float] | None, _doc("[rad or m] the null-space rest pose and joint PD's set point "
                                                "(default: home)")] = None
    posture_height: Annotated[float | None, _doc("[m] instead of posture: the pose, solved by IK from home, that "
                                                 "puts the tip this high above the surface at the origin")] = None
    knot_step: Annotated[Positive, _doc("[s] spacing of the B-spline that paths, ramps and tables become")] = 0.02


class Horizon(Table, kw_only=True):
    duration: Annotated[Positive, _doc("[s] the horizon, a whole multiple of dt")]
    dt: Annotated[Positive | None, _doc("[s] the sample and control period (or [controller] rate)")] = None
    integrator: Annotated[Literal[INTEGRATORS], _doc("rk4 or semi_implicit_euler")] = "rk4"  # type: ignore[valid-type]


class Sensors(Table, kw_only=True):
    force_noise: Annotated[NonNegative, _doc("[N] standard deviation of the wrist force sensor's white noise, per axis")] = 0.0
    force_bias: Annotated[Vec3, _doc("[N] the wrist force sensor's bias, world axes")] = \
        msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    force_cutoff: Annotated[NonNegative, _doc("[Hz] cut-off of its low-pass (0: none); below the sensor's "
                                                          "Nyquist frequency 1/(2 T_s), T_s = max(dt, 1/force_rate)")] = 0.0
    force_order: Annotated[Literal[1, 2], _doc("order of its low-pass: 1 (first order) or 2 (Butterworth)")] = 1
    force_rate: Annotated[NonNegative, _doc("[Hz] its own sampling rate, held between samples (0: every control "
                                            "period); at most the control rate 1/dt")] = 0.0
    force_delay: Annotated[int, _doc("[periods] how late the controller reads it: at most 1000, shorter "
                                          "than the horizon", ge=0)] = 0
    position_quantum: Annotated[NonNegative, _doc("[rad or m] the joint encoders' resolution (0: none); at most 0.01")] = 0.0
    velocity_cutoff: Annotated[NonNegative, _doc("[Hz] estimate the joint velocities by position differences "
                                                 "through a first-order low-pass at this cut-off (0: the velocity "
                                                 "sensor); below the control rate's Nyquist frequency 1/(2 dt)")] = 0.0
    velocity_noise: Annotated[NonNegative, _doc("[rad/s or m/s] standard deviation of the joint velocity noise")] = 0.0
    velocity_quantum: Annotated[NonNegative, _doc("[rad/s or m/s] quantisation of the joint velocities (0: none)")] = 0.0
    torque_rate: Annotated[NonNegative, _doc("[N m/s or N/s] the actuators' torque-rate limit (0: none)")] = 0.0
    torque_quantum: Annotated[NonNegative, _doc("[N m or N] the drives' torque resolution (0: none)")] = 0.0
    torque_bandwidth: Annotated[NonNegative, _doc("[Hz] the drives' first-order torque bandwidth (0: "
                                                  "instantaneous)")] = 0.0
    torque_noise: Annotated[NonNegative, _doc("[N m or N] standard deviation of the joint torque noise")] = 0.0
    control_jitter: Annotated[NonNegative | None, _doc("[s] largest lateness of a command within its period, "
                                                       "uniform, at most dt (absent: none; 0 keeps it a parameter)")] = None
    seed: Annotated[int, _doc("seed of the noise (a sweep or a tuning batch may range over it)", ge=0)] = 0


class File(Table, kw_only=True):
    name: Annotated[str | None, _doc("the scenario's name (default: the file's)")] = None
    description: Annotated[str, _doc("one line: what the scenario is")] = ""
    robot: Annotated[Robot, _doc("[robot]")]
    surface: Annotated[Surface | None, _doc("[surface]")] = None
    surfaces: Annotated[list[Surface] | None, _doc("[[surfaces]]: the same as one entry (the tip's contact takes "
                                                   "one surface)")] = None
    controller: Annotated[Controller, _doc("[controller]")]
    reference: Annotated[Reference, _doc("[reference]")] = msgspec.field(default_factory=Reference)
    horizon: Annotated[Horizon, _doc("[horizon]")]
    sensors: Annotated[Sensors | None, _doc("[sensors]: what the controller measures and the actuators deliver, as "
                                            "a real robot's (needs [controller] control = \"sampled\"; default ideal)")] = None


# ---------------------------------------------------------------------------------------------
# Laws by name: the gains types of laws.SPATIAL, named from their classes

def _snake(cls) -> str:
    name = cls.__name__.removesuffix("Gains")
    out = "".join(("_" + c.lower()) if c.isupper() and i and not name[i - 1].isupper() else c.lower()
                  for i, c in enumerate(name))
    return out


def laws() -> dict:
    """{law name: gains type} of every spatial law of the registry (control/laws.py)."""
    from diffforce.control import laws as registry
    return {_snake(cls): cls for cls in registry.SPATIAL}


# ---------------------------------------------------------------------------------------------
# Reading

def _fail(where: str, text: str):
    raise ConfigError(f"{where}: {text}")


def read(path) -> File:
    """The decoded file; ConfigError naming the file, the key, its value and the rule."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"scenario file {str(path)!r} does not exist")
    try:
        raw = tomllib.loads(path.read_bytes().decode())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text ({err})") from None
    except RecursionError:
        raise ConfigError(f"{path}: values nest too deeply") from None
    return decode(raw, str(path))


def _non_finite(node, key: str = ""):
    """(key, value) of the first number that is not finite (TOML's inf and nan), or None."""
    if isinstance(node, float) and not math.isfinite(node):
        return key, node
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        found = _non_finite(v, f"{key}[{k}]" if isinstance(k, int) else f"{key}.{k}" if key else k)
        if found:
            return found
    return None


def decode(raw: dict, where: str) -> File:
    # every number a file gives is finite: no key of the format means "unbounded", and an inf or a
    # nan would otherwise surface later under another name (a rate of inf as dt = 0, a gain of nan
    # as a missing gain)
    found = _non_finite(raw)
    if found:
        _fail(where, f"key {found[0]} = {_toml_value(found[1])}: must be a finite number")
    try:
        return decoding.decode(raw, File)
    except ConfigError as err:
        raise ConfigError(f"{where}: {str(err).removeprefix('config: ')}") from None


def load(path, **static):
    """The Scenario of a scenario file; static options (control, delay, substeps, integrator, spring)
    as keywords replace the file's."""
    path = Path(path)
    spec = read(path)
    name = spec.name or (path.stem if path.resolve().parent == SHIPPED else str(path))
    return build(spec, path.resolve().parent, str(path), name, **static)


# A rotation matrix written with 7 digits, or from float32, is one to about 1e-7: accepted, and made
# exactly orthonormal (the nearest rotation), as the writer does before it writes one.
ROTATION_TOL = 1e-6


def nearest_rotation(R) -> np.ndarray:
    """The rotation nearest R (its polar factor, by SVD), in float64; R itself where it is one to
    float64's round-off (a file's matrix then reads back bit for bit)."""
    R = np.asarray(R, np.float64)
    if np.max(np.abs(R.T @ R - np.eye(3))) <= 8 * np.finfo(np.float64).eps and np.linalg.det(R) > 0:
        return R
    u, _, vt = np.linalg.svd(R)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


def _rotation(rpy, matrix, where: str, default=None) -> np.ndarray:
    from diffforce.physics.urdf import _origin
    if rpy is not None and matrix is not None:
        _fail(where, "give rpy or rotation, not both")
    if matrix is not None:
        R = np.asarray(matrix, float)
        if not (np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOL) and np.linalg.det(R) > 0):
            _fail(where, f"rotation = {R.tolist()!r} is not a rotation matrix (RᵀR = 1 within {ROTATION_TOL:g}, det R = 1)")
        return nearest_rotation(R)
    if rpy is not None:
        from types import SimpleNamespace  # an <origin rpy="..."> element: URDF's own convention
        return _origin(SimpleNamespace(get=lambda k: " ".join(map(repr, rpy)) if k == "rpy" else None), where)[:3, :3]
    return default


def _per_joint(value, n: int, key: str, where: str, joints) -> np.ndarray:
    a = np.asarray(value, float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        _fail(where, f"key robot.{key} has {a.size} values: the arm has {n} joints ({', '.join(joints)}); give one value or {n}")
    if not np.all(np.isfinite(a) & (a >= 0)):
        _fail(where, f"key robot.{key} = {a.tolist()!r}: each must be finite and >= 0")
    return a


def _urdf_source(robot: Robot, folder: Path, where: str):
    from diffforce.physics import urdf
    if (robot.description is None) == (robot.urdf is None):
        _fail(where, "[robot] needs exactly one of description (a path inside example-robot-data's robots folder) "
                     "or urdf (a file, relative to the scenario file)")
    if robot.description is not None:
        try:
            return urdf.robot_description(robot.description)
        except InputError as err:
            _fail(where, f"key robot.description = {robot.description!r}: {err}")
    path = (folder / robot.urdf)
    if not path.is_file():
        _fail(where, f"key robot.urdf = {robot.urdf!r}: no such file ({path})")
    return path


def arm_of(robot: Robot, folder: Path, where: str):
    """The SpatialArm of a [robot] table (its q0 not looked at)."""
    from diffforce.physics import urdf
    source = _urdf_source(robot, folder, where)
    tool = np.eye(4)
    tool[:3, :3] = _rotation(robot.tool.rpy, robot.tool.rotation, f"{where}: [robot.tool]", np.eye(3))
    tool[:3, 3] = robot.tool.xyz
    try:
        arm = urdf.load(source, end_link=robot.end_link, tool=tool, armature=None, gravity=tuple(robot.gravity),
                        tool_length=robot.tool.length, tip_radius=robot.tool.tip_radius)
    except InputError as err:
        key = "end_link" if "end_link" in str(err) or "branches" in str(err) else ("urdf" if robot.urdf else "description")
        _fail(where, f"key robot.{key} = {getattr(robot, key)!r}: {err}")
    import jax.numpy as jnp
    n, f = arm.dof, (lambda x: jnp.asarray(np.asarray(x, float)))
    changes = dict(armature=f(_per_joint(robot.armature, n, "armature", where, arm.names)),
                   payload_mass=f(robot.tool.payload), payload_com=f(robot.tool.payload_xyz),
                   stribeck_speed=f(robot.stribeck_speed))
    for key in ("damping", "friction", "stribeck"):
        if getattr(robot, key) is not None:
            changes[key] = f(_per_joint(getattr(robot, key), n, key, where, arm.names))
    base_R = _rotation(robot.base.rpy, robot.base.rotation, f"{where}: [robot.base]", None)
    if base_R is not None or robot.base.xyz != [0.0, 0.0, 0.0]:
        changes.update(base_rotation=f(np.eye(3) if base_R is None else base_R), base_translation=f(robot.base.xyz))
    return arm.replace(**changes)


def _joints(values, n: int, key: str, where: str, arm) -> np.ndarray:
    q = np.asarray(values, float)
    if q.shape != (n,):
        _fail(where, f"key {key} = {list(values)!r} has {q.size} values: the arm {arm.name!r} has {n} joints "
                     f"({', '.join(arm.names)})")
    if not np.all(np.isfinite(q)):
        _fail(where, f"key {key} = {q.tolist()!r}: must be finite")
    lower, upper = np.asarray(arm.lower), np.asarray(arm.upper)
    for i in np.flatnonzero((q < lower - 1e-12) | (q > upper + 1e-12)):
        _fail(where, f"key {key}[{i}] = {q[i]:.6g} is beyond the limits [{lower[i]:.6g}, {upper[i]:.6g}] of joint "
                     f"{arm.names[i]!r}")
    return q


def _ik(arm, q, target, R_d, iterations=100):
    """Damped least-squares IK from q to the tool pose (target, R_d) (the admittance's step)."""
    import jax
    import jax.numpy as jnp

    from diffforce.control import operational
    from diffforce.control.operational import SpatialReference
    from diffforce.control.signals import signal
    from diffforce.physics import contact as contact_lib
    from diffforce.physics import solids
    from diffforce.physics.plant import Plant
    model = Plant(arm, solids.table(0.0), contact_lib.environment(1.0))
    ref = SpatialReference(*(signal(0.0),) * 4, jnp.zeros(3), jnp.eye(3), jnp.asarray(R_d, float), jnp.asarray(q, float))
    step = jax.jit(lambda q: operational._ik_step(model, ref, q, jnp.asarray(target, float)))
    q = jnp.asarray(q, float)
    for _ in range(iterations):
        q = step(q)
    return q


def _surface(s: Surface, where: str, x_home, tip_radius):
    """(solid, contact) of a [surface] table, placed by clearance from the tip at home where asked."""
    import jax.numpy as jnp

    from diffforce.physics import contact as contact_lib
    from diffforce.physics import solids
    key = lambda k: f"key surface.{k} = {getattr(s, k)!r}"
    allowed = {"table": ("height", "clearance"), "plane": ("normal", "point", "offset", "clearance"),
               "sphere": ("center", "radius"), "cylinder": ("point", "axis", "radius")}[s.type]
    for k in ("height", "clearance", "normal", "point", "offset", "center", "axis", "radius"):
        if getattr(s, k) is not None and k not in allowed:
            _fail(where, f"{key(k)}: a {s.type} takes {', '.join(allowed)}")
    if s.clearance is not None and s.clearance < 0:
        _fail(where, f"{key('clearance')} puts the {s.type} {-s.clearance:g} m above the tool tip at the home pose "
                     "(the tip would start inside it): must be >= 0")
    env = contact_lib.environment(s.k_e, s.b_e, s.mu, s.slip_speed)
    unit = lambda v, k: _unit(v, f"{where}: {key(k)}")
    if s.type == "table":
        if (s.height is None) == (s.clearance is None):
            _fail(where, "a table needs exactly one of height [m] or clearance [m]")
        height = s.height if s.clearance is None else float(x_home[2]) - tip_radius - s.clearance
        return solids.table(height), env
    if s.type == "plane":
        if s.normal is None:
            _fail(where, "a plane needs its normal")
        n = unit(s.normal, "normal")
        if sum(v is not None for v in (s.point, s.offset, s.clearance)) != 1:
            _fail(where, "a plane needs exactly one of point, offset or clearance")
        if s.point is not None:
            offset = n @ jnp.asarray(s.point, float)
        elif s.offset is not None:
            offset = jnp.asarray(s.offset, float)
        else:
            offset = jnp.asarray(float(n @ jnp.asarray(x_home)) - tip_radius - s.clearance, float)
        return solids.HalfSpace(n, offset), env
    if s.radius is None:
        _fail(where, f"a {s.type} needs its radius")
    if s.type == "sphere":
        if s.center is None:
            _fail(where, "a sphere needs its center")
        return solids.Sphere(jnp.asarray(s.center, float), jnp.asarray(s.radius, float)), env
    if s.point is None or s.axis is None:
        _fail(where, "a cylinder needs a point on its axis and the axis")
    return solids.Cylinder(jnp.asarray(s.point, float), unit(s.axis, "axis"), jnp.asarray(s.radius, float)), env


def _unit(v, where):
    import jax.numpy as jnp
    n = np.asarray(v, float)
    norm = float(np.linalg.norm(n))
    if not norm > 0 or not np.isfinite(norm):
        raise ConfigError(f"{where}: must be a non-zero direction")
    return jnp.asarray(n if norm == 1.0 else n / norm)


def _task_frame(normal) -> np.ndarray:
    n = np.asarray(normal, float)
    for e in np.eye(3):
        if abs(e @ n) < 0.9:
            t1 = e - (e @ n) * n
            t1 = t1 / np.linalg.norm(t1)
            return np.stack([t1, np.cross(n, t1), n])
    raise AssertionError("no axis off the normal")


# Signals from samples: a smooth or piecewise-linear law through points becomes offset (the final
# value) plus a cubic B-spline interpolating the rest at the knots, zero after the last point, so
# that the laws get y, ẏ and ÿ in closed form (control/signals.py).
MAX_KNOTS = 200_000


def _law(times, values, law: str):
    """y(t) (vectorised) through (times, values), holding the ends; smooth: 10τ³ - 15τ⁴ + 6τ⁵."""
    times, values = np.asarray(times, float), np.asarray(values, float)

    def y(t):
        t = np.asarray(t, float)
        k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
        tau = np.clip((t - times[k]) / (times[k + 1] - times[k]), 0.0, 1.0)
        s = tau if law == "linear" else tau**3 * (10 - 15 * tau + 6 * tau**2)
        return values[k] + s * (values[k + 1] - values[k])
    return y


def _spline_signal(times, values, law: str, h: float, where: str):
    from scipy.linalg import solve_banded

    from diffforce.control.signals import signal
    end = float(times[-1])
    n = int(math.ceil(end / h)) + 3
    if n > MAX_KNOTS:
        _fail(where, f"the profile lasts {end:g} s: {n:,} knots at knot_step {h:g} s, at most {MAX_KNOTS:,}; raise "
                     "[reference] knot_step")
    final = float(values[-1])
    target = _law(times, values, law)(np.arange(n) * h) - final if len(times) > 1 else np.zeros(n)
    bands = np.zeros((3, n))
    bands[0, 1:], bands[1], bands[2, :-1] = 1 / 6, 4 / 6, 1 / 6
    knots = solve_banded((1, 1), bands, target)
    return signal(final, knots=knots, knot_step=h)


def _increasing(times, key, where):
    t = np.asarray(times, float)
    if t.size and (not np.all(np.isfinite(t)) or np.any(t < 0)):
        _fail(where, f"key {key} = {t.tolist()!r}: times must be finite and >= 0 s")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0])
        _fail(where, f"key {key} = {t.tolist()!r}: times must increase ({key}[{i + 1}] = {t[i + 1]:g} s follows "
                     f"{t[i]:g} s)")
    return t


def _profile(p: Profile, key: str, where: str, h: float):
    from diffforce.control.signals import signal
    if p.type == "constant":
        return signal(p.value)
    if p.type == "step":
        return signal(p.start, rise=p.value - p.start, rate=p.rate)
    if p.type == "signal":
        return signal(p.offset, p.amplitude, p.omega, p.phase, p.rise, p.rate, p.knots, p.knot_step)
    if p.type == "ramp":
        if p.time is None:
            _fail(where, f"key {key}.time: a ramp needs its duration [s]")
        return _spline_signal([0.0, p.time], [p.start, p.value], "linear", h, where)
    if p.t is None or p.values is None or len(p.t) != len(p.values) or len(p.t) < 1:
        _fail(where, f"key {key}: a table needs t and values of the same length (at least 1)")
    t = _increasing(p.t, f"{key}.t", where)
    v = np.asarray(p.values, float)
    if t[0] > 0:
        t, v = np.concatenate([[0.0], t]), np.concatenate([[v[0]], v])
    return _spline_signal(t, v, p.law, h, where)


def _csv_points(file: str, folder: Path, where: str):
    path = folder / file
    if not path.is_file():
        _fail(where, f"key reference.path.file = {file!r}: no such file ({path})")
    import csv
    with open(path, newline="") as handle:
        rows = list(csv.reader(handle))
    header = [c.strip() for c in rows[0]] if rows else []
    if header != ["t", "x", "y"]:
        _fail(where, f"key reference.path.file = {file!r}: its columns are {header!r}; must be t, x, y (s, m, m) "
                     "with that header")
    data = []
    for line, row in enumerate(rows[1:], start=2):  # the file's line numbers, the header being line 1
        if not row:
            continue
        try:
            values = [float(c) for c in row]
        except ValueError:
            values = []
        if len(values) != 3 or not all(map(math.isfinite, values)):
            _fail(where, f"key reference.path.file = {file!r}: line {line} is {','.join(row)!r}; every row below the "
                         "header must be three finite numbers t, x, y (s, m, m)")
        data.append(values)
    if len(data) < 2:
        _fail(where, f"key reference.path.file = {file!r} has {len(data)} row(s) of t, x, y: a path needs at least two "
                     "(for a tool that holds its place, give [reference.path] type = \"hold\")")
    data = np.asarray(data, float)
    return data[:, 0], data[:, 1:]


def _path(p: Path2, where: str, h: float, folder: Path):
    """(c1, c2) signals of [reference.path]."""
    from diffforce.control.signals import signal
    key = "reference.path"
    if p.type == "hold":
        return signal(0.0), signal(0.0)
    if p.type == "signals":
        if p.c1 is None or p.c2 is None:
            _fail(where, f"key {key}: signals needs c1 and c2")
        return _profile(p.c1, f"{key}.c1", where, h), _profile(p.c2, f"{key}.c2", where, h)
    if p.type == "circle":
        if p.radius is None or p.frequency is None:
            _fail(where, f"key {key}: a circle needs radius [m] and frequency [Hz]")
        cx, cy = p.center if p.center is not None else (-p.radius, 0.0)
        w = 2 * math.pi * p.frequency
        phase = math.atan2(-cy, -cx)
        return (signal(cx, amplitude=p.radius, omega=w, phase=phase + math.pi / 2),
                signal(cy, amplitude=p.radius, omega=w, phase=phase))
    law = p.law
    if p.type == "line":
        if p.to is None or p.time is None:
            _fail(where, f"key {key}: a line needs to [m, m] and time [s]")
        times, points = [p.begin, p.begin + p.time], [[0.0, 0.0], p.to]
    elif p.type == "polyline":
        if not p.points or p.speed is None:
            _fail(where, f"key {key}: a polyline needs points and speed [m/s]")
        points = [[0.0, 0.0], *p.points]
        lengths = np.linalg.norm(np.diff(np.asarray(points, float), axis=0), axis=1)
        if np.any(lengths == 0):
            _fail(where, f"key {key}.points = {p.points!r}: two consecutive points coincide")
        times = list(p.begin + np.concatenate([[0.0], np.cumsum(lengths / p.speed)]))
    elif p.type == "waypoints":
        if not p.points or p.times is None or len(p.points) != len(p.times):
            _fail(where, f"key {key}: waypoints need points and times of the same length")
        times, points = list(_increasing(p.times, f"{key}.times", where)), p.points
        if times[0] > 0:
            times, points = [0.0, *times], [[0.0, 0.0], *points]
    else:  # csv
        if p.file is None:
            _fail(where, f"key {key}: a csv path needs file")
        t, xy = _csv_points(p.file, folder, where)
        times, points = list(_increasing(t, f"{key}.file's t", where)), xy.tolist()
        law = "linear"  # samples of a recorded path: straight between them
        if times[0] > 0:
            times, points = [0.0, *times], [[0.0, 0.0], *points]
    pts = np.asarray(points, float)
    if len(times) < 2:
        return signal(float(pts[0, 0])), signal(float(pts[0, 1]))
    return tuple(_spline_signal(times, pts[:, k], law, h, where) for k in (0, 1))


def build(spec: File, folder: Path, where: str, name: str, **static):
    """The Scenario of a decoded file; folder: where its relative paths start."""
    import jax.numpy as jnp

    from diffforce.control.controllers import Model
    from diffforce.control.operational import SpatialReference
    from diffforce.physics.plant import Plant
    from diffforce.simulation.parameters import with_params
    from diffforce.simulation.scenario import Scenario, steps_for

    robot = spec.robot
    arm = arm_of(robot, folder, where)
    n = arm.dof
    q0 = _joints(robot.q0, n, "robot.q0", where, arm)
    if robot.start is not None:
        R0, _ = _tool_pose()(arm, jnp.asarray(q0))
        R_d = _rotation(robot.start.rpy, robot.start.rotation, f"{where}: [robot.start]", np.asarray(R0))
        q0 = np.asarray(_ik(arm, q0, robot.start.xyz, R_d))
        R, x = _tool_pose()(arm, jnp.asarray(q0))
        miss = float(np.linalg.norm(np.asarray(x) - robot.start.xyz))
        if miss > 1e-4:
            _fail(where, f"key robot.start.xyz = {robot.start.xyz!r}: the arm cannot reach it from q0 (inverse kinematics "
                         f"ends {miss:.3g} m away)")
        q0 = _joints(q0, n, "robot.start (solved q0)", where, arm)
    ref_spec = spec.reference
    home = q0 if ref_spec.home is None else _joints(ref_spec.home, n, "reference.home", where, arm)
    R_home, x_home = _tool_pose()(arm, jnp.asarray(home, float))

    surfaces = [spec.surface] if spec.surface is not None else []
    surfaces += spec.surfaces or []
    if len(surfaces) != 1:
        _fail(where, f"{'no surface' if not surfaces else f'{len(surfaces)} surfaces'}: a scenario has one surface, "
                     "as [surface] or one [[surfaces]] entry (the tip's contact model takes one)")
    solid, env = _surface(surfaces[0], where, x_home, arm.tip_radius)

    origin = x_home if ref_spec.origin is None else jnp.asarray(ref_spec.origin, float)
    if ref_spec.frame is not None:
        frame = np.asarray(ref_spec.frame, float)
        if not np.allclose(frame @ frame.T, np.eye(3), atol=1e-9):
            _fail(where, f"key reference.frame = {frame.tolist()!r}: its rows t1, t2, n must be orthonormal")
    else:
        frame = _task_frame(np.asarray(solid.outward(origin)))
    rotation = _rotation(ref_spec.rpy, ref_spec.rotation, f"{where}: [reference]", R_home)
    h = ref_spec.knot_step
    c1, c2 = _path(ref_spec.path, where, h, folder)
    ref = SpatialReference(c1, c2, _profile(ref_spec.height, "reference.height", where, h),
                           _profile(ref_spec.force, "reference.force", where, h), origin,
                           jnp.asarray(frame, float), jnp.asarray(rotation, float), jnp.asarray(home, float))
    plant = Plant(arm, solid, env)
    if ref_spec.posture is not None and ref_spec.posture_height is not None:
        _fail(where, "[reference] takes posture or posture_height, not both")
    if ref_spec.posture is not None:
        ref = ref._replace(posture=jnp.asarray(_joints(ref_spec.posture, n, "reference.posture", where, arm), float))
    elif ref_spec.posture_height is not None:
        from diffforce.control import operational
        target = operational.task_point(plant, ref, 0.0, 0.0, ref_spec.posture_height)
        posture = _ik(arm, home, target, ref.rotation)
        ref = ref._replace(posture=jnp.asarray(_joints(posture, n, "reference.posture_height (solved)", where, arm)))

    gains = _gains(spec.controller, n, where)
    horizon = spec.horizon
    if (horizon.dt is None) == (spec.controller.rate is None):
        _fail(where, "give the period as exactly one of [horizon] dt [s] or [controller] rate [Hz]")
    dt = horizon.dt if horizon.dt is not None else 1.0 / spec.controller.rate
    ctl = spec.controller
    options = dict(control=ctl.control, delay=ctl.delay, substeps=ctl.substeps, integrator=horizon.integrator)
    options.update(static)
    try:
        steps = steps_for(horizon.duration, dt)
    except InputError as err:
        _fail(where, f"[horizon]: {err}")
    q0 = jnp.asarray(q0, float)
    scn = Scenario(plant=plant, gains=gains, model=Model(*plant), reference=ref, q0=q0, dq0=jnp.zeros_like(q0),
                   dt=jnp.asarray(dt, float), steps=steps, name=name, **options)
    if spec.sensors is not None:
        from diffforce.physics import sensors
        if scn.control != "sampled":
            _fail(where, "[sensors] needs [controller] control = \"sampled\" (a sensor is read once per control period)")
        scn = scn.replace(sensors=sensors.sensors(**msgspec.structs.asdict(spec.sensors)))
    if ctl.model:
        try:
            scn = with_params(scn, **{f"{k}_model": v for k, v in ctl.model.items()})
        except InputError as err:
            _fail(where, f"[controller.model]: {err}".replace("_model'", "'"))
    _start_checks(scn, spec, where)
    resolved = msgspec.structs.replace(robot, q0=list(map(float, q0)), start=None,
                                       urdf=None if robot.urdf is None else str((folder / robot.urdf).resolve()))
    # the file's own words travel with its robot, so that to_file writes them back
    return scn.replace(source=msgspec.json.encode({"robot": resolved, "description": spec.description}).decode())


def _gains(ctl: Controller, n: int, where: str):
    import jax.numpy as jnp
    registry = laws()
    if ctl.law not in registry:
        _fail(where, f"key controller.law = {ctl.law!r}: unknown; allowed: {', '.join(registry)}")
    cls = registry[ctl.law]
    probe = cls(*(np.zeros(n) for _ in cls._fields)).fields()  # the parameter rows and their shapes
    shapes = {f: () for f in cls._fields}
    for row in probe:
        if len(row.path) > 1:
            shapes[row.path[0]] = (max(shapes[row.path[0]] and shapes[row.path[0]][0] or 0, row.path[1] + 1),)
    values = {f: None for f in cls._fields}
    by_row = {row.name: row for row in probe}
    allowed = [*cls._fields, *(r for r in by_row if r not in cls._fields)]
    for key, value in ctl.gains.items():
        if key in shapes:
            v = np.asarray(value, float)
            if v.ndim == 0 and shapes[key]:
                v = np.full(shapes[key], float(v))
            if v.shape != shapes[key]:
                _fail(where, f"key controller.gains.{key} = {value!r}: {ctl.law} takes {'one number' if not shapes[key] else f'{shapes[key][0]} numbers'}")
            values[key] = v
    for key, value in ctl.gains.items():
        if key in shapes:
            continue
        if key not in by_row:
            _fail(where, f"key controller.gains.{key}: unknown gain of {ctl.law}; allowed: {', '.join(allowed)}")
        if isinstance(value, list):
            _fail(where, f"key controller.gains.{key} = {value!r}: one number")
        field, *index = by_row[key].path
        if values[field] is None:
            values[field] = np.full(shapes[field], np.nan)
        if index:
            values[field][index[0]] = value
        else:
            values[field] = np.asarray(value, float)
    for field, v in values.items():
        if v is None and field in cls._field_defaults:  # an optional gain (e.g. f_gate) left at its default
            values[field] = np.asarray(cls._field_defaults[field], float)
            continue
        if v is None or np.any(np.isnan(v)):
            missing = [r.name for r in probe if r.path[0] == field and (v is None or np.isnan(v[r.path[1:]]).any())]
            _fail(where, f"[controller.gains]: {ctl.law} needs {field} ({', '.join(missing)}); allowed: {', '.join(allowed)}")
    return cls(*(jnp.asarray(values[f], float) for f in cls._fields))


# Start checks on the file's robot and task, before any compile (each names its key)
def _reach(arm) -> tuple[np.ndarray, float]:
    """(the first joint's position in the world, an upper bound of the tool point's distance from it)."""
    import jax.numpy as jnp

    (_, p), _ = _forward_kinematics()(arm, jnp.zeros(arm.dof))
    shoulder = np.asarray(p[0])
    links = np.linalg.norm(np.asarray(arm.placement_translation)[1:], axis=1).sum()
    prismatic = sum(max(abs(float(lo)), abs(float(hi))) if np.isfinite(lo) and np.isfinite(hi) else np.inf  # unbounded
                    for lo, hi, slides in zip(np.asarray(arm.lower), np.asarray(arm.upper), arm.prismatic) if slides)
    tool = float(np.linalg.norm(np.asarray(arm.tool_translation))) + float(arm.tool_length) + float(arm.tip_radius)
    return shoulder, float(links + prismatic + tool)


@__import__("functools").cache
def _forward_kinematics():
    import jax

    from diffforce.physics import spatial
    return jax.jit(spatial.forward_kinematics)


@__import__("functools").cache
def _tool_pose():
    import jax

    from diffforce.physics import spatial
    return jax.jit(spatial.tool_pose)  # one program per arm: eager, each of its operations compiles on its own


@__import__("functools").cache
def _gravity():
    import jax

    from diffforce.physics import spatial
    return jax.jit(spatial.gravity)  # compiled once per arm: eager, its scan compiles on every call


def _start_checks(scn, spec: File, where: str) -> None:
    import jax
    import jax.numpy as jnp

    from diffforce.simulation.validation import check
    arm = scn.plant.arm
    shoulder, reach = _reach(arm)
    depth = float(scn.plant.surface.depth(jnp.asarray(shoulder)))
    if depth < -reach:  # the surface is further from the shoulder than the arm reaches
        _fail(where, f"[surface]: the surface is {-depth:.3g} m from the arm's first joint, beyond its reach of "
                     f"{reach:.3g} m")
    ref = scn.reference
    t = np.linspace(0.0, scn.duration, min(scn.steps + 1, 2001))
    c1, c2 = (np.asarray(jax.vmap(sig)(jnp.asarray(t))) for sig in (ref.position, ref.lateral))
    points = np.asarray(ref.origin)[None] + c1[:, None] * np.asarray(ref.frame[0]) + c2[:, None] * np.asarray(ref.frame[1])
    far = np.linalg.norm(points - shoulder, axis=1)
    beyond = far > reach * (1 + 1e-9) + 1e-12  # on the reach's sphere is within it (a stretched arm's own pose)
    if np.any(beyond):
        k = int(np.argmax(beyond))
        _fail(where, f"[reference.path]: at t = {t[k]:.4g} s the path is at (c1, c2) = ({c1[k]:.4g}, {c2[k]:.4g}) m, "
                     f"{far[k]:.3g} m from the arm's first joint, beyond its reach of {reach:.3g} m")
    gravity = np.abs(np.asarray(_gravity()(arm, scn.q0)))
    limit = np.asarray(arm.effort_limit)
    over = np.flatnonzero(gravity > limit)
    if over.size:
        i = int(over[0])
        _fail(where, f"key robot.q0: the gravity load alone at q0 needs {gravity[i]:.4g} N m at joint {arm.names[i]!r}, "
                     f"beyond its effort limit of {limit[i]:.4g} (check [robot.tool] payload and the arm's pose)")
    try:
        check(scn, step_size=False)
    except InputError as err:
        text = str(err)
        sensed = Sensors.__struct_fields__  # the [sensors] keys
        key = ("robot.q0" if text.startswith("q0") else "[sensors]" if text.startswith(tuple(sensed))
               else "[controller]" if text.startswith("delay=") else "[controller.gains]" if "gain" in text
               else "the scenario")
        _fail(where, f"{key}: {text}")


# ---------------------------------------------------------------------------------------------
# Writing

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if np.isfinite(v) else ("nan" if np.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict, prefix: str = "") -> str:
    """TOML text of a dict of plain values and tables (dicts of dicts become [tables])."""
    lines, tables = [], []
    for key, value in doc.items():
        if value is None:
            continue
        if isinstance(value, dict) and (not value or any(isinstance(x, dict) for x in value.values())
                                        or prefix == "" or key not in ("gains", "model")):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    text = "\n".join(lines) + ("\n" if lines else "")
    for key, value in tables:
        name = f"{prefix}.{key}" if prefix else key
        text += f"\n[{name}]\n" + dumps(value, name).lstrip("\n")
    return text


def _floats(x):
    a = np.asarray(x, float)
    return float(a) if a.ndim == 0 else a.tolist()


def _signal_table(sig) -> dict:
    out = {"type": "signal", "offset": _floats(sig.offset)}
    if sig.amplitude is not None:
        out.update(amplitude=_floats(sig.amplitude), omega=_floats(sig.omega), phase=_floats(sig.phase))
    if sig.rise is not None:
        out.update(rise=_floats(sig.rise), rate=_floats(sig.rate))
    if sig.knots is not None:
        out.update(knots=_floats(sig.knots), knot_step=_floats(sig.knot_step))
    return out


def document(scn, robot: dict | None = None, description: str | None = None) -> dict:
    """The file of a spatial Scenario as a dict, every value explicit (its arrays as they are)."""
    from diffforce.physics import solids
    from diffforce.simulation import spatial_system
    from diffforce.simulation.parameters import table, value_of
    from diffforce.simulation.system import system_of
    if system_of(scn) is not spatial_system:
        raise InputError(f"scenario {scn.name!r} is a planar arm's: only robot (URDF) scenarios are written as files")
    if robot is None:
        if scn.source is None:
            raise InputError(f"scenario {scn.name!r} was not read from a scenario file: pass robot={{'description' or "
                             "'urdf': ..., 'end_link': ...}} to say which URDF its arm is")
        robot = json.loads(scn.source)["robot"]
    arm = scn.plant.arm
    robot = {k: v for k, v in robot.items() if v is not None and k not in ("start", "q0", "base")}
    tool = dict(robot.get("tool", {}))
    tool.update(length=_floats(arm.tool_length), tip_radius=_floats(arm.tip_radius), payload=_floats(arm.payload_mass),
                payload_xyz=_floats(arm.payload_com))
    robot.update(q0=_floats(scn.q0), armature=_floats(arm.armature), damping=_floats(arm.damping),
                 friction=_floats(arm.friction), stribeck=_floats(arm.stribeck),
                 stribeck_speed=_floats(arm.stribeck_speed), gravity=_floats(arm.gravity), tool=tool,
                 base={"xyz": _floats(arm.base_translation), "rotation": _floats(nearest_rotation(arm.base_rotation))})
    s, env = scn.plant.surface, scn.plant.contact
    if isinstance(s, solids.HalfSpace):
        normal = _floats(s.normal)
        surface = ({"type": "table", "height": _floats(s.offset)} if normal == [0.0, 0.0, 1.0]
                   else {"type": "plane", "normal": normal, "offset": _floats(s.offset)})
    elif isinstance(s, solids.Sphere):
        surface = {"type": "sphere", "center": _floats(s.center), "radius": _floats(s.radius)}
    else:
        surface = {"type": "cylinder", "point": _floats(s.point), "axis": _floats(s.axis), "radius": _floats(s.radius)}
    surface.update(k_e=_floats(env.k_e), b_e=None if env.damping is None else _floats(env.damping),
                   mu=None if env.friction is None else _floats(env.friction), slip_speed=_floats(env.slip_speed))
    names = {cls: name for name, cls in laws().items()}
    rows = table(scn)
    model = {}
    for key, row in rows.items():
        if row.path[0] == "model":
            twin = key.removesuffix("_model")
            mine, theirs = value_of(scn, row), value_of(scn, rows[twin]) if twin in rows else None
            if mine is not None and (theirs is None or not np.array_equal(np.asarray(mine), np.asarray(theirs))):
                model[twin] = _floats(mine)
    ref = scn.reference
    controller = {"law": names[type(scn.gains)], "gains": {f: _floats(v) for f, v in zip(scn.gains._fields, scn.gains)},
                  "model": model or None, "control": scn.control, "delay": scn.delay, "substeps": scn.substeps}
    reference = {"origin": _floats(ref.origin), "frame": _floats(ref.frame), "rotation": _floats(nearest_rotation(ref.rotation)),
                 "posture": _floats(ref.posture), "home": _floats(scn.q0),
                 "force": _signal_table(ref.force), "height": _signal_table(ref.height),
                 "path": {"type": "signals", "c1": _signal_table(ref.position), "c2": _signal_table(ref.lateral)}}
    if description is None:
        from diffforce.simulation.catalog import ALL
        description = json.loads(scn.source)["description"] if scn.source is not None else ALL.get(scn.name, "")
    doc = {"name": scn.name, "description": description, "robot": robot, "surface": surface, "controller": controller,
           "reference": reference,
           "horizon": {"duration": scn.duration, "dt": _floats(scn.dt), "integrator": scn.integrator}}
    if scn.sensors is not None:
        sn = scn.sensors
        levels = [f.name for f in dataclasses.fields(sn) if f.name not in ("seed", "force_delay", "force_order")]
        doc["sensors"] = {k: _floats(getattr(sn, k)) for k in levels if getattr(sn, k) is not None}
        doc["sensors"].update(force_delay=sn.force_delay, force_order=sn.force_order, seed=int(sn.seed))
    return doc


def to_file(scn, path, robot: dict | None = None, description: str | None = None) -> Path:
    """Write a spatial Scenario as a scenario file that reads back to the same arrays (checked here:
    what a file cannot say, such as a changed inertia tensor, is an InputError naming it)."""
    import jax

    from diffforce import _io
    path = Path(path)
    doc = document(scn, robot, description)
    if doc["robot"].get("urdf"):
        import os
        doc["robot"]["urdf"] = os.path.relpath(doc["robot"]["urdf"], path.resolve().parent)
    text = dumps(doc)
    spec = decode(tomllib.loads(text), str(path))
    again = build(spec, path.resolve().parent, str(path), scn.name, spring=scn.spring)
    flat, tree = jax.tree_util.tree_flatten_with_path(scn.replace(source=None))
    flat2, tree2 = jax.tree_util.tree_flatten_with_path(again.replace(source=None))
    if tree != tree2:
        raise InputError(f"scenario {scn.name!r} cannot be written as a file: its structure ({tree}) is not one a file describes")
    for (where, a), (_, b) in zip(flat, flat2):
        a, b = np.asarray(a), np.asarray(b)
        # the same to the arrays' own round-off (a float32 rotation is written as its nearest rotation)
        eps = 4 * np.finfo(a.dtype).eps if np.issubdtype(a.dtype, np.floating) else 0
        if a.shape != b.shape or not np.allclose(a, b, rtol=eps, atol=eps, equal_nan=True):
            raise InputError(f"scenario {scn.name!r} cannot be written as a file: its {jax.tree_util.keystr(where)} "
                             "differs from what the file's robot and keys give")
    _io.atomic_write_text(path, text)
    return path


# ---------------------------------------------------------------------------------------------
# The built-in robot scenarios, and the format's reference for docs/scenarios.md

def shipped(name: str) -> Path:
    return SHIPPED / f"{name}.toml"


def is_file_name(name) -> bool:
    return isinstance(name, (str, Path)) and str(name).endswith(".toml")


def format_reference() -> str:
    """Markdown tables of every key of the format, generated from the schema."""
    info = msgspec.inspect.type_info(File)
    out = []

    def walk(struct_info, title):
        rows, nested = [], []
        for f in struct_info.fields:
            t = f.type
            inner = getattr(t, "type", None)
            doc = (getattr(t, "extra_json_schema", None) or {}).get("description", "")
            core = inner if inner is not None else t
            sub = _struct_in(core)
            if sub is not None and f.name not in ("c1", "c2"):
                nested.append((f.name, sub, doc))
                continue
            default = "required" if f.required else _shown(f.default if f.default is not msgspec.NODEFAULT else
                                                           (f.default_factory() if f.default_factory is not msgspec.NODEFAULT else None))
            rows.append(f"| `{f.name}` | {_type_name(core)} | {default} | {doc} |")
        if rows:
            out.append(f"### {title}\n\n| key | type | default | meaning |\n|---|---|---|---|\n" + "\n".join(rows) + "\n")
        for name, sub, _doc in nested:
            walk(sub, f"[{title.strip('[]')}.{name}]" if title != "top level" else f"[{name}]")

    walk(info, "top level")
    lines = "\n".join(f"- `{name}`: {cls.__name__} ({(cls.__doc__ or '').strip().splitlines()[0]})" for name, cls in laws().items())
    out.append("### Laws (`[controller] law`)\n\n" + lines + "\n")
    return "\n".join(out)


def _struct_in(t):
    if isinstance(t, msgspec.inspect.StructType):
        return t
    for sub in getattr(t, "types", ()):
        if isinstance(sub, msgspec.inspect.StructType):
            return sub
    if isinstance(t, msgspec.inspect.ListType) and isinstance(t.item_type, msgspec.inspect.StructType):
        return t.item_type
    return None


def _type_name(t) -> str:
    I = msgspec.inspect
    if isinstance(t, I.Metadata):
        return _type_name(t.type)
    if isinstance(t, I.UnionType):
        return " or ".join(_type_name(s) for s in t.types if not isinstance(s, I.NoneType))
    if isinstance(t, I.LiteralType):
        return " \\| ".join(f"`{v}`" for v in t.values)
    if isinstance(t, I.ListType):
        n = f"{t.min_length} " if t.min_length and t.min_length == t.max_length else ""
        return f"list of {n}{_type_name(t.item_type)}"
    if isinstance(t, I.StructType):
        return "table (as [surface])"
    if isinstance(t, I.DictType):
        return f"table of {_type_name(t.value_type)}"
    return {I.FloatType: "number", I.IntType: "integer", I.StrType: "string", I.BoolType: "boolean"}.get(type(t), type(t).__name__)


def _shown(v) -> str:
    if v is None:
        return "none"
    if isinstance(v, Struct):
        return "see below"
    return f"`{_toml_value(v)}`" if not isinstance(v, (dict,)) or v else "{}"
