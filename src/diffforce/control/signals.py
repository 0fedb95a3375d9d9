"""Desired trajectories: v_d(t) along the tangent and f_d(t) along the normal."""
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


class Signal(NamedTuple):
    """y(t) = offset + amplitude·sin(omega·t + phase) + rise·(1 - exp(-rate·t)) + Σ_i c_i B(t/h - i).

    Covers the seed's set points (offset), v_d = sin t (amplitude, omega) and f_d = 1 - e^{-t}
    (rise, rate), with closed-form derivatives, as a pytree of arrays that vmap and grad see.
    The last part is a uniform cubic B-spline with coefficients c_i = knots[i] centred at t = i·h
    (h = knot_step): a shaped approach, twice continuously differentiable (the hybrid law needs ÿ),
    that is zero from t = (n + 1)·h on. A part that is None is absent and costs nothing.
    """

    offset: Array
    amplitude: Array
    omega: Array  # [rad/s]
    phase: Array  # [rad]
    rise: Array
    rate: Array  # [1/s]
    knots: Array = None  # (n,) B-spline coefficients [unit of y]
    knot_step: Array = None  # h [s]
    knot_first: Array = None  # index of knots[0] among all coefficients: a window of them (rollouts)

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
        if self.knots is not None:
            index = jnp.arange(self.knots.shape[-1], dtype=t.dtype)
            b, db, ddb = _bspline(t / self.knot_step - (index if self.knot_first is None else index + self.knot_first))
            inv_h = 1.0 / self.knot_step
            y, dy, ddy = y + b @ self.knots, dy + (db @ self.knots) * inv_h, ddy + (ddb @ self.knots) * inv_h**2
        return y, dy, ddy

    def __call__(self, t: Array) -> Array:
        return self.derivatives(t)[0]


KNOT_WINDOW = 5  # coefficients whose bases can be nonzero within one period dt <= knot_step


def knot_windows(sig: Signal, dt, steps: int) -> tuple[Array, Array] | None:
    """Per period k: (first index, the KNOT_WINDOW coefficients from it) that cover [k·dt, (k+1)·dt].

    A rollout hands each step its window instead of all n coefficients, so the time step stays
    narrow: in reverse mode an n-vector of coefficient cotangents would otherwise be accumulated in
    every stage, several times the cost of the step (measured 10.7x the loss against 3.5x).
    """
    if sig.knots is None:
        return None
    n = sig.knots.shape[-1]
    width = min(n, KNOT_WINDOW)
    u = jnp.arange(steps, dtype=sig.knot_step.dtype) * (dt / sig.knot_step)
    first = jnp.clip(jnp.floor(u).astype(jnp.int32) - 1, 0, n - width)
    return first.astype(sig.knot_step.dtype), sig.knots[first[:, None] + jnp.arange(width)]


def _bspline(x):
    """Uniform cubic B-spline B(x) (support |x| < 2, Σ_i B(x - i) = 1) and its first two derivatives."""
    a = jnp.abs(x)
    inner, outer = a < 1, (a >= 1) & (a < 2)
    c = 2.0 - a
    b = jnp.where(inner, 2 / 3 - a**2 + 0.5 * a**3, jnp.where(outer, c**3 / 6, 0.0))
    db = jnp.sign(x) * jnp.where(inner, -2 * a + 1.5 * a**2, jnp.where(outer, -0.5 * c**2, 0.0))
    ddb = jnp.where(inner, -2.0 + 3 * a, jnp.where(outer, c, 0.0))
    return b, db, ddb


def signal(offset=0.0, amplitude=None, omega=1.0, phase=0.0, rise=None, rate=1.0, knots=None, knot_step=0.1) -> Signal:
    """A Signal; the sine part is present when amplitude is given, the rise part when rise is, the
    B-spline when knots (its coefficients) are."""
    f = lambda v: jnp.asarray(v, dtype=float)
    sine = (f(amplitude), f(omega), f(phase)) if amplitude is not None else (None, None, None)
    rising = (f(rise), f(rate)) if rise is not None else (None, None)
    spline = (f(knots), f(knot_step), None) if knots is not None else (None, None, None)
    return Signal(f(offset), *sine, *rising, *spline)


class Reference(NamedTuple):
    """Desired tangent position v_d(t) [m] and normal force f_d(t) [N]."""

    position: Signal
    force: Signal
