"""Robust tuning from an identification (docs/identify.md): a tuning config's

    [batch]
    from = "DIR/result.json"    # relative to the config
    sigma = 2                   # ± 2 standard errors
    parameters = ["mass_7", "friction_1", "k_e"]   # scenario names; default: every identified one
    design = "axes"             # or "corners", or samples = N (with seed) from the covariance

The identified mean becomes the scenario's plant and the controller's model (the named parameters,
and each identified link's centre of mass and inertia, which have no name); the batch varies the
plant over the named parameters at mean ± sigma·se (in log space for those that must stay > 0),
the model staying at the mean (the `model` rule of every study, "fixed" by default). The file is
untrusted input: `read` checks it whole against `Result`."""
import json
import math
import warnings
from pathlib import Path

import msgspec
import numpy as np

from diffforce.errors import ConfigError
from diffforce.simulation.parameters import get_param, parameter_names, with_params
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import system_of

JOINT_KEYS = ("damping", "friction", "stribeck", "armature")  # identified per joint under the scenario's names
NON_NEGATIVE = ("mass_", "damping_", "friction_", "stribeck", "armature_", "payload", "k_e", "b_e", "mu")  # payload_x.. are not
MAX_CORNERS = 12  # 2^12 plants: the tuner's MAX_PLANTS


class Covariance(msgspec.Struct):
    names: list[str]
    matrix: list[list[float]]


class Stribeck(msgspec.Struct):
    value: float
    standard_error: float | None = None


class SurfaceFit(msgspec.Struct):
    standard_errors: dict[str, float | None]
    k_e: float | None = None
    b_e: float | None = None
    offset: float | None = None
    mu: float | None = None
    covariance: Covariance | None = None


class Result(msgspec.Struct):
    """What a tuning reads of an identification's result.json (identification/command.py writes
    it; other keys are the report's, not read here). A standard error is null where diffforce wrote
    a non-finite one."""
    joints: list[str]
    links: list[str]
    values: dict[str, float]
    standard_errors: dict[str, float | None]
    robot: str | None = None
    prior_values: dict[str, float] = {}
    covariance: Covariance | None = None
    stribeck_speed: Stribeck | None = None
    surface: SurfaceFit | None = None


# How far an identified value may lie from the URDF's own (its prior) before the file is taken for
# another robot's or a damaged one: 100 times the prior's size (at least 1 in its unit).
PRIOR_FACTOR = 100.0
MUST_BE_POSITIVE = ("mass", "k_e", "stribeck_speed")  # where 0 is no plant; the rest of NON_NEGATIVE may be 0


def read(path, where: str = "[batch] from") -> dict:
    """An identification's result.json, decoded against `Result` and checked whole (finite numbers,
    standard errors >= 0, values in their physical range and near the prior, a square, symmetric,
    positive semi-definite covariance over identified names); ConfigError naming the file, the key
    and the rule."""
    from diffforce.decoding import decode
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{where} = {str(path)!r}: no such file (an identification's result.json: "
                          "diffforce identify ... --out DIR writes DIR/result.json)")
    name = f"{where} = {str(path)!r}"
    try:
        result = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise ConfigError(f"{name}: not JSON ({err})") from None
    if not isinstance(result, dict) or not all(k in result for k in ("joints", "links", "values", "standard_errors")):
        raise ConfigError(f"{name}: not an identification's result.json (it needs the keys joints, "
                          "links, values and standard_errors)")
    try:
        spec = decode(result, Result)
    except ConfigError as err:
        raise ConfigError(f"{name}: {str(err).removeprefix('config: ')}") from None
    _check(spec, name)
    return result


def _check(r: Result, name: str) -> None:
    fail = lambda text: (_ for _ in ()).throw(ConfigError(f"{name}: {text}"))
    blocks = [("", r.values, r.standard_errors, r.covariance)]
    if r.surface is not None:
        fits = {k: getattr(r.surface, k) for k in ("k_e", "b_e", "offset", "mu") if getattr(r.surface, k) is not None}
        blocks.append(("surface.", fits, r.surface.standard_errors, r.surface.covariance))
    if r.stribeck_speed is not None:
        blocks.append(("", {"stribeck_speed": r.stribeck_speed.value},
                       {"stribeck_speed": r.stribeck_speed.standard_error}, None))
    for prefix, values, errors, cov in blocks:
        for key, v in values.items():
            short = key.rsplit(".", 1)[-1]
            if not math.isfinite(v):
                fail(f"key {prefix}values.{key} = {v!r}: must be finite")
            if short.startswith(MUST_BE_POSITIVE) and not v > 0:
                fail(f"key {prefix}values.{key} = {v!r}: must be > 0")
            if short.startswith(NON_NEGATIVE) and not short.startswith("payload_") and v < 0:
                fail(f"key {prefix}values.{key} = {v!r}: must be >= 0")
            prior = r.prior_values.get(key) if not prefix else None
            if prior is not None and math.isfinite(prior) and abs(v - prior) > PRIOR_FACTOR * max(abs(prior), 1.0):
                fail(f"key {prefix}values.{key} = {v!r}: beyond {PRIOR_FACTOR:g} times the prior's {prior!r} (the URDF's "
                     "own value): another robot's identification, or a damaged file")
        for key, se in errors.items():
            if key not in values and prefix + key not in values:
                fail(f"key {prefix}standard_errors.{key}: no identified value of that name")
            if se is not None and not (math.isfinite(se) and se >= 0):
                fail(f"key {prefix}standard_errors.{key} = {se!r}: must be finite and >= 0 (null: not identified)")
        if cov is None:
            continue
        C = np.asarray(cov.matrix, float) if cov.matrix and all(len(row) == len(cov.names) for row in cov.matrix) else None
        if C is None or C.shape != (len(cov.names), len(cov.names)):
            fail(f"key {prefix}covariance.matrix: must be {len(cov.names)} x {len(cov.names)} (one row and column per "
                 f"name of {prefix}covariance.names)")
        unknown = [k for k in cov.names if k not in values]
        if unknown:
            fail(f"key {prefix}covariance.names: {unknown[0]!r} is no identified value")
        if not np.all(np.isfinite(C)):
            fail(f"key {prefix}covariance.matrix: must be finite")
        scale = max(float(np.max(np.abs(C))), np.finfo(float).tiny)
        if not np.allclose(C, C.T, rtol=0, atol=1e-9 * scale):
            fail(f"key {prefix}covariance.matrix: must be symmetric")
        low = float(np.min(np.linalg.eigvalsh(0.5 * (C + C.T))))
        if low < -1e-9 * scale:
            fail(f"key {prefix}covariance.matrix: not positive semi-definite (its smallest eigenvalue is {low:.3g}); a "
                 "covariance is, so the file is damaged")


def named(result: dict) -> dict[str, tuple[str, float, float]]:
    """scenario parameter name -> (identified name, value, standard error), for every identified
    value a scenario's table has: per link its mass, per joint damping, friction, armature, the
    payload, the surface's k_e, b_e and offset. Torque offsets, centres of mass and inertias have
    no parameter name (`apply` sets the latter)."""
    values, se = result["values"], result["standard_errors"]
    out = {}
    for j, link in enumerate(result["links"]):
        if f"{link}.mass" in values:
            out[f"mass_{j + 1}"] = f"{link}.mass"
    for j in range(len(result["joints"])):
        out.update({f"{key}_{j + 1}": f"{key}_{j + 1}" for key in JOINT_KEYS if f"{key}_{j + 1}" in values})
    if "payload_mass" in values:
        out.update(payload="payload_mass", **{f"payload_{c}": f"payload_{c}" for c in "xyz"})
    number = lambda x: None if x is None else float(x)  # null: a standard error that was not finite
    rows = {k: (v, float(values[v]), number(se.get(v))) for k, v in out.items()}
    speed = result.get("stribeck_speed")
    if speed:
        rows["stribeck_speed"] = ("stribeck_speed", float(speed["value"]), number(speed.get("standard_error")))
    surface = result.get("surface")
    if surface:
        rows.update({k: (f"surface.{k}", float(surface[k]), number(surface["standard_errors"].get(k)))
                     for k in ("k_e", "b_e", "offset", "mu") if surface.get(k) is not None})
    return rows


def check_robot(base: Scenario, result: dict, where: str) -> None:
    arm = base.plant.arm
    if not system_of(arm).FROM_URDF:
        raise ConfigError(f"{where}: scenario {base.name!r} has no URDF robot (its arm is {type(arm).__name__}); "
                          f"the identification is of {result.get('robot')!r}")
    ours, theirs = list(arm.names), list(result["joints"])
    if ours != theirs:
        raise ConfigError(f"{where}: the identified robot {result.get('robot')!r} has {len(theirs)} joints "
                          f"({', '.join(theirs)}); scenario {base.name!r} has {len(ours)} ({', '.join(ours)})")


def apply(base: Scenario, result: dict, where: str = "[batch] from") -> Scenario:
    """The scenario with the identified mean as its plant and the controller's model."""
    check_robot(base, result, where)
    values = result["values"]
    priors = result.get("prior_values") or {}
    for name, (key, v, _) in named(result).items():  # the URDF's own value where the file gave no prior
        if key in priors or key.startswith("surface."):
            continue
        prior = float(get_param(base, name))
        if math.isfinite(prior) and abs(v - prior) > PRIOR_FACTOR * max(abs(prior), 1.0):
            raise ConfigError(f"{where}: key values.{key} = {v!r}: beyond {PRIOR_FACTOR:g} times scenario "
                              f"{base.name!r}'s own {name} = {prior!r}: another robot's identification, or a damaged file")
    scn = with_params(base, **{k: v for k, (_, v, _) in named(result).items()})  # the model follows
    links = [k for k, link in enumerate(result["links"]) if f"{link}.com_x" in values]
    if not links:
        return scn
    parts = {}
    for part in ("plant", "model"):
        arm = getattr(scn, part).arm
        com, inertia = np.array(arm.com, float), np.array(arm.inertia, float)
        for k in links:
            v = lambda key: values[f"{result['links'][k]}.{key}"]
            com[k] = [v("com_x"), v("com_y"), v("com_z")]
            ixx, iyy, izz, ixy, ixz, iyz = (v(key) for key in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"))
            inertia[k] = [[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]
        arm = arm.replace(com=np.asarray(com, arm.com.dtype), inertia=np.asarray(inertia, arm.inertia.dtype))
        parts[part] = getattr(scn, part)._replace(arm=arm)
    return scn.replace(**parts)


def batch(base: Scenario, result: dict, spec, where: str = "[batch]") -> dict[str, np.ndarray]:
    """The plants {scenario name: (n,) values} of spec (schema.FromIdentification): the mean plus
    ± sigma·se on each parameter in turn ("axes"), every ± combination ("corners"), or `samples`
    draws from N(mean, sigma² Σ). The spread stays inside each parameter's valid range: one that must
    be > 0 (a link's mass, k_e, the Stribeck speed) varies in log space, mean·exp(±sigma·se/mean)
    (samples: log-normal, Σ mapped by the first-order Jacobian), so a large spread never reaches 0;
    one that may be 0 (friction, damping, ...) is clipped at 0, and a warning says how often."""
    rows = named(result)
    names = list(rows) if spec.parameters is None else list(spec.parameters)
    table = set(parameter_names(base))
    for name in names:
        if name not in rows:
            what = "not identified in this result" if name in table else f"not a parameter of scenario {base.name!r}"
            raise ConfigError(f"{where} parameters: {name!r} is {what}; identified, by the scenario's names: "
                              f"{', '.join(rows) or 'none'}")
    if len(set(names)) != len(names):
        raise ConfigError(f"{where} parameters: {next(n for n in names if names.count(n) > 1)!r} appears twice")
    unknown = [n for n in names if rows[n][2] is None]
    if unknown:
        raise ConfigError(f"{where} parameters: the standard error of {unknown[0]!r} ({rows[unknown[0]][0]}) is null in "
                          "the result: the logs did not identify it (not finite); leave it out of parameters = [...]")
    mean = np.array([rows[n][1] for n in names])
    se = np.array([rows[n][2] for n in names])
    k = spec.sigma
    logs = np.array([n.startswith(MUST_BE_POSITIVE) for n in names])  # read() saw their means > 0
    centre = np.where(logs, np.log(np.where(logs, mean, 1.0)), mean)
    slope = np.where(logs, 1.0 / np.where(logs, mean, 1.0), 1.0)  # d centre / d value at the mean
    spread = se * slope
    if spec.samples is not None:
        rng = np.random.default_rng(spec.seed)
        C = covariance(result, [rows[n][0] for n in names], se) * np.outer(slope, slope)
        values = rng.multivariate_normal(centre, k ** 2 * C, size=spec.samples, method="eigh")
    elif spec.design == "corners":
        if len(names) > MAX_CORNERS:
            raise ConfigError(f"{where} design = 'corners': {len(names)} parameters make 2^{len(names)} plants; at most "
                              f"{MAX_CORNERS} parameters (name them with parameters = [...], or use design = 'axes')")
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * len(names), indexing="ij")).reshape(len(names), -1).T
        values = centre + k * signs * spread
    else:
        values = np.vstack([centre, centre + k * np.diag(spread), centre - k * np.diag(spread)])
    values = np.where(logs, np.exp(values), values)
    floor = np.array([0.0 if n.startswith(NON_NEGATIVE) and not n.startswith("payload_") else -np.inf for n in names])
    for i in np.flatnonzero(np.any(values < floor, axis=0)):
        warnings.warn(f"{where}: {names[i]} at {np.sum(values[:, i] < floor[i])} of {len(values)} plants below 0 "
                      f"(mean {mean[i]:.4g}, sigma·se {k * se[i]:.4g}), clipped at 0, its lower bound", stacklevel=2)
    values = np.maximum(values, floor)
    return {n: values[:, i] for i, n in enumerate(names)}


def covariance(result: dict, keys: list[str], se: np.ndarray) -> np.ndarray:
    """The reported covariance of the identified values `keys` (result.json's `covariance` of the
    arm, the surface's own); values of different fits are uncorrelated."""
    C = np.diag(se ** 2)
    for block in (result.get("covariance"), (result.get("surface") or {}).get("covariance")):
        if not block:
            continue
        index = {name: i for i, name in enumerate(block["names"])}
        prefix = "surface." if block is not result.get("covariance") else ""
        matrix = np.asarray(block["matrix"], float)
        for a, ka in enumerate(keys):
            for b, kb in enumerate(keys):
                ia, ib = index.get(ka.removeprefix(prefix)), index.get(kb.removeprefix(prefix))
                if ia is not None and ib is not None and ka.startswith(prefix) and kb.startswith(prefix):
                    C[a, b] = matrix[ia, ib]
    return C
