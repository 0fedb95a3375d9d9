"""runtime.CompileClock: the time JAX spends making programs, apart from running them."""
import time

import jax
import jax.numpy as jnp

from diffforce import runtime


def test_the_clock_counts_making_a_program_and_not_running_it():
    def slow_to_run(x):  # small to compile, long to run: a loop of a million steps
        return jax.lax.fori_loop(0, 1_000_000, lambda i, y: jnp.sin(y) + 1e-9 * i, x)
    f = jax.jit(slow_to_run)
    x = jnp.asarray(0.5)
    with runtime.CompileClock() as making:
        f(x).block_until_ready()
    assert making.seconds > 0
    t0 = time.perf_counter()
    with runtime.CompileClock() as running, runtime.CompileClock() as nested:
        f(x).block_until_ready()
    ran = time.perf_counter() - t0
    assert running.seconds == nested.seconds == 0.0 and ran > 0.0  # in memory: nothing made, only run
    with runtime.CompileClock() as again:
        jax.jit(lambda y: slow_to_run(y) * 2)(x).block_until_ready()  # a new program: made again
    assert again.seconds > 0 and making.seconds > 0
