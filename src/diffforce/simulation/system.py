"""The kinds of plant diffforce simulates, behind one protocol: a `System` (the Protocol below) is
a module that says, for scenarios whose arm is its `ARM`, everything the layers above the physics
ask of a plant: what the rollout's loop needs (`step`), its eager checks, its step-size rule, the
sample's columns, how a study plans its cost and how its held loop's rest is found.

`planar_system` (the seed's two-link arms) and `spatial_system` (URDF arms) implement it, and a
test checks that each has every member; `system_of(scn or arm)` is the one dispatch. A third kind
of plant (a mobile manipulator, a cable robot) is one new module implementing the protocol and one
line in `kinds()`. No module outside simulation/ imports a system module (pyproject.toml's import
contract).
"""
import functools
import typing
from typing import Any, Callable, NamedTuple, Protocol, runtime_checkable

import jax

from diffforce.errors import InputError


class Step(NamedTuple):
    """What the rollout's loop needs from a kind of plant, as functions of the scenario: the
    controller's memory, its torque (unsaturated command, applied, the contact and the desired
    values), one period of integration and the sample's columns."""

    initial_state: Callable
    control: Callable  # (t, q, dq, state) -> (state', command, contact, desired)
    applied: Callable  # command -> what the actuators give
    advance: Callable  # (t, q, dq, held_tau | Switch | None, state) -> (q, dq)
    sample: Callable  # (t, q, dq, applied, command, contact, desired) -> Sample
    state0: Callable  # scn -> (q0, dq0)
    # Whether t_0 is observed before the loop (a second compiled copy of the controller and the
    # sample) or by a first step that keeps the initial state (one copy, a select per step): small
    # planar steps run faster peeled, a spatial arm's compile time is mostly those copies.
    peel_first: bool


@runtime_checkable
class System(Protocol):
    """What a kind of plant's module provides (a module satisfies a Protocol by its attributes)."""

    ARM: Any  # the arms it simulates: a class or a union of classes (isinstance's second argument)
    NAME: str
    START_DEPTH: float  # [m] how far inside a surface a start may be
    POSITION_UNIT: tuple[str, float]  # the position channel's display unit and scale from metres
    LOOP_ON_CPU: bool  # a batch of its scenarios runs one lane at a time on CPU (`over_lanes`)
    EFFORT_LIMITED: bool  # commands are clipped at the actuators' limits
    STUDY_COLUMNS: tuple[str, ...]  # what a sweep row adds
    GRADIENT_COST: float  # a value and gradient's cost in losses (studies/budget.py)
    REST_BY_APPROACH: bool  # the held loop's rest is found by rolling out to it (else from the equations at rest)
    FROM_URDF: bool  # its arm is a URDF robot that an identification describes

    def step(self, scn) -> "Step":
        """What the rollout's loop needs (simulation/rollout.py holds only the scan)."""
        ...

    def check(self, scn, step_size: bool = True) -> Any:
        """The eager checks particular to the system (sizes, the start), after validation's common ones."""
        ...

    def step_rate(self, scn) -> Any:
        """The integrator's step-size rule (validation.step_rate)."""
        ...

    def valid_bodies(self, scn) -> Any:
        """Its traced physical rules (a bool)."""
        ...

    def planned_rate(self, arm, batched: bool) -> tuple[float, str]:
        """Integrator steps per second that studies plan with, and the benchmark they come from."""
        ...

    def dof(self, arm) -> int: ...

    def describe(self, arm) -> str: ...

    def gravity(self, arm, q) -> Any: ...

    def start_depth(self, scn) -> Any: ...

    def held(self, scn, t) -> Any:
        """The scenario with its references held at their values at t (for linearising)."""
        ...

    def columns(self, traj) -> list[str]:
        """A trajectory's CSV columns in order."""
        ...

    def sample_width(self, arm) -> int:
        """How many columns a sample has."""
        ...


class Switch(NamedTuple):
    """A held command that changes within its period (control jitter, physics/sensors.py): `before`
    until `at` [s] into the period, then `after`. Only systems with sensors receive one."""

    before: object
    after: object
    at: object


@functools.cache
def kinds() -> tuple:
    from diffforce.simulation import planar_system, spatial_system
    return (planar_system, spatial_system)


def system_of(x) -> System:
    """The System module of a scenario (by its plant's arm) or of an arm."""
    arm = x.plant.arm if hasattr(x, "plant") else x
    for kind in kinds():
        if isinstance(arm, kind.ARM):
            return kind
    raise InputError(f"an arm of type {type(arm).__name__} is no kind of plant diffforce simulates "
                     f"({'; '.join(f'{k.NAME}: ' + ', '.join(c.__name__ for c in typing.get_args(k.ARM) or (k.ARM,)) for k in kinds())})")


def over_lanes(scn, f, *lanes):
    """f over the leading axis of `lanes` (a batch of scenarios of scn's kind, or values to vary scn
    by): vmapped, or one lane at a time (lax.map) on CPU where scn's system says `LOOP_ON_CPU`.

    A vmapped batch of varied robot scenarios holds every field once per lane (the arm's inertias
    included), and a while loop (Newton's) runs every lane as long as the slowest one: on CPU the
    loop runs and compiles faster for a robot (docs/changelog.md has the measurement), while a
    planar arm's step fuses into one kernel that vmap vectorises."""
    if system_of(scn).LOOP_ON_CPU and jax.default_backend() == "cpu":
        return jax.lax.map(lambda args: f(*args), lanes)
    return jax.vmap(f)(*lanes)
