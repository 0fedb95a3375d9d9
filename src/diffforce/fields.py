"""What each part of the system declares about its parameters (docs/spec.md §2.5).

An arm, a surface, the contact, the gains: each is a NamedTuple of arrays and lists its physical
parameters as `Field`s: the name the user gives, where the value lives in the part, the unit, the
rule it must obey, a line of help and, where the user's unit differs from the stored value, the
conversions. simulation/parameters.py puts the parts' fields together into one table per scenario,
which `with_params`, `get_param`, `check`/`valid`, the command line and the docs all read: a new
kind of part (an arm from a URDF, a new surface) adds its rows by declaring its fields.
"""
from dataclasses import dataclass
from typing import Callable, NamedTuple


class Rule(NamedTuple):
    """A validity rule: `ok` works on NumPy and JAX arrays alike (eager checks and traced ones)."""

    ok: Callable
    text: str


POSITIVE = Rule(lambda v: v > 0, "> 0")
NON_NEGATIVE = Rule(lambda v: v >= 0, ">= 0")


@dataclass(frozen=True)
class Field:
    """One named parameter.

    Arguments:
        name: what the user calls it (`m1`, `k_e`, `angle_deg`).
        path: where its value lives: attribute names and tuple or array indices, from the part that
            declares it (the table prefixes the part's own place in the scenario).
        unit: its unit as the user gives it ("" for a pure number).
        help: one line: what it is.
        rule: what a valid value is; None: any finite value.
        to_stored, from_stored: conversions between the user's unit and the stored value (the
            plane's angle in degrees is stored as its unit tangent); None: stored as given.
    """

    name: str
    path: tuple
    unit: str
    help: str
    rule: Rule | None = None
    to_stored: Callable | None = None
    from_stored: Callable | None = None

    @property
    def allowed(self) -> str:
        """What a valid value is, in words: '> 0 kg'."""
        return " ".join(filter(None, (self.rule.text if self.rule else "finite", self.unit)))
