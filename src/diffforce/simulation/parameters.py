"""Parameters by name: one mapping for the command line, configs, the tuner, sweeps and sensitivities."""
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.physics import surfaces
from diffforce.simulation.scenario import Scenario

# name -> (part of Plant / Model, field[, index into a tuple field]); _CONVERT: from the user's unit


def _arm_keys(arm) -> dict:
    """m1, m2, ... (masses), a1, a2, ... (link lengths of a revolute arm), g, viscous, coulomb."""
    keys = {f"m{i + 1}": ("arm", "masses", i) for i in range(len(arm.masses))}
    keys |= {f"a{i + 1}": ("arm", "lengths", i) for i in range(len(getattr(arm, "lengths", ())))}
    return keys | {k: ("arm", k) for k in ("g", "viscous", "coulomb")}

_SURFACE_KEYS = {
    surfaces.Plane: {"angle_deg": ("surface", "tangent"), "offset": ("surface", "offset")},
    surfaces.Ellipse: {"a": ("surface", "a"), "b": ("surface", "b")},
}
_CONTACT_KEYS = {"k_e": ("contact", "k_e"), "b_e": ("contact", "damping"), "mu": ("contact", "friction")}
_CONVERT = {"angle_deg": surfaces.tangent_at}


# reference part -> prefix of its B-spline coefficients' names (f_d_knot_0, f_d_knot_1, ...)
KNOT_PREFIX = {"position": "v_d_knot_", "force": "f_d_knot_"}


def knot_names(scn: Scenario) -> list[str]:
    """Names of the B-spline coefficients of the scenario's references, where they have them."""
    return [f"{prefix}{i}" for part, prefix in KNOT_PREFIX.items()
            if getattr(scn.reference, part).knots is not None
            for i in range(getattr(scn.reference, part).knots.shape[-1])]


def with_knots(scn: Scenario, part: str, n: int, step: float) -> Scenario:
    """The scenario with n zero B-spline coefficients, h = step [s] apart, added to a reference."""
    if part not in KNOT_PREFIX:
        raise ValueError(f"reference part {part!r} is not one of {', '.join(KNOT_PREFIX)}")
    if not (isinstance(n, int) and n >= 1) or not (np.isfinite(step) and step > 0):
        raise ValueError(f"knots of {part}: n={n!r} must be a positive integer and step={step!r} a positive number of seconds")
    sig = getattr(scn.reference, part)
    sig = sig._replace(knots=jnp.zeros(n, sig.offset.dtype), knot_step=jnp.asarray(step, sig.offset.dtype))
    return scn.replace(reference=scn.reference._replace(**{part: sig}))


def parameter_names(scn: Scenario) -> list[str]:
    """Every name `with_params` accepts for this scenario."""
    gains = list(type(scn.gains)._fields)
    plant = [*_arm_keys(scn.plant.arm), *_SURFACE_KEYS[type(scn.plant.surface)], *_CONTACT_KEYS]
    model = [f"{k}_model" for k in (*_arm_keys(scn.model.arm), *_SURFACE_KEYS[type(scn.model.surface)], "k_e")]
    return gains + plant + model + knot_names(scn)


def _knot(key: str) -> tuple[str, int] | None:
    for part, prefix in KNOT_PREFIX.items():
        if key.startswith(prefix) and key[len(prefix):].isdigit():
            return part, int(key[len(prefix):])
    return None


def _set(tree, where: tuple, value):
    """tree with the field at where = (part, field[, index]) set to value."""
    part, field, *index = where
    sub = getattr(tree, part)
    dtype = jax.tree.leaves(sub)[-1].dtype  # absent terms take the dtype of their neighbours
    value = jax.tree.map(lambda x: jnp.asarray(x, dtype=dtype), value)
    if index:  # one entry of a tuple field (an arm's masses, lengths)
        value = tuple(value if i == index[0] else old for i, old in enumerate(getattr(sub, field)))
    return tree._replace(**{part: sub._replace(**{field: value})})


def with_params(scn: Scenario, **values) -> Scenario:
    """The scenario with parameters changed by name; works on traced values (grad, vmap).

    Gains: kp, kv (stiffness) or kTp, kTv, kNp, kNv (hybrid). Plant: the arm's masses m1, m2 [kg],
    link lengths a1, a2 [m] (revolute arm), g [m/s²], joint friction viscous and coulomb; k_e [N/m],
    b_e [N s/m], mu, and the surface's angle_deg [deg] and offset [m] (plane) or a, b [m] (ellipse). A plant parameter also sets the controller's model, unless the
    same call gives `<name>_model` too (e.g. k_e=3000, k_e_model=1000). The references' B-spline
    coefficients, where the scenario has them (`with_knots`), are f_d_knot_0, ... and v_d_knot_0, ...
    """
    allowed = parameter_names(scn)
    unknown = [k for k in values if k not in allowed]
    if unknown:
        raise ValueError(f"unknown parameter {unknown[0]!r} for scenario {scn.name!r}; allowed: {', '.join(allowed)}")
    gains, plant, model = scn.gains, scn.plant, scn.model
    plant_keys = {**_arm_keys(plant.arm), **_SURFACE_KEYS[type(plant.surface)], **_CONTACT_KEYS}
    model_keys = {**_arm_keys(model.arm), **_SURFACE_KEYS[type(model.surface)], "k_e": (None, "k_e")}
    reference = scn.reference
    for key, value in values.items():
        value = _CONVERT.get(key.removesuffix("_model"), lambda x: x)(value)
        if _knot(key):
            part, i = _knot(key)
            sig = getattr(reference, part)
            reference = reference._replace(**{part: sig._replace(knots=sig.knots.at[i].set(jnp.asarray(value, sig.knots.dtype)))})
            continue
        if key in type(gains)._fields:
            gains = gains._replace(**{key: jnp.asarray(value, dtype=getattr(gains, key).dtype)})
            continue
        base = key.removesuffix("_model")
        if key in plant_keys:
            plant = _set(plant, plant_keys[key], value)
        if base in model_keys and (key.endswith("_model") or f"{key}_model" not in values):
            if model_keys[base][0] is None:
                model = model._replace(k_e=jnp.asarray(value, dtype=model.k_e.dtype))
            else:
                model = _set(model, model_keys[base], value)
    return scn.replace(gains=gains, plant=plant, model=model, reference=reference)


def get_param(scn: Scenario, key: str) -> Array:
    """Current value of a named parameter, in the unit `with_params` takes."""
    if key in type(scn.gains)._fields:
        return getattr(scn.gains, key)
    if _knot(key) and key in knot_names(scn):
        part, i = _knot(key)
        return getattr(scn.reference, part).knots[i]
    base, tree = (key.removesuffix("_model"), scn.model) if key.endswith("_model") else (key, scn.plant)
    keys = {**_arm_keys(tree.arm), **_SURFACE_KEYS[type(tree.surface)], **_CONTACT_KEYS}
    if key not in parameter_names(scn):
        raise ValueError(f"unknown parameter {key!r} for scenario {scn.name!r}; allowed: {', '.join(parameter_names(scn))}")
    if tree is scn.model and base == "k_e":
        return scn.model.k_e
    part, field, *index = keys[base]
    value = getattr(getattr(tree, part), field)
    if index:
        return value[index[0]]
    return jnp.rad2deg(getattr(tree, part).angle) if base == "angle_deg" else value



# What the controller's model does when a command varies the plant (docs/spec.md §2.3).
MODEL_RULES = ("fixed", "follows")


def vary(scn: Scenario, values: dict, model: str = "fixed") -> Scenario:
    """The scenario with plant parameters varied: the one rule of every study (tuning's [batch],
    a sweep's [axes], the k_e of settling and stability curves).

    model="fixed" (the default): the controller keeps the scenario's model, as a deployed controller
    would, unless `values` names `<parameter>_model` too. model="follows": the model moves with the
    plant (an exactly known plant), as `with_params` does. Works on traced values (vmap over plants).
    """
    if model not in MODEL_RULES:
        raise ValueError(f"model={model!r} is not one of {MODEL_RULES}")
    if model == "follows":
        return with_params(scn, **values)
    names = parameter_names(scn)
    pins = {f"{k}_model": get_param(scn, f"{k}_model") for k in values
            if f"{k}_model" in names and f"{k}_model" not in values}
    return with_params(scn, **values, **pins)
