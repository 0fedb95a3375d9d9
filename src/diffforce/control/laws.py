"""The one registry of control laws, built here and nowhere else: the planar laws of the seed
(control/controllers.py), the spatial laws of the project (control/operational.py) and of the
controllers deployed on robots (control/deployed/), each by its gains' type; and the calls a
rollout makes of whichever law a scenario's gains select.

A user's own law is registered by `register(Law)` (docs/controllers.md); nothing registers itself
by being imported."""
from diffforce.control import controllers, operational
from diffforce.control.deployed import franka, fzi, mayr

PLANAR: dict[type, type[controllers.PlanarLaw]] = controllers.LAWS
SPATIAL: dict[type, type[operational.Law]] = {
    law.gains: law for law in (*operational.BUILT_IN, franka.FrankaCartesianImpedance, mayr.MayrCartesianImpedance,
                               fzi.FziCartesianCompliance)}


def register(law) -> None:
    """Add a spatial law (an operational.Law subclass naming its `gains` type) to the registry."""
    if not (isinstance(law, type) and issubclass(law, operational.Law) and isinstance(getattr(law, "gains", None), type)):
        raise TypeError(f"register({law!r}): a law is an operational.Law subclass with its gains type as `gains`")
    SPATIAL[law.gains] = law


def law_of(gains):
    """The law class a gains object selects."""
    law = PLANAR.get(type(gains)) or SPATIAL.get(type(gains))
    if law is None:
        raise NotImplementedError(f"no law for gains of type {type(gains).__name__}")
    return law


def settling_metric(gains) -> str:
    """"step" where the law regulates to a set point (settling into a band around the final value),
    "tracking" where it tracks a reference (the error staying below a tolerance)."""
    return law_of(gains).settles


def torque(gains, model, ref: operational.SpatialReference, t, q, dq, contact, state):
    """(τ: joint torques [N m or N], desired values) of the spatial law the gains' type selects."""
    return SPATIAL[type(gains)].torque(gains, model, ref, t, q, dq, contact, state)


def initial_state(gains, model, ref: operational.SpatialReference, q0, dq0):
    """The spatial law's memory at t = 0."""
    return SPATIAL[type(gains)].init(gains, model, ref, q0, dq0)


def update_state(gains, model, ref: operational.SpatialReference, t, q, dq, contact, state, dt):
    """The memory for the period starting at t + dt, from the measurements at t."""
    return SPATIAL[type(gains)].update(gains, model, ref, t, q, dq, contact, state, dt)
