"""TOML task configs shared by `tune` and `sweep`: loading, the scenario they set up, value ranges.

Their schema (types, ranges, enums, unknown keys) is declared once in schema.py; what depends on the
scenario (parameter and gain names) is checked here and by the code that reads each kind of config.
"""
import tomllib
from pathlib import Path

import numpy as np

from diffforce.errors import ConfigError, InputError
from diffforce.simulation.library import scenario
from diffforce.simulation.parameters import KNOT_PREFIX, parameter_names, with_knots, with_params
from diffforce.simulation.scenario import Scenario
from diffforce.studies.config import schema

MAX_AXIS_POINTS = 10**7


def load(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    cfg = parse(path.read_bytes(), str(path))
    batch = cfg.get("batch")
    if isinstance(batch, dict) and isinstance(batch.get("from"), str):  # a result.json beside the config
        cfg["batch"] = {**batch, "from": str(path.parent / Path(batch["from"]).expanduser())}
    if isinstance(cfg.get("scenario"), str) and cfg["scenario"].endswith(".toml"):  # a scenario file beside the config
        cfg["scenario"] = str(path.parent / Path(cfg["scenario"]).expanduser())
    return cfg


def parse(data: bytes, where: str) -> dict:
    """A config's bytes as a dict; ConfigError naming where (its file) if they are not UTF-8 TOML."""
    try:
        return tomllib.loads(data.decode())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{where}: not valid TOML: {err}") from None
    except RecursionError:
        raise ConfigError(f"{where}: values nest too deeply (tables or arrays within each other beyond Python's "
                          "recursion limit)") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{where}: not UTF-8 text ({err})") from None


def check_keys(table: dict, allowed, where: str) -> None:
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; allowed: {', '.join(allowed)}")


def values_of(declared, where: str) -> np.ndarray:
    """A list, {linear = [lo, hi, n]} or {log = [lo, hi, n]} as an array of floats."""
    if isinstance(declared, list):
        if not declared or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in declared):
            raise ConfigError(f"{where}: {declared!r} must be a non-empty list of numbers")
        return np.asarray(declared, float)
    if isinstance(declared, dict) and len(declared) == 1 and next(iter(declared)) in ("linear", "log"):
        (how, args), = declared.items()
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
    raise ConfigError(f"{where}: {declared!r} must be a list, {{linear = [lo, hi, n]}} or {{log = [lo, hi, n]}}")


def base_scenario(cfg) -> Scenario:
    """The scenario of a decoded config (schema.Base): horizon, timing, knots and fixed changes ([set])."""
    try:
        static = {k: v for k in ("control", "delay", "substeps", "integrator", "spring") if (v := getattr(cfg, k)) is not None}
        scn = scenario(cfg.scenario, cfg.duration, cfg.dt, **static)
        for part in KNOT_PREFIX:
            knots = getattr(cfg.knots, part)
            if knots is not None:
                scn = with_knots(scn, part, knots.n, knots.step)
    except InputError as err:
        raise ConfigError(f"config: {err}") from None
    check_keys(cfg.set, parameter_names(scn), "[set]")
    return with_params(scn, **cfg.set)


def decode_study(cfg: dict, kind):
    """(decoded config of schema type `kind`, its base scenario) for `tune` and `sweep`."""
    decoded = schema.decode(cfg, kind)
    return decoded, base_scenario(decoded)
