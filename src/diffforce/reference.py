"""Desired trajectories: v_d(t) along the tangent and f_d(t) along the normal."""
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class Signal(NamedTuple):
    """y(t) = offset + amplitude·sin(omega·t + phase) + rise·(1 - exp(-rate·t)).

    Covers the seed's set points (offset), v_d = sin t (amplitude, omega) and f_d = 1 - e^{-t}
    (rise, rate), with closed-form derivatives, as a pytree of arrays that vmap and grad see.
    A sine or rise part that is None is absent and costs nothing in the compiled step.
    """

    offset: Array
    amplitude: Array
    omega: Array  # [rad/s]
    phase: Array  # [rad]
    rise: Array
    rate: Array  # [1/s]

    def derivatives(self, t: Array) -> tuple[Array, Array, Array]:
        """(y, ẏ, ÿ) at time t [s]."""
        y, dy, ddy = self.offset + jnp.zeros_like(t), jnp.zeros_like(t), jnp.zeros_like(t)
        if self.amplitude is not None:
            s = jnp.sin(self.omega * t + self.phase)
            c = jnp.cos(self.omega * t + self.phase)
            y, dy, ddy = y + self.amplitude * s, dy + self.amplitude * self.omega * c, ddy - self.amplitude * self.omega**2 * s
        if self.rise is not None:
            e = jnp.exp(-self.rate * t)
            y, dy, ddy = y + self.rise * (1.0 - e), dy + self.rise * self.rate * e, ddy - self.rise * self.rate**2 * e
        return y, dy, ddy

    def __call__(self, t: Array) -> Array:
        return self.derivatives(t)[0]


def signal(offset=0.0, amplitude=None, omega=1.0, phase=0.0, rise=None, rate=1.0) -> Signal:
    """A Signal; the sine part is present when amplitude is given, the rise part when rise is."""
    f = lambda v: jnp.asarray(v, dtype=float)
    sine = (f(amplitude), f(omega), f(phase)) if amplitude is not None else (None, None, None)
    rising = (f(rise), f(rate)) if rise is not None else (None, None)
    return Signal(f(offset), *sine, *rising)


class Reference(NamedTuple):
    """Desired tangent position v_d(t) [m] and normal force f_d(t) [N]."""

    position: Signal
    force: Signal
