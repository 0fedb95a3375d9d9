"""TOML task configs shared by `tune` and `sweep`: loading, the scenario they set up, value ranges.

Their schema (types, ranges, enums, unknown keys) is declared once in schema.py; what depends on the
scenario (parameter and gain names) is checked here and by the code that reads each kind of config.
"""
import tomllib
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .scenarios import KNOT_PREFIX, Scenario, parameter_names, scenario, steps_for, with_knots, with_params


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


def base_scenario(cfg) -> Scenario:
    """The scenario of a decoded config (schema.Base): horizon, timing, knots and fixed changes ([set])."""
    scn = scenario(cfg.scenario, control=cfg.control, delay=cfg.delay, substeps=cfg.substeps,
                   integrator=cfg.integrator, spring=cfg.spring)
    dt = float(scn.dt) if cfg.dt is None else cfg.dt
    duration = scn.duration if cfg.duration is None else cfg.duration
    try:
        scn = scn.replace(dt=jnp.asarray(dt, float), steps=steps_for(duration, dt))
        for part in KNOT_PREFIX:
            knots = getattr(cfg.knots, part)
            if knots is not None:
                scn = with_knots(scn, part, knots.n, knots.step)
    except ValueError as err:
        raise ConfigError(f"config: {err}") from None
    check_keys(cfg.set, parameter_names(scn), "[set]")
    return with_params(scn, **cfg.set)
