"""What a spatial arm's controller measures and what its actuators deliver, as a real robot's do.

`Sensors` is an option of every robot scenario (`Scenario.sensors`; None: ideal sensing, the
textbook loop). It needs `control = "sampled"`: each control period k (t_k = k·dt) the controller
reads

- the wrist force F_m: the contact force F on the tool (world axes) plus `force_bias` plus white
  Gaussian noise of standard deviation `force_noise` per axis, through a low-pass at `force_cutoff`
  [Hz] (0: none) of order `force_order`, sampled by the sensor at `force_rate` [Hz] (0: every
  control period; at most the control rate, since the controller reads it once a period) and held
  between its samples, read `force_delay` periods late. The first order is the exact discretisation
  of 1/(1 + s/ω_c): y ← y + α (x - y), α = 1 - exp(-2π f_c T_s); the second a Butterworth biquad by
  the bilinear transform prewarped to f_c (what scipy.signal.butter(2, f_c, fs=1/T_s) designs); f_c of
  either order below the sensor's Nyquist frequency 1/(2 T_s). T_s is the sensor's period, max(dt, 1/force_rate). The
  filter starts settled at the first reading (the sensor was on before the rollout). The normal
  force f_n is n·F_m along the plant surface's normal at the tool;
- the joint positions q_m = Q(q) rounded to the encoders' `position_quantum` (0: none; at most
  MAX_POSITION_QUANTUM);
- the joint velocities q̇_m = Q(v̂ + w): the velocity sensor's q̇ when `velocity_cutoff` is 0, else
  v̂ the finite differences (q_m,k - q_m,k-1)/dt through a first-order low-pass at
  `velocity_cutoff` [Hz] (below the control Nyquist frequency 1/(2 dt)); w of standard deviation `velocity_noise`, Q rounding to
  `velocity_quantum` (0: none).

Every rounding passes derivatives straight through (the gradient of the unrounded loop: the
rounding's own is 0 almost everywhere).

The command reaches the joints through the actuators: the torque-rate limit
τ_c ← τ_c + clip(τ_cmd - τ_c, ±`torque_rate`·dt) (0: none), the drive's resolution `torque_quantum`
(0: none), its first-order torque bandwidth `torque_bandwidth` [Hz] (τ_l ← τ_l + α (Q(τ_c) - τ_l),
0: none) and white torque noise of standard deviation `torque_noise`. With `control_jitter` [s] (None:
absent) each new command takes effect δ_k late, δ_k uniform on [0, control_jitter] (at most dt): the
period runs δ_k on the previous command, then the rest on the new one (the rollout integrates the
two pieces apart).

The noise is drawn from `seed` and the period's index (jax.random.fold_in): a rollout with a
fixed seed is reproducible bit for bit, and every gain evaluated with the same seed sees the same
noise (common random numbers: the gradient of an expected loss over seeds is meaningful).
"""
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.errors import InputError
from diffforce.fields import NON_NEGATIVE, Field, Rule

INTEGER = Rule(lambda v: (v >= 0) & (v == jnp.round(v)), "a whole number >= 0")
FORCE_ORDERS = (1, 2)
# the noise's channels: one independent stream each, per period
_FORCE, _VELOCITY, _TORQUE, _JITTER = range(4)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Sensors:
    force_noise: Array  # [N] standard deviation per axis
    force_bias: Array  # (3,) [N] world axes
    force_cutoff: Array  # [Hz]; 0: no filter
    force_rate: Array  # [Hz] the sensor's own sampling rate; 0: every control period
    position_quantum: Array  # [rad or m]; 0: none
    velocity_cutoff: Array  # [Hz]; 0: the velocity sensor, else filtered differences of positions
    velocity_noise: Array  # [rad/s or m/s]
    velocity_quantum: Array  # [rad/s or m/s]; 0: none
    torque_rate: Array  # [N m/s or N/s]; 0: no limit
    torque_quantum: Array  # [N m or N]; 0: none
    torque_bandwidth: Array  # [Hz]; 0: instantaneous
    torque_noise: Array  # [N m or N] standard deviation
    seed: Array  # the noise's seed (a whole number)
    control_jitter: Array | None = None  # [s] largest lateness of a command; None: absent (no split periods)
    force_delay: int = dataclasses.field(default=0, metadata=dict(static=True))  # control periods
    force_order: int = dataclasses.field(default=1, metadata=dict(static=True))  # of the low-pass

    def replace(self, **changes) -> "Sensors":
        return dataclasses.replace(self, **changes)

    def fields(self) -> tuple[Field, ...]:
        rows = (("force_noise", "N", "standard deviation of the wrist force sensor's noise, per axis"),
                ("force_cutoff", "Hz", f"cut-off of the wrist force's order-{self.force_order} low-pass (0: none)"),
                ("force_rate", "Hz", "the wrist force sensor's sampling rate (0: every control period)"),
                ("position_quantum", "rad", "the joint encoders' resolution (0: none)"),
                ("velocity_cutoff", "Hz", "cut-off of the filtered position differences that estimate the joint "
                                          "velocities (0: the velocity sensor)"),
                ("velocity_noise", "rad/s", "standard deviation of the joint velocity noise"),
                ("velocity_quantum", "rad/s", "quantisation step of the joint velocities (0: none)"),
                ("torque_rate", "N m/s", "the actuators' torque-rate limit (0: none)"),
                ("torque_quantum", "N m", "the drives' torque resolution (0: none)"),
                ("torque_bandwidth", "Hz", "the drives' first-order torque bandwidth (0: instantaneous)"),
                ("torque_noise", "N m", "standard deviation of the joint torque noise"))
        fields = [Field(name, (name,), unit, text, NON_NEGATIVE) for name, unit, text in rows]
        fields[1:1] = [Field(f"force_bias_{c}", ("force_bias", k), "N", f"the wrist force sensor's bias along world {c}")
                       for k, c in enumerate("xyz")]
        if self.control_jitter is not None:
            fields.append(Field("control_jitter", ("control_jitter",), "s",
                                "largest lateness of a command within its period (at most dt)", NON_NEGATIVE))
        return (*fields, Field("seed", ("seed",), "", "seed of the sensors' noise", INTEGER))


def sensors(force_noise=0.0, force_bias=(0.0, 0.0, 0.0), force_cutoff=0.0, force_order: int = 1, force_rate=0.0,
            force_delay: int = 0, position_quantum=0.0, velocity_cutoff=0.0, velocity_noise=0.0, velocity_quantum=0.0,
            torque_rate=0.0, torque_quantum=0.0, torque_bandwidth=0.0, torque_noise=0.0, control_jitter=None,
            seed=0) -> Sensors:
    """Sensors and actuators; the defaults are ideal (no noise, bias, filter, delay, limit or jitter)."""
    f = lambda x: jnp.asarray(x, float)
    if not (isinstance(force_delay, int) and force_delay >= 0):
        raise InputError(f"force_delay={force_delay!r}: must be a whole number of control periods >= 0")
    if force_order not in FORCE_ORDERS:
        raise InputError(f"force_order={force_order!r}: the wrist force's low-pass is of order 1 or 2")
    return Sensors(f(force_noise), f(force_bias), f(force_cutoff), f(force_rate), f(position_quantum),
                   f(velocity_cutoff), f(velocity_noise), f(velocity_quantum), f(torque_rate), f(torque_quantum),
                   f(torque_bandwidth), f(torque_noise), f(seed), None if control_jitter is None else f(control_jitter),
                   force_delay, force_order)


class Memory(NamedTuple):
    """The sensors' and actuators' state between periods (all floats: the loop's linearisation
    ravels them)."""

    force_filter: Array  # (2, 3) the low-pass's state (order 1: its output in row 0)
    force_held: Array  # (3,) the sensor's last sample, held between samples
    force_line: tuple  # force_delay readings, oldest first
    position: Array  # (n,) the last measured joint positions
    velocity: Array  # (n,) the filtered differences
    commanded: Array  # (n,) the rate limiter's output
    lagged: Array  # (n,) the drives' output before their noise


# The coarsest encoder resolution taken [rad or m]: 0.57° (a 10-bit encoder on the joint; robot
# joints have 17 bits or more). Coarser is a typo of units, and its rounding alone moves the
# measured start far enough from the true one to make the loop diverge at once.
MAX_POSITION_QUANTUM = 0.01


def _rules(s: Sensors, dt) -> list:
    """(name, unit, value, ok, allowed) of the rules between the sensors' levels and the control period;
    ok works on concrete and traced values alike, so check (with messages) and valid (traced) apply
    the same rules. allowed is a function of the concrete dt, for the message."""
    nyquist = 0.5 / _period(s, dt)
    rows = [("force_rate", "Hz", s.force_rate, s.force_rate * dt <= 1.0 + 1e-9,
             lambda dt: f"<= the control rate, 1/dt = {1.0 / dt:.6g} Hz (0: every control period; the controller "
                        "reads a faster sensor once per period all the same, so give 0)"),
            ("force_cutoff", "Hz", s.force_cutoff, s.force_cutoff < nyquist,
             lambda dt: f"below the force sensor's Nyquist frequency, {float(np.min(nyquist)):.6g} Hz (1/(2 T_s), "
                        "T_s = max(dt, 1/force_rate); 0: no filter)"),
            ("velocity_cutoff", "Hz", s.velocity_cutoff, s.velocity_cutoff < 0.5 / dt,
             lambda dt: f"below the control rate's Nyquist frequency, {0.5 / dt:.6g} Hz (1/(2 dt); 0: the "
                        "velocity sensor)"),
            ("position_quantum", "rad", s.position_quantum, s.position_quantum <= MAX_POSITION_QUANTUM,
             lambda dt: f"<= {MAX_POSITION_QUANTUM} rad (or m: an encoder's resolution; 0: none)")]
    if s.control_jitter is not None:
        rows.append(("control_jitter", "s", s.control_jitter, s.control_jitter <= dt,
                     lambda dt: f"<= dt ({dt:g} s; longer lateness is a whole-period delay)"))
    return rows


def check(s: Sensors, dt) -> None:
    """The rules between a sensor's levels and the control period, eagerly, naming the parameter."""
    if dt is None:  # a traced period: valid() rules it
        return
    try:
        rows = [(name, unit, np.asarray(value, float), np.asarray(ok), allowed)
                for name, unit, value, ok, allowed in _rules(s, dt)]
        dt = float(np.min(np.asarray(dt, float)))
    except jax.errors.TracerArrayConversionError:  # traced levels: valid() rules them
        return
    for name, unit, value, ok, allowed in rows:
        if not np.all(ok):
            shown = value.item() if value.size == 1 else value.tolist()
            raise InputError(f"{name}={shown!r} {unit} is invalid: must be {allowed(dt)}")


def valid(s: Sensors, dt) -> Array:
    """check()'s rules, traced."""
    ok = jnp.ones((), bool)
    for _, _, _, rule, _ in _rules(s, dt):
        ok = ok & jnp.all(rule)
    return ok


def _period(s: Sensors, dt):
    """The sensor's sampling period T_s: at least the control period."""
    return jnp.maximum(dt, jnp.where(s.force_rate > 0, 1.0 / jnp.where(s.force_rate > 0, s.force_rate, 1.0), dt))


def _biquad(s: Sensors, period):
    """(b0, b1, b2, a1, a2) of the second-order Butterworth low-pass at force_cutoff, sampled at period."""
    K = jnp.tan(jnp.pi * s.force_cutoff * period)
    norm = 1.0 / (1.0 + jnp.sqrt(2.0) * K + K * K)
    b0 = K * K * norm
    return b0, 2.0 * b0, b0, 2.0 * (K * K - 1.0) * norm, (1.0 - jnp.sqrt(2.0) * K + K * K) * norm


def _filtered(s: Sensors, state, x, period):
    """(the low-pass's output, its state) for the input x; its cut-off 0 passes x through."""
    on = s.force_cutoff > 0
    if s.force_order == 1:
        alpha = jnp.where(on, 1.0 - jnp.exp(-2.0 * jnp.pi * s.force_cutoff * period), 1.0)
        y = state[0] + alpha * (x - state[0])
        return y, state.at[0].set(y)
    b0, b1, b2, a1, a2 = _biquad(s, jnp.where(on, period, 0.0))  # transposed direct form II
    y = b0 * x + state[0]
    z = jnp.stack([b1 * x - a1 * y + state[1], b2 * x - a2 * y])
    return jnp.where(on, y, x), jnp.where(on, z, state)


def _settled(s: Sensors, x, period):
    """The low-pass's state at rest on the input x."""
    if s.force_order == 1:
        return jnp.stack([x, jnp.zeros_like(x)])
    b0, _, b2, _, a2 = _biquad(s, period)
    return jnp.stack([(1.0 - b0) * x, (b2 - a2) * x])


def _noise(s: Sensors, k, shape, channel: int, uniform: bool = False):
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(s.seed.astype(jnp.uint32)), k), channel)
    dtype = s.force_noise.dtype
    return jax.random.uniform(key, shape, dtype) if uniform else jax.random.normal(key, shape, dtype)


def _rounded(x, quantum):
    """x rounded to quantum (0: none), its derivative passed straight through."""
    step = jnp.where(quantum > 0, quantum, 1.0)
    return x + jax.lax.stop_gradient(jnp.where(quantum > 0, jnp.round(x / step) * step, x) - x)


def initial(s: Sensors, force0: Array, q0: Array, dq0: Array, tau0: Array, dt) -> Memory:
    """The memory at the start: the force filter settled at the first noiseless reading, the delay
    line full of it, the velocity estimate at q̇_0 (the positions a period before at q̇_0, so the
    first difference is q̇_0), the actuators at the first command."""
    reading = force0 + s.force_bias
    settled = _settled(s, reading, _period(s, dt))
    before = _rounded(q0 - dq0 * dt, s.position_quantum)
    return Memory(settled, reading, (reading,) * s.force_delay, before, dq0, tau0, tau0)


def read(s: Sensors, memory: Memory, force: Array, q: Array, dq: Array, dt, k) -> tuple:
    """(the measured force (3,), the measured q (n,), the measured q̇ (n,), the memory) at period k."""
    period = _period(s, dt)
    tick = k.astype(period.dtype) if hasattr(k, "astype") else jnp.asarray(k, period.dtype)
    # the sensor samples when its clock passes a whole period (every control period at or above the control rate)
    clock = lambda i: jnp.floor(i * dt / period + 1e-9)
    sampled = clock(tick) > clock(tick - 1.0)
    raw = force + s.force_bias + s.force_noise * _noise(s, k, force.shape, _FORCE)
    y, state = _filtered(s, memory.force_filter, raw, period)
    held = jnp.where(sampled, y, memory.force_held)
    state = jnp.where(sampled, state, memory.force_filter)
    line = memory.force_line
    if s.force_delay:
        measured, line = line[0], (*line[1:], held)
    else:
        measured = held
    q_m = _rounded(q, s.position_quantum)
    alpha = 1.0 - jnp.exp(-2.0 * jnp.pi * s.velocity_cutoff * dt)
    velocity = memory.velocity + alpha * ((q_m - memory.position) / dt - memory.velocity)
    estimate = jnp.where(s.velocity_cutoff > 0, velocity, dq) + s.velocity_noise * _noise(s, k, dq.shape, _VELOCITY)
    memory = memory._replace(force_filter=state, force_held=held, force_line=line, position=q_m, velocity=velocity)
    return measured, q_m, _rounded(estimate, s.velocity_quantum), memory


def actuate(s: Sensors, memory: Memory, command: Array, dt, k) -> tuple:
    """(the torque the joints get, the memory): the command through the rate limit, the drives'
    resolution and bandwidth, and their noise."""
    step = jnp.where(s.torque_rate > 0, s.torque_rate * dt, jnp.inf)
    commanded = memory.commanded + jnp.clip(command - memory.commanded, -step, step)
    alpha = jnp.where(s.torque_bandwidth > 0, 1.0 - jnp.exp(-2.0 * jnp.pi * s.torque_bandwidth * dt), 1.0)
    lagged = memory.lagged + alpha * (_rounded(commanded, s.torque_quantum) - memory.lagged)
    tau = lagged + s.torque_noise * _noise(s, k, command.shape, _TORQUE)
    return tau, memory._replace(commanded=commanded, lagged=lagged)


def lateness(s: Sensors, k, dt):
    """How late period k's command takes effect [s]: uniform on [0, control_jitter], at most dt."""
    return jnp.minimum(s.control_jitter * _noise(s, k, (), _JITTER, uniform=True), dt)
