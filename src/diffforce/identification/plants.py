"""Robust tuning from an identification (docs/identify.md): a tuning config's

    [batch]
    from = "DIR/result.json"    # relative to the config
    sigma = 2                   # ± 2 standard errors
    parameters = ["mass_7", "friction_1", "k_e"]   # scenario names; default: every identified one
    design = "axes"             # or "corners", or samples = N (with seed) from the covariance

The identified mean becomes the scenario's plant and the controller's model (the named parameters,
and each identified link's centre of mass and inertia, which have no name); the batch varies the
plant over the named parameters at mean ± sigma·se, the model staying at the mean (the `model`
rule of every study, "fixed" by default).
"""
import json
from pathlib import Path

import numpy as np

from diffforce.errors import ConfigError
from diffforce.simulation import spatial_system
from diffforce.simulation.system import system_of
from diffforce.simulation.parameters import parameter_names, with_params
from diffforce.simulation.scenario import Scenario

JOINT_KEYS = ("damping", "friction", "stribeck", "armature")  # identified per joint under the scenario's names
NON_NEGATIVE = ("mass_", "damping_", "friction_", "stribeck", "armature_", "payload", "k_e", "b_e", "mu")  # payload_x.. are not
MAX_CORNERS = 12  # 2^12 plants: the tuner's MAX_PLANTS


def read(path, where: str = "[batch] from") -> dict:
    """An identification's result.json; ConfigError for a missing or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{where} = {str(path)!r}: no such file (an identification's result.json: "
                          "diffforce identify ... --out DIR writes DIR/result.json)")
    try:
        result = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{where} = {str(path)!r}: not JSON ({err})") from None
    if not isinstance(result, dict) or not all(k in result for k in ("joints", "links", "values", "standard_errors")):
        raise ConfigError(f"{where} = {str(path)!r}: not an identification's result.json (it needs the keys joints, "
                          "links, values and standard_errors)")
    return result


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
    rows = {k: (v, float(values[v]), float(se[v])) for k, v in out.items()}
    speed = result.get("stribeck_speed")
    if speed:
        rows["stribeck_speed"] = ("stribeck_speed", float(speed["value"]), float(speed["standard_error"]))
    surface = result.get("surface")
    if surface:
        rows.update({k: (f"surface.{k}", float(surface[k]), float(surface["standard_errors"][k]))
                     for k in ("k_e", "b_e", "offset", "mu") if k in surface})
    return rows


def check_robot(base: Scenario, result: dict, where: str) -> None:
    arm = base.plant.arm
    if system_of(arm) is not spatial_system:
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
    draws from N(mean, sigma² Σ); values a parameter must keep ≥ 0 are clipped at 0."""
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
    mean = np.array([rows[n][1] for n in names])
    se = np.array([rows[n][2] for n in names])
    k = spec.sigma
    if spec.samples is not None:
        rng = np.random.default_rng(spec.seed)
        values = rng.multivariate_normal(mean, k ** 2 * covariance(result, [rows[n][0] for n in names], se),
                                         size=spec.samples, method="eigh")
    elif spec.design == "corners":
        if len(names) > MAX_CORNERS:
            raise ConfigError(f"{where} design = 'corners': {len(names)} parameters make 2^{len(names)} plants; at most "
                              f"{MAX_CORNERS} parameters (name them with parameters = [...], or use design = 'axes')")
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * len(names), indexing="ij")).reshape(len(names), -1).T
        values = mean + k * signs * se
    else:
        values = np.vstack([mean, mean + k * np.diag(se), mean - k * np.diag(se)])
    floor = np.array([0.0 if n.startswith(NON_NEGATIVE) and not n.startswith("payload_") else -np.inf for n in names])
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
