"""TOML task configs shared by `tune` and `sweep`: scenario, fixed changes, batches and ranges."""
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .scenarios import KNOT_PREFIX, SCENARIOS, Scenario, parameter_names, scenario, steps_for, with_knots, with_params


MAX_AXIS_POINTS = 10**7


class ConfigError(ValueError):
    """A malformed config: the message names the key."""


def load(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not valid TOML: {err}") from None


def take(table: dict, key: str, kind, default=..., where="config"):
    """table[key] checked against kind; default when absent (required when no default)."""
    if key not in table:
        if default is ...:
            raise ConfigError(f"{where}: missing key {key!r}")
        return default
    value = table[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kinds) or isinstance(value, bool) and bool not in kinds:
        names = " or ".join(k.__name__ for k in kinds)
        raise ConfigError(f"{where}: key {key!r} = {value!r} must be {names}")
    return value


def check_keys(table: dict, allowed, where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; allowed: {', '.join(allowed)}")


def values_of(spec, where: str) -> np.ndarray:
    """A list, {linear = [lo, hi, n]} or {log = [lo, hi, n]} as an array of floats."""
    if isinstance(spec, list):
        if not spec or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in spec):
            raise ConfigError(f"{where}: {spec!r} must be a non-empty list of numbers")
        return np.asarray(spec, float)
    if isinstance(spec, dict) and len(spec) == 1 and next(iter(spec)) in ("linear", "log"):
        (how, args), = spec.items()
        if not (isinstance(args, list) and len(args) == 3 and isinstance(args[2], int) and args[2] >= 1):
            raise ConfigError(f"{where}: {how} = {args!r} must be [lo, hi, n] with a positive integer n")
        lo, hi, n = float(args[0]), float(args[1]), args[2]
        if n > MAX_AXIS_POINTS:
            raise ConfigError(f"{where}: {how} = {args!r} asks for {n:,} points; at most {MAX_AXIS_POINTS:,} per axis")
        if how == "log":
            if not (lo > 0 and hi > 0):
                raise ConfigError(f"{where}: log = {args!r} needs lo > 0 and hi > 0")
            return np.geomspace(lo, hi, n)
        return np.linspace(lo, hi, n)
    raise ConfigError(f"{where}: {spec!r} must be a list, {{linear = [lo, hi, n]}} or {{log = [lo, hi, n]}}")


def base_scenario(cfg: dict) -> Scenario:
    """The config's scenario with its horizon, timing and fixed changes ([set])."""
    name = take(cfg, "scenario", str)
    if name not in SCENARIOS:
        raise ConfigError(f"config: key 'scenario' = {name!r} is not one of {', '.join(SCENARIOS)}")
    control = take(cfg, "control", str, "continuous")
    if control not in ("continuous", "sampled"):
        raise ConfigError(f"config: key 'control' = {control!r} must be 'continuous' or 'sampled'")
    scn = scenario(name, control=control, delay=take(cfg, "delay", int, 0), substeps=take(cfg, "substeps", int, 1))
    dt = take(cfg, "dt", float, float(scn.dt))
    duration = take(cfg, "duration", float, scn.duration)
    try:
        scn = scn.replace(dt=jnp.asarray(dt, float), steps=steps_for(duration, dt))
    except ValueError as err:
        raise ConfigError(f"config: {err}") from None
    knots = take(cfg, "knots", dict, {})
    check_keys(knots, tuple(KNOT_PREFIX), "[knots]")
    for part in knots:
        where = f"[knots] {part}"
        spec = take(knots, part, dict, where="[knots]")
        check_keys(spec, ("n", "step"), where)
        n, step = take(spec, "n", int, where=where), take(spec, "step", float, where=where)
        try:
            scn = with_knots(scn, part, n, step)
        except ValueError as err:
            raise ConfigError(f"{where}: {err}") from None
    fixed = take(cfg, "set", dict, {})
    check_keys(fixed, parameter_names(scn), "[set]")
    return with_params(scn, **{k: take(fixed, k, float, where="[set]") for k in fixed})
