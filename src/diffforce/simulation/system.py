"""The kinds of plant diffforce simulates, behind one protocol: a `System` is a module that says,
for scenarios whose arm is its `ARM`, everything the layers above the physics ask of a plant:

- `step(scn) -> Step`: what the rollout's loop needs (simulation/rollout.py holds only the scan);
- `check(scn, step_size)`: the eager checks particular to the system (its sizes, its start: inside
  a surface, beyond a joint limit, near a singularity), after validation's common ones;
- `step_rate(scn)`: the integrator's step-size rule; `valid_bodies(scn)`: its traced physical rules;
- `planned_rate(arm, batched)`: the integrator steps per second that studies plan with, and the
  benchmark they come from; `GRADIENT_COST`: a value and gradient's cost in losses;
- `REST_BY_APPROACH`: whether the held loop's rest is found by rolling out to it (else solved from
  the equations of motion: `continuous_field(scn)`, the continuously controlled loop's field);
  `FROM_URDF`: whether its arm is a URDF robot that an identification describes;
- `NAME`; `dof(arm)`, `describe(arm)`, `gravity(arm, q)`, `start_depth(scn)`, `held(scn, t)` (the
  references held at t, for linearising);
- `columns(traj)`: a trajectory's CSV columns in order; `sample_width(arm)`: how many; and
  `study_columns`: what a sweep row adds; `effort_limited`: whether commands are clipped;
- `START_DEPTH` [m]: how far inside a surface a start may be; `POSITION_UNIT`: the position
  channel's display unit and scale; `LOOP_ON_CPU`: whether a batch of its scenarios runs one
  lane at a time on CPU (`over_lanes`).

`planar_system` (the seed's two-link arms) and `spatial_system` (URDF arms) implement it;
`system_of(scn or arm)` is the one dispatch. A third kind of plant (a mobile manipulator, a cable
robot) is one new module implementing the protocol and one line in `kinds()`.
"""
import functools
from typing import Callable, NamedTuple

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


def system_of(x):
    """The System module of a scenario (by its plant's arm) or of an arm."""
    arm = x.plant.arm if hasattr(x, "plant") else x
    for kind in kinds():
        if isinstance(arm, kind.ARM):
            return kind
    raise InputError(f"an arm of type {type(arm).__name__} is no kind of plant diffforce simulates "
                     f"({', '.join(k.ARM.__name__ for k in kinds())})")


def over_lanes(scn, f, *lanes):
    """f over the leading axis of `lanes` (a batch of scenarios of scn's kind, or values to vary scn
    by): vmapped, or one lane at a time (lax.map) on CPU where scn's system says `LOOP_ON_CPU`.

    A vmapped batch of varied robot scenarios holds every field once per lane (the arm's inertias
    included), and a while loop (Newton's) runs every lane as long as the slowest one. On the Panda
    press (measured, CPU), 41 margins ran in 1.8 s in the loop against 4.3 s vmapped and compiled in
    45 s against 57 s; the 6 plants' tuning loss and gradient ran in 0.62 s against 0.70 s and
    compiled in 75 s against 190 s. A planar arm's step fuses into one kernel that vmap vectorises."""
    if system_of(scn).LOOP_ON_CPU and jax.default_backend() == "cpu":
        return jax.lax.map(lambda args: f(*args), lanes)
    return jax.vmap(f)(*lanes)
