"""The System protocol (simulation/system.py): every kind of plant's module has each of its members,
of the declared types, and `system_of` is the one dispatch."""
import typing

import pytest

from diffforce.simulation import system
from diffforce.simulation.library import scenario


@pytest.mark.parametrize("kind", system.kinds(), ids=lambda k: k.__name__)
def test_every_kind_of_plant_implements_the_protocol(kind):
    assert isinstance(kind, system.System)
    for name, annotation in typing.get_type_hints(system.System).items():
        value = getattr(kind, name)
        if annotation is typing.Any:
            continue
        origin = typing.get_origin(annotation) or annotation
        assert isinstance(value, origin), f"{kind.__name__}.{name} = {value!r} is no {annotation}"
    members = [n for n, v in vars(system.System).items() if callable(v) and not n.startswith("_")]
    assert {"step", "check", "planned_rate", "held", "columns"} <= set(members)
    for name in members:
        assert callable(getattr(kind, name)), f"{kind.__name__} has no {name}"


def test_system_of_dispatches_by_the_arm_and_names_what_it_cannot():
    assert system.system_of(scenario("stiffness_slanted")).NAME == "planar"
    assert isinstance(scenario("stiffness_slanted").plant.arm, system.system_of(scenario("stiffness_slanted")).ARM)
    with pytest.raises(Exception, match="is no kind of plant diffforce simulates"):
        system.system_of(object())
