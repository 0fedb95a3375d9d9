"""The scenario: plant, controller, reference, initial state and the static rollout configuration.

`Scenario` is a pytree: its arrays (plant, gains, model, reference, initial state, dt) are traced,
so new values never recompile; its static fields (steps, integrator, control timing, spring law)
select what gets compiled.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control import controllers
from diffforce.control.controllers import Model
from diffforce.control.signals import Reference
from diffforce.errors import InputError
from diffforce.modes import CONTROL_TIMINGS, INTEGRATORS  # noqa: F401 (re-exported)
from diffforce.physics.plant import Plant


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scenario:
    """Everything one rollout needs.

    Arguments:
        plant: the true arm, surface and environment.
        gains: StiffnessGains or HybridGains; their type selects the control law.
        model: the controller's model (arm, surface, contact: the plant's shape), by default equal to the plant's.
        reference: desired v_d(t) [m] and f_d(t) [N].
        q0, dq0: (2,) initial joint positions [m] and velocities [m/s].
        dt: sample period [s]: one control period, and the spacing of recorded samples.
        steps: number of periods N (static); the rollout covers [0, N·dt].
        integrator: "rk4" or "semi_implicit_euler" (static).
        control: "continuous" (controller inside every integrator stage) or "sampled" (zero-order
            hold over each period) (static).
        delay: whole periods of delay of the sampled controller (static).
        substeps: integrator steps per period, for stiff environments (static).
        spring: "one_sided" (pushes only, default) or "two_sided" (the seed's eq. (1) literally).
        name: label of the scenario (static).
        source: the scenario file it came from, as JSON: its resolved [robot] table and its description (static; to_file).
        sensors: what a robot's controller measures and its actuators deliver (physics/sensors.py:
            noise, bias, low-pass, delay, quantisation, torque-rate limit); None: ideal.
    """

    plant: Plant
    gains: controllers.Gains
    model: Model
    reference: Reference
    q0: Array
    dq0: Array
    dt: Array
    steps: int = dataclasses.field(metadata=dict(static=True))
    integrator: str = dataclasses.field(default="rk4", metadata=dict(static=True))
    control: str = dataclasses.field(default="continuous", metadata=dict(static=True))
    delay: int = dataclasses.field(default=0, metadata=dict(static=True))
    substeps: int = dataclasses.field(default=1, metadata=dict(static=True))
    spring: str = dataclasses.field(default="one_sided", metadata=dict(static=True))
    name: str = dataclasses.field(default="custom", metadata=dict(static=True))
    # the [robot] table of the scenario file it was read from (JSON), for to_file; None otherwise
    source: str | None = dataclasses.field(default=None, metadata=dict(static=True), repr=False)
    sensors: object = None  # physics.sensors.Sensors | None

    def replace(self, **changes) -> "Scenario":
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_file(cls, path, **static) -> "Scenario":
        """The scenario of a scenario file (docs/scenarios.md); static options replace the file's."""
        from diffforce.simulation import scenario_file
        return scenario_file.load(path, **static)

    def to_file(self, path, robot: dict | None = None, description: str | None = None):
        """Write this robot scenario as a scenario file that reads back to the same values."""
        from diffforce.simulation import scenario_file
        return scenario_file.to_file(self, path, robot, description)

    @property
    def duration(self) -> float:
        return float(self.dt) * self.steps

    def astype(self, dtype) -> "Scenario":
        """The same scenario with every floating-point array cast to dtype (float32 runs)."""
        return jax.tree.map(lambda x: jnp.asarray(x, dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, self)



def steps_for(duration: float, dt: float) -> int:
    """Number of periods dt in duration, which must be a whole multiple of dt."""
    for pname, value in (("duration", duration), ("dt", dt)):
        if isinstance(value, bool) or not isinstance(value, int | float | np.number) or not (np.isfinite(value) and value > 0):
            raise InputError(f"{pname}={value!r}: must be a positive finite number of seconds")
    steps = round(duration / dt)
    if steps < 1 or abs(steps * dt - duration) > 1e-9 * max(duration, 1.0):
        raise InputError(f"duration={duration!r} must be a whole positive multiple of dt={dt!r}")
    return steps

