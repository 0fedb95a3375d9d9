"""What a spatial arm's controller measures and what its actuators deliver, as a real robot's do.

`Sensors` is an option of every robot scenario (`Scenario.sensors`; None: ideal sensing, the
textbook loop). Each control period (it needs `control = "sampled"`: a sensor is read once per
period) the controller sees

- the wrist force F_m = LPF(F + bias + w) of the contact force F on the tool (world axes), w white
  Gaussian noise of standard deviation `force_noise` per axis, LPF a first-order low-pass at
  `force_cutoff` [Hz] (y_k = y_(k-1) + α (x_k - y_(k-1)), α = 1 - exp(-2π f_c dt); 0: none),
  read `force_delay` periods late; the normal force f_n is n·F_m along the plant surface's normal
  at the tool;
- the joint velocities q̇_m = Q(q̇ + v), v of standard deviation `velocity_noise`, Q quantisation
  to `velocity_quantum` (0: none), passed straight through by derivatives (the gradient of the
  unquantised loop: the rounding's own is 0 almost everywhere);

and the torque it commands reaches the joints through the actuators' torque-rate limit:
τ_k = τ_(k-1) + clip(τ_cmd - τ_(k-1), ±`torque_rate`·dt) (0: none).

The noise is drawn from `seed` and the period's index (jax.random.fold_in): a rollout with a
fixed seed is reproducible bit for bit, and every gain evaluated with the same seed sees the same
noise (common random numbers: the gradient of an expected loss over seeds is meaningful).
"""
import dataclasses

import jax
import jax.numpy as jnp
from jax import Array

from diffforce.fields import NON_NEGATIVE, Field, Rule

INTEGER = Rule(lambda v: (v >= 0) & (v == jnp.round(v)), "a whole number >= 0")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sensors:
    force_noise: Array  # [N] standard deviation per axis
    force_bias: Array  # (3,) [N] world axes
    force_cutoff: Array  # [Hz]; 0: no filter
    velocity_noise: Array  # [rad/s or m/s]
    velocity_quantum: Array  # [rad/s or m/s]; 0: none
    torque_rate: Array  # [N m/s or N/s]; 0: no limit
    seed: Array  # the noise's seed (a whole number)
    force_delay: int = dataclasses.field(default=0, metadata=dict(static=True))  # control periods

    def replace(self, **changes) -> "Sensors":
        return dataclasses.replace(self, **changes)

    def fields(self) -> tuple[Field, ...]:
        return (Field("force_noise", ("force_noise",), "N", "standard deviation of the wrist force sensor's noise, per axis",
                      NON_NEGATIVE),
                *(Field(f"force_bias_{c}", ("force_bias", k), "N", f"the wrist force sensor's bias along world {c}")
                  for k, c in enumerate("xyz")),
                Field("force_cutoff", ("force_cutoff",), "Hz", "cut-off of the wrist force's first-order low-pass (0: none)",
                      NON_NEGATIVE),
                Field("velocity_noise", ("velocity_noise",), "rad/s", "standard deviation of the joint velocity noise",
                      NON_NEGATIVE),
                Field("velocity_quantum", ("velocity_quantum",), "rad/s", "quantisation step of the joint velocities (0: none)",
                      NON_NEGATIVE),
                Field("torque_rate", ("torque_rate",), "N m/s", "the actuators' torque-rate limit (0: none)", NON_NEGATIVE),
                Field("seed", ("seed",), "", "seed of the sensors' noise", INTEGER))


def sensors(force_noise=0.0, force_bias=(0.0, 0.0, 0.0), force_cutoff=0.0, force_delay: int = 0,
            velocity_noise=0.0, velocity_quantum=0.0, torque_rate=0.0, seed=0) -> Sensors:
    """Sensors and actuators; the defaults are ideal (no noise, bias, filter, delay or limit)."""
    f = lambda x: jnp.asarray(x, float)
    if not (isinstance(force_delay, int) and force_delay >= 0):
        from diffforce.errors import InputError
        raise InputError(f"force_delay={force_delay!r}: must be a whole number of control periods >= 0")
    return Sensors(f(force_noise), f(force_bias), f(force_cutoff), f(velocity_noise), f(velocity_quantum),
                   f(torque_rate), f(seed), force_delay)


def initial(s: Sensors, force0: Array, tau0: Array) -> tuple:
    """The sensors' memory at the start: the filter at the first reading, the delay line full of
    it, the actuators at the first command (all floats: the loop's linearisation ravels them)."""
    return (force0, (force0,) * s.force_delay, tau0)


def _noise(s: Sensors, k, shape, which: int):
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(s.seed.astype(jnp.uint32)), k), which)
    return jax.random.normal(key, shape, dtype=s.force_noise.dtype)


def read(s: Sensors, memory: tuple, force: Array, dq: Array, dt, k) -> tuple:
    """(the measured force (3,), the measured q̇ (n,), the memory after period k's reading)."""
    filtered, line, tau = memory
    raw = force + s.force_bias + s.force_noise * _noise(s, k, force.shape, 0)
    alpha = jnp.where(s.force_cutoff > 0, 1.0 - jnp.exp(-2.0 * jnp.pi * s.force_cutoff * dt), 1.0)
    filtered = filtered + alpha * (raw - filtered)
    if s.force_delay:
        measured, line = line[0], (*line[1:], filtered)
    else:
        measured = filtered
    v = dq + s.velocity_noise * _noise(s, k, dq.shape, 1)
    quantum = jnp.where(s.velocity_quantum > 0, s.velocity_quantum, 1.0)
    rounded = jnp.where(s.velocity_quantum > 0, jnp.round(v / quantum) * quantum, v)
    v = v + jax.lax.stop_gradient(rounded - v)  # straight through
    return measured, v, (filtered, line, tau)


def actuate(s: Sensors, memory: tuple, command: Array, dt) -> tuple:
    """(the torque the joints get, the memory): the command through the torque-rate limit."""
    filtered, line, tau = memory
    step = jnp.where(s.torque_rate > 0, s.torque_rate * dt, jnp.inf)
    tau = tau + jnp.clip(command - tau, -step, step)
    return tau, (filtered, line, tau)
