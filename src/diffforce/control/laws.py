"""Every control law by its gains' type: the planar registry (controllers.LAWS) and the spatial one
(operational.LAWS) as one lookup, for what asks of any law (which settling metric fits it)."""
from diffforce.control import controllers, operational


def law_of(gains):
    """The law class a gains object selects."""
    law = controllers.LAWS.get(type(gains)) or operational.LAWS.get(type(gains))
    if law is None:
        raise NotImplementedError(f"no law for gains of type {type(gains).__name__}")
    return law


def settling_metric(gains) -> str:
    """"step" where the law regulates to a set point (settling into a band around the final value),
    "tracking" where it tracks a reference (the error staying below a tolerance)."""
    return law_of(gains).settles
