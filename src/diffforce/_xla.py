"""XLA options that diffforce's loops need, added to XLA_FLAGS before JAX starts its backend.

XLA on CPU emits a `while` loop (a `lax.scan`) as one kernel only while its loop-carried state is
below a small byte threshold (1 kB by default). A rollout carries about 40 scalars plus its
reducer's accumulators, so above the threshold every fused kernel of the time step is dispatched on
its own, every step: 8-12x slower than the arithmetic needs (benchmarks/bench_rollout.py). The
option cannot be passed per function (`jit(...).lower().compile(compiler_options=...)` rejects it),
so it has to be in XLA_FLAGS when the backend starts.

Multi-output fusion computes a batched RK4 step once for all carried arrays instead of once per
array; it makes reverse-mode gradients about 265x slower, so only processes that take no gradients
(`diffforce sweep`, of planar arms: a robot's batched program did not finish compiling with it) ask
for it.

XLA on CPU (jaxlib 0.10) hands reductions and products whose arrays are large enough to YNNPACK
as library calls. A robot's dynamics are made of 3x3 and 7x7 ones: batched over 64 lanes, those
calls made the Panda's mass matrix 6x slower per lane than a single lane's fused code (5.1-6.5
against 1.15 us per lane with them off, measured), so the flag that turns them off is set too
(`LIBRARY_FLAGS`; only for jaxlib versions known to have it: an unknown flag stops XLA).

Set DIFFFORCE_XLA_FLAGS=0 to leave XLA_FLAGS exactly as it is.
"""
import os
import warnings

OFF_SWITCH = "DIFFFORCE_XLA_FLAGS"
EXTRA = "--xla_backend_extra_options"
LOOP_OPTIONS = {"xla_cpu_small_while_loop_byte_threshold": "1000000000"}
NO_GRADIENT_OPTIONS = {**LOOP_OPTIONS, "xla_cpu_use_multi_output_fusion": None}

# flags of XLA's own (not backend options), with the jaxlib version from which each exists
LIBRARY_FLAGS = {"--xla_cpu_experimental_ynn_fusion_type": ("", (0, 10))}

_warned = False


def _jaxlib_version() -> tuple[int, ...]:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return tuple(int(p) for p in version("jaxlib").split(".")[:2])
    except (PackageNotFoundError, ValueError):
        return (0, 0)


def library_flags(flags: str, jaxlib=None) -> list[str]:
    """The LIBRARY_FLAGS this jaxlib knows that `flags` does not set, as XLA_FLAGS tokens."""
    jaxlib = _jaxlib_version() if jaxlib is None else jaxlib
    present = {token.split("=", 1)[0] for token in flags.split()}
    return [f"{name}={value}" for name, (value, since) in LIBRARY_FLAGS.items() if jaxlib >= since and name not in present]


def _parse(value: str) -> dict[str, str | None]:
    options = {}
    for item in filter(None, value.split(",")):
        key, sep, val = item.partition("=")
        options[key] = val if sep else None
    return options


def _format(options: dict[str, str | None]) -> str:
    return ",".join(k if v is None else f"{k}={v}" for k, v in options.items())


def merged(flags: str, options: dict[str, str | None]) -> str:
    """XLA_FLAGS with `options` added to its backend extra options.

    Every flag and every extra option the user set is kept as it is: an option already present,
    with whatever value, is not touched.
    """
    tokens, extra = [], {}
    for token in flags.split():
        if token.startswith(EXTRA + "="):
            extra.update(_parse(token[len(EXTRA) + 1:]))
        else:
            tokens.append(token)
    for key, value in options.items():
        extra.setdefault(key, value)
    return " ".join([*tokens, f"{EXTRA}={_format(extra)}"])


def missing(options: dict[str, str | None], flags: str | None = None) -> dict[str, str | None]:
    """The options that XLA_FLAGS (or `flags`) does not set."""
    flags = os.environ.get("XLA_FLAGS", "") if flags is None else flags
    present = {}
    for token in flags.split():
        if token.startswith(EXTRA + "="):
            present.update(_parse(token[len(EXTRA) + 1:]))
    return {k: v for k, v in options.items() if k not in present}


def backend_started() -> bool:
    import sys
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge
    return xla_bridge.backends_are_initialized()


def configure(options: dict[str, str | None] = LOOP_OPTIONS) -> bool:
    """Add `options` to XLA_FLAGS unless switched off; True when they are (or will be) in effect.

    When JAX's backend is already up without them (JAX imported and used before diffforce), the
    flags can no longer take effect: warn once, saying what to set.
    """
    global _warned
    if os.environ.get(OFF_SWITCH, "1").strip().lower() in ("0", "false", "no", "off"):
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    todo, extra = missing(options), library_flags(flags)
    if not todo and not extra:
        return True
    if backend_started():
        if not _warned:
            _warned = True
            warnings.warn(
                "diffforce: JAX's backend started before diffforce could configure XLA, so rollouts run several "
                f"times slower on CPU. Set XLA_FLAGS='{' '.join([merged(flags, todo), *extra])}' before "
                f"starting Python, or import diffforce before using JAX (set {OFF_SWITCH}=0 to silence this).",
                RuntimeWarning, stacklevel=3)
        return False
    os.environ["XLA_FLAGS"] = " ".join([merged(flags, todo) if todo else flags, *extra]).strip()
    return True
