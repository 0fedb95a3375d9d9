"""One step of the integrators over h for the vector field (t, q, q̇) -> (q̇, q̈).

States support + and scalar · (the planar arms' pairs of scalars; spatial arms' arrays, which the
loop form needs). RK4's four stages are unrolled for small graphs (the planar arms: XLA fuses the
whole step into one kernel) or run as a `lax.scan` for large ones (a spatial arm's stage holds CRBA,
RNEA and a Cholesky solve: unrolled, a Panda rollout compiled in 55 s; as a loop in 5 s, as fast).
"""
import jax
import jax.numpy as jnp

_RK4_NODES = (0.0, 0.5, 0.5, 1.0)
_RK4_WEIGHTS = (1 / 6, 1 / 3, 1 / 3, 1 / 6)


def rk4(field, t, q, dq, h, as_loop: bool = False):
    """The classical fourth-order Runge-Kutta step; as_loop runs the stages as a `lax.scan`."""
    if not as_loop:
        k1 = field(t, q, dq)
        k2 = field(t + h / 2, q + h / 2 * k1[0], dq + h / 2 * k1[1])
        k3 = field(t + h / 2, q + h / 2 * k2[0], dq + h / 2 * k2[1])
        k4 = field(t + h, q + h * k3[0], dq + h * k3[1])
        sixth = h * (1 / 6)  # a multiply: XLA keeps h / 6 a division, which splits the fused step
        return (q + sixth * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
                dq + sixth * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]))

    def stage(carry, coefficients):
        kq, kv, sq, sv = carry
        node, weight = coefficients
        kq, kv = field(t + h * node, q + (h * node) * kq, dq + (h * node) * kv)
        return (kq, kv, sq + weight * kq, sv + weight * kv), None

    zero = jnp.zeros_like(q)
    coefficients = (jnp.asarray(_RK4_NODES, q.dtype), jnp.asarray(_RK4_WEIGHTS, q.dtype))
    (_, _, sq, sv), _ = jax.lax.scan(stage, (zero, zero, zero, zero), coefficients)
    return q + h * sq, dq + h * sv


def semi_implicit_euler(field, t, q, dq, h, as_loop: bool = False):
    dq = dq + h * field(t, q, dq)[1]
    return q + h * dq, dq


INTEGRATOR_STEPS = {"rk4": rk4, "semi_implicit_euler": semi_implicit_euler}


def integrate_period(scn, field, t, q, dq, as_loop: bool, span=None, steps: int | None = None):
    """One control period dt (or `span` of it) of the vector field in scn.substeps (or `steps`)
    steps of scn.integrator; as_loop keeps one copy of a large step in the graph (a spatial arm's),
    else the small steps are unrolled."""
    step = INTEGRATOR_STEPS[scn.integrator]
    n = scn.substeps if steps is None else steps
    h = (scn.dt if span is None else span) * (1 / n)
    if as_loop and n > 1:
        return jax.lax.fori_loop(0, n, lambda i, x: step(field, t + i * h, *x, h, as_loop), (q, dq))
    for i in range(n):  # static and small: unrolled
        q, dq = step(field, t + i * h, q, dq, h, as_loop)
    return q, dq
