"""program_store.CompileClock: the time JAX spends making programs, apart from running them; and
runtime.free_programs, which lets them go."""
import time

import jax
import jax.numpy as jnp

from diffforce import program_store, runtime
from diffforce.analysis import stability


def test_the_clock_counts_making_a_program_and_not_running_it():
    def slow_to_run(x):  # small to compile, long to run: a loop of a million steps
        return jax.lax.fori_loop(0, 1_000_000, lambda i, y: jnp.sin(y) + 1e-9 * i, x)
    f = jax.jit(slow_to_run)
    x = jnp.asarray(0.5)
    with program_store.CompileClock() as making:
        f(x).block_until_ready()
    assert making.seconds > 0
    t0 = time.perf_counter()
    with program_store.CompileClock() as running, program_store.CompileClock() as nested:
        f(x).block_until_ready()
    ran = time.perf_counter() - t0
    assert running.seconds == nested.seconds == 0.0 and ran > 0.0  # in memory: nothing made, only run
    with program_store.CompileClock() as again:
        jax.jit(lambda y: slow_to_run(y) * 2)(x).block_until_ready()  # a new program: made again
    assert again.seconds > 0 and making.seconds > 0


def test_programs_compiled_ahead_are_few_and_freed_on_request():
    doubled = jax.jit(lambda x: 2 * x)
    for n in range(stability.PREPARED_KEPT + 3):  # one program per shape
        stability._prepare(doubled, (jnp.zeros(n + 1),))
    assert len(stability._prepared) == stability.PREPARED_KEPT  # the oldest went
    newest = jnp.arange(float(stability.PREPARED_KEPT + 3))
    with program_store.CompileClock() as clock:
        out = stability._call(doubled, (newest,))
    assert clock.seconds == 0.0 and bool(jnp.all(out == 2 * newest))  # found, not made again
    doubled(newest)
    assert doubled._cache_size() == 1
    runtime.free_programs()
    assert len(stability._prepared) == 0 and doubled._cache_size() == 0
    with program_store.CompileClock() as clock:
        stability._call(doubled, (newest,))
    assert clock.seconds > 0  # made again (traced, and compiled or loaded from the disk's cache)
