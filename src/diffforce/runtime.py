"""Process-wide JAX settings, applied only when asked for.

Importing diffforce changes neither the precision nor the devices of the process: the command
line calls `configure`, and so may a user who wants what it does. (The one import-time change is
the XLA CPU loop option of `_xla`, added to XLA_FLAGS before JAX's backend starts, with an
off-switch: it changes no result, only how fast loops run.)
"""
import os
import warnings

from diffforce.errors import InputError

DEVICE_FLAG = "--xla_force_host_platform_device_count"


def configure(float64: bool = True, cpu_devices: int | str | None = None) -> None:
    """Switch on float64 and, optionally, split the CPU into several XLA devices.

    Arguments:
        float64: enable `jax_enable_x64` (the reference values of docs/spec.md §4 are float64).
        cpu_devices: None (leave the devices alone), "cores" (one CPU device per core this process
            may use, so that a sweep shards its rows over all of them) or a positive number. Takes
            effect only before JAX's backend starts and where XLA_FLAGS does not choose already;
            otherwise a warning says so and the devices stay as they are.
    """
    import jax

    if cpu_devices is not None:
        n = len(os.sched_getaffinity(0)) if cpu_devices == "cores" else cpu_devices
        if not (isinstance(n, int) and n >= 1):
            raise InputError(f"cpu_devices={cpu_devices!r} must be None, 'cores' or a positive integer")
        flags = os.environ.get("XLA_FLAGS", "")
        from diffforce import _xla
        if _xla.backend_started() or DEVICE_FLAG in flags:
            have = jax.local_device_count() if _xla.backend_started() else int(flags.split(DEVICE_FLAG + "=")[1].split()[0])
            if have != n:
                warnings.warn(f"diffforce.configure: JAX has {have} device(s), set by XLA_FLAGS or a backend already "
                              f"running; cpu_devices={cpu_devices!r} takes effect only before it starts and where "
                              "XLA_FLAGS does not choose", RuntimeWarning, stacklevel=2)
        else:
            os.environ["XLA_FLAGS"] = f"{flags} {DEVICE_FLAG}={n}".strip()
    if float64:
        jax.config.update("jax_enable_x64", True)


def free_programs() -> None:
    """Give back the memory of the compiled programs this process holds: JAX's in-memory caches,
    the programs diffforce compiled ahead, and, with glibc, the freed heap (which glibc otherwise
    keeps: a test process's resident memory went 5.1 -> 5.0 GiB on clearing alone, 0.7 GiB with
    the heap trimmed, measured). The persistent compilation cache on disk stays, so a program
    needed again is traced and loaded from it, not compiled."""
    import ctypes
    import gc

    import jax

    from diffforce.analysis import stability
    jax.clear_caches()
    stability.forget_prepared()
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: its allocator keeps what it keeps
        pass
