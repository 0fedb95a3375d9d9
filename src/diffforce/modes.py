"""The static modes of a scenario and of a study, as enums (each member is its string, so configs,
the command line and `Scenario`'s fields take either). Nothing here imports JAX: the command line's
parser lists them without starting it."""
from enum import StrEnum


class Integrator(StrEnum):
    RK4 = "rk4"
    SEMI_IMPLICIT_EULER = "semi_implicit_euler"


class ControlTiming(StrEnum):
    CONTINUOUS = "continuous"  # the law evaluated at every integrator stage
    SAMPLED = "sampled"  # zero-order hold over each period dt, optionally delayed by whole periods


class SpringLaw(StrEnum):
    ONE_SIDED = "one_sided"  # the surface pushes only (contact is lost when the tool leaves it)
    TWO_SIDED = "two_sided"  # a linear spring both ways (the seed's model, for closed forms)


class ModelRule(StrEnum):
    """What the controller's model does while a study varies the plant (docs/spec.md §2.3)."""

    FIXED = "fixed"  # it keeps its own values, as a deployed controller does
    FOLLOWS = "follows"  # it knows each plant exactly


# the values as plain strings, for messages and argparse choices
INTEGRATORS = tuple(m.value for m in Integrator)
CONTROL_TIMINGS = tuple(m.value for m in ControlTiming)
SPRING_LAWS = tuple(m.value for m in SpringLaw)
MODEL_RULES = tuple(m.value for m in ModelRule)
