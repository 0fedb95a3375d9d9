"""Parameters by name (docs/spec.md §2.5): one table per scenario, read by the command line, configs,
the tuner, sweeps, sensitivities, validation and the docs.

The table joins the fields each part declares (fields.py): the gains, the plant's arm, surface and
contact, the same again for the controller's model (`NAME_model`: the model has the plant's shape),
and the B-spline coefficients of the references. Each row knows its place in the Scenario pytree, so
setting and reading a value is one mechanism for every row, traced values included.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.errors import InputError
from diffforce.fields import Field
from diffforce.modes import MODEL_RULES  # what the model does when a study varies the plant (§2.3)
from diffforce.simulation.scenario import Scenario

# reference part -> prefix of its B-spline coefficients' names (f_d_knot_0, f_d_knot_1, ...)
KNOT_PREFIX = {"position": "v_d_knot_", "force": "f_d_knot_"}
_KNOT_UNIT = {"position": "m", "force": "N"}
MODEL_SUFFIX = "_model"


def _placed(fields, prefix: tuple, suffix: str = "", who: str = "") -> list[Field]:
    return [dataclasses.replace(f, name=f.name + suffix, path=(*prefix, *f.path), help=f"{who}{f.help}")
            for f in fields]


def _system_fields(part, where: str) -> list[Field]:
    """The fields of a plant or a model: its arm's, its surface's and its contact's."""
    suffix, who = (MODEL_SUFFIX, "the controller's model: ") if where == "model" else ("", "")
    return [f for name in ("arm", "surface", "contact")
            for f in _placed(getattr(part, name).fields(), (where, name), suffix, who)]


def table(scn: Scenario) -> dict[str, Field]:
    """Every parameter of the scenario by name, in order: gains, plant, model, reference knots."""
    rows = _placed(scn.gains.fields(), ("gains",))
    rows += _system_fields(scn.plant, "plant") + _system_fields(scn.model, "model")
    if scn.sensors is not None:
        rows += _placed(scn.sensors.fields(), ("sensors",))
    for part, prefix in KNOT_PREFIX.items():
        knots = getattr(scn.reference, part).knots
        if knots is not None:
            rows += [Field(f"{prefix}{i}", ("reference", part, "knots", i), _KNOT_UNIT[part],
                           f"B-spline coefficient {i} added to the {part} reference") for i in range(knots.shape[-1])]
    return {f.name: f for f in rows}


def parameter_names(scn: Scenario) -> list[str]:
    """Every name `with_params` accepts for this scenario."""
    return list(table(scn))


def knot_names(scn: Scenario) -> list[str]:
    """Names of the B-spline coefficients of the scenario's references, where they have them."""
    return [name for name, f in table(scn).items() if f.path[0] == "reference"]


def with_knots(scn: Scenario, part: str, n: int, step: float) -> Scenario:
    """The scenario with n zero B-spline coefficients, h = step [s] apart, added to a reference."""
    if part not in KNOT_PREFIX:
        raise InputError(f"reference part {part!r} is not one of {', '.join(KNOT_PREFIX)}")
    if not (isinstance(n, int) and n >= 1) or not (np.isfinite(step) and step > 0):
        raise InputError(f"knots of {part}: n={n!r} must be a positive integer and step={step!r} a positive number of seconds")
    sig = getattr(scn.reference, part)
    sig = sig._replace(knots=jnp.zeros(n, sig.offset.dtype), knot_step=jnp.asarray(step, sig.offset.dtype))
    return scn.replace(reference=scn.reference._replace(**{part: sig}))


# parameters of options a scenario may lack: how to give it them
_ABSENT = {"control_jitter": "give the scenario's [sensors] a control_jitter (0 keeps it a parameter) to vary it"}


def _unknown(scn: Scenario, key: str) -> InputError:
    hint = f" ({_ABSENT[key]})" if key in _ABSENT else ""
    return InputError(f"unknown parameter {key!r} for scenario {scn.name!r}{hint}; allowed: {', '.join(table(scn))}")


def _get(node, path: tuple):
    for step in path:
        node = node[step] if isinstance(step, int) else getattr(node, step)
    return node


def _put(node, path: tuple, value, dtype):
    """node with the value at path replaced by value (cast to dtype)."""
    if not path:
        return jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), value)
    step, rest = path[0], path[1:]
    if isinstance(step, int):
        if isinstance(node, tuple):  # one entry of a tuple field (an arm's masses, lengths)
            return tuple(_put(old, rest, value, dtype) if i == step else old for i, old in enumerate(node))
        return node.at[step].set(_put(node[step], rest, value, dtype))  # one entry of an array
    new = _put(getattr(node, step), rest, value, dtype)
    return node.replace(**{step: new}) if dataclasses.is_dataclass(node) else node._replace(**{step: new})


def _dtype(scn: Scenario, path: tuple):
    """The dtype a value at path takes: its own, or for an absent term (None) its part's neighbours'."""
    for depth in range(len(path), 0, -1):
        leaves = jax.tree.leaves(_get(scn, path[:depth]))
        if leaves:
            return leaves[0].dtype if depth == len(path) else leaves[-1].dtype
    return scn.dt.dtype


def _set(scn: Scenario, row: Field, value) -> Scenario:
    if value is not None and not isinstance(value, jax.Array):  # traced values are numbers by construction
        try:
            if isinstance(value, str | bytes):
                raise TypeError
            np.asarray(value, float)
        except (TypeError, ValueError):
            raise InputError(f"{row.name}={value!r} is invalid: must be a number{f' [{row.unit}]' if row.unit else ''}") from None
    value = row.to_stored(value) if row.to_stored else value
    return _put(scn, row.path, value, _dtype(scn, row.path))


def with_params(scn: Scenario, **values) -> Scenario:
    """The scenario with parameters changed by name; works on traced values (grad, vmap).

    Every name of `parameter_names(scn)` (`diffforce parameters NAME` lists them with their units):
    gains, the plant's arm, surface and contact, the controller's model (`<name>_model`) and the
    references' B-spline coefficients (`with_knots`). A plant parameter also sets the model's,
    unless the same call gives `<name>_model` too (e.g. k_e=3000, k_e_model=1000).
    """
    return _assign(scn, values, model_follows=True)


def _assign(scn: Scenario, values: dict, model_follows: bool) -> Scenario:
    rows = table(scn)
    for key in values:
        if key not in rows:
            raise _unknown(scn, key)
    for key, value in values.items():
        scn = _set(scn, rows[key], value)
        twin = key + MODEL_SUFFIX
        if model_follows and rows[key].path[0] == "plant" and twin in rows and twin not in values:
            scn = _set(scn, rows[twin], value)
    return scn


def get_param(scn: Scenario, key: str) -> Array:
    """Current value of a named parameter, in the unit `with_params` takes (None for an absent term)."""
    rows = table(scn)
    if key not in rows:
        raise _unknown(scn, key)
    return value_of(scn, rows[key])


def value_of(scn: Scenario, row: Field):
    """The value of a row of `table(scn)`, in the user's unit (None for an absent term)."""
    value = _get(scn, row.path)
    return row.from_stored(value) if row.from_stored and value is not None else value



def vary(scn: Scenario, values: dict, model: str = "fixed") -> Scenario:
    """The scenario with plant parameters varied: the one rule of every study (tuning's [batch],
    a sweep's [axes], the k_e of settling and stability curves).

    model="fixed" (the default): the controller keeps the scenario's model, as a deployed controller
    would, unless `values` names `<parameter>_model` too. model="follows": the model moves with the
    plant (an exactly known plant), as `with_params` does. Works on traced values (vmap over plants).
    """
    if model not in MODEL_RULES:
        raise InputError(f"model={model!r} is not one of {MODEL_RULES}")
    return _assign(scn, values, model_follows=model == "follows")
