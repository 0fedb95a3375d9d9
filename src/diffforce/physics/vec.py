"""Vec2: a 2-vector as a pair of scalars.

XLA on CPU fuses a time step written in scalars into a few kernels, while the same step on (2,)
arrays splits into one kernel per stack/slice (measured: 0.46 ms vs 7.7 ms for 10⁴ RK4 steps), so
the physics is written on pairs. Vec2 is a pytree: jvp, vjp, jacfwd and vmap see its two leaves.
"""
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


def _parts(other):
    return (other[0], other[1]) if isinstance(other, Vec2) else (other, other)


class Vec2(NamedTuple):
    """Two scalars with elementwise arithmetic (tuple concatenation is not available)."""

    first: Array
    second: Array

    def __add__(self, other):
        o0, o1 = _parts(other)
        return Vec2(self[0] + o0, self[1] + o1)

    __radd__ = __add__

    def __sub__(self, other):
        o0, o1 = _parts(other)
        return Vec2(self[0] - o0, self[1] - o1)

    def __rsub__(self, other):
        o0, o1 = _parts(other)
        return Vec2(o0 - self[0], o1 - self[1])

    def __mul__(self, other):
        o0, o1 = _parts(other)
        return Vec2(self[0] * o0, self[1] * o1)

    __rmul__ = __mul__

    def __truediv__(self, other):
        o0, o1 = _parts(other)
        return Vec2(self[0] / o0, self[1] / o1)

    def __neg__(self):
        return Vec2(-self[0], -self[1])

    def array(self) -> Array:
        """(2,) array of the pair."""
        return jnp.stack([self[0], self[1]])

    @classmethod
    def of(cls, x) -> "Vec2":
        """Vec2 from anything indexable with two entries (a (2,) array, a list)."""
        x = jnp.asarray(x)
        return cls(x[0], x[1])


def matvec(A, x) -> Vec2:
    """A x for a 2×2 A given as rows."""
    return Vec2(A[0][0] * x[0] + A[0][1] * x[1], A[1][0] * x[0] + A[1][1] * x[1])


def solve2(A, b) -> Vec2:
    """A⁻¹ b for a 2×2 A given as rows, by Cramer's rule."""
    det = A[0][0] * A[1][1] - A[0][1] * A[1][0]
    return Vec2(A[1][1] * b[0] - A[0][1] * b[1], A[0][0] * b[1] - A[1][0] * b[0]) / det


def inverse2(A):
    """A⁻¹ as rows, for a 2×2 A given as rows with nonzero diagonal (a mass matrix). The diagonal is
    written through Schur complements, 1/(a - b c/d), so that a diagonal A gives exactly 1/a, 1/d."""
    (a, b), (c, d) = A
    det = a * d - b * c
    return (Vec2(1.0 / (a - b * c / d), -b / det), Vec2(-c / det, 1.0 / (d - b * c / a)))
