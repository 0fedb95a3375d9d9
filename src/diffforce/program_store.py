"""Programs traced once per structure and kept on disk, beside JAX's compilation cache.

JAX's persistent cache keeps compiled programs keyed by their lowered module, so a warm run still
traces and lowers every program to find its key: a robot's stability program takes 10-40 s to
trace (JAX's jvp and vmap passes over a jaxpr of 10⁴ equations, measured), for a compile that the
cache then answers in a second. This store keeps the lowered module itself (`jax.export`,
serialized StableHLO), keyed by everything its trace depends on: the function, its static
arguments, the structure of its arguments (their static fields included) and each leaf's type,
diffforce's own source, JAX's version and the settings that change a trace. A warm run reads the
module back and loads its compiled program from JAX's cache: it traces nothing.

Only for diffforce's module-level jitted functions whose result depends on nothing but their
arguments and the source (no closures, no callbacks): a function that `jax.export` cannot export
is traced and compiled as usual. The store lives in the folder `traced/` of JAX's compilation
cache folder, and only while one is set (the commands set it: `cli.compilation_cache_dir`).
"""
import functools
import hashlib
import io
import os
import pickle
import sys
import tempfile
import threading
from pathlib import Path

import jax

FOLDER = "traced"
KEPT_BYTES = 2**28  # the store's size, beyond which the least recently used entries go (a robot's: a few MB)
_unexportable: set = set()  # keys that `jax.export` refused in this process
_lock = threading.Lock()


class Static:
    """A static argument hashed and compared by its repr: for a value that its repr describes in
    full (a dataclass of msgspec structs, strings and numbers: a tuning task's structure) but that
    is not hashable. The store's key sees the same repr."""

    def __init__(self, value):
        self.value, self._repr = value, repr(value)

    def __hash__(self):
        return hash(self._repr)

    def __eq__(self, other):
        return isinstance(other, Static) and other._repr == self._repr

    def __repr__(self):
        return f"Static({self._repr})"


def folder() -> Path | None:
    """Where the traced programs are kept: FOLDER in JAX's compilation cache folder; None without one."""
    cache = jax.config.jax_compilation_cache_dir
    return None if not cache else Path(cache) / FOLDER


@functools.cache
def _source_digest() -> bytes:
    """diffforce's source: a program traced by another version of it is never reused."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parent
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(path.read_bytes())
    return h.digest()


def _settings() -> tuple:
    import jaxlib
    c = jax.config
    return (jax.__version__, jaxlib.__version__, jax.default_backend(), c.jax_enable_x64, str(c.jax_default_matmul_precision),
            str(c.jax_default_prng_impl), c.jax_threefry_partitionable)


def storable(jitted) -> bool:
    """Whether jitted's trace depends on nothing outside the key: a jitted function defined at the
    top of a diffforce module (its name finds it there), closing over nothing. A lambda or a
    nested function could be another of the same name, or carry values the key does not see."""
    fn = getattr(jitted, "__wrapped__", None)
    module = sys.modules.get(getattr(fn, "__module__", None) or "")
    return (callable(fn) and fn.__module__.startswith("diffforce.") and getattr(fn, "__closure__", None) is None
            and "<" not in fn.__qualname__ and getattr(module, fn.__qualname__, None) is jitted)


# where the classes and functions that a structure or static argument names may come from: code
# whose source the key covers (diffforce's), or libraries whose version it covers or that do not trace
KNOWN = ("diffforce.", "jax.", "jaxlib.", "jax", "jaxlib", "numpy", "builtins", "collections", "msgspec")


class _Naming(pickle.Pickler):
    """A pickler that notes the module of every class and function it names (pickles by reference)."""

    def __init__(self, file):
        super().__init__(file)
        self.modules = set()

    def reducer_override(self, obj):
        if isinstance(obj, type) or callable(obj):
            self.modules.add(getattr(obj, "__module__", None) or "")
        return NotImplemented


def _named_in_known_code(value) -> bytes | None:
    """value pickled, or None where it names a class or function of code the key does not cover (a
    user's own control law, say, whose edits the source digest would not see)."""
    out = io.BytesIO()
    naming = _Naming(out)
    naming.dump(value)
    return out.getvalue() if all(m.startswith(KNOWN) or m in KNOWN for m in naming.modules) else None


def key(jitted, args: tuple, static: dict) -> str | None:
    """The store's name for jitted's program for arguments like `args` (and `static`); None where
    they name code outside diffforce (not stored)."""
    leaves, structure = jax.tree.flatten(args)
    pickled = _named_in_known_code(structure)
    if pickled is None or _named_in_known_code([getattr(v, "value", v) for v in static.values()]) is None:
        return None
    h = hashlib.sha256(_source_digest())
    for part in (jitted.__module__, jitted.__qualname__, repr(sorted(static.items())), pickled,
                 repr([(leaf.shape, str(leaf.dtype), leaf.weak_type) for leaf in map(jax.typeof, leaves)]),
                 repr(_settings())):
        h.update(part if isinstance(part, bytes) else part.encode())
    return h.hexdigest()


def compiled(jitted, args: tuple, static: dict | None = None):
    """jitted's program for arguments like `args` (keyword arguments `static`), compiled (or loaded
    from JAX's cache), not run: a callable of such arguments that returns what jitted would.
    Read from the store where it was traced before, else traced and written there."""
    static = static or {}
    where = folder()
    try:
        name = key(jitted, args, static) if where is not None and storable(jitted) else None
    except (pickle.PicklingError, TypeError, AttributeError):  # a structure or leaf the key cannot name
        name = None
    found = None
    if name is not None:
        leaves, structure = jax.tree.flatten(args)
        specs = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in map(jax.typeof, leaves)]
        path = where / f"{name}.exported"
        found = _read(path)
        if found is None and name not in _unexportable:
            found = _export(jitted, structure, specs, static, path, name)
    if found is None:  # not stored: compiled as usual
        return jitted.lower(*args, **static).compile()
    out_structure, exported = found
    program = jax.jit(_named(exported.call, jitted)).lower(*specs).compile()
    return lambda *a: jax.tree.unflatten(out_structure, program(*jax.tree.leaves(a)))


def _named(fn, like):
    """fn under like's name: its program, compile log and cache entries are named for the function."""
    @functools.wraps(fn)
    def named(*args):
        return fn(*args)
    named.__name__ = named.__qualname__ = like.__name__
    return named


def _read(path: Path):
    """(the outputs' structure, the exported program) kept at `path`, or None (absent or unreadable:
    an entry cut short, or written by an incompatible JAX, is a miss and is removed)."""
    try:
        data = path.read_bytes()
        os.utime(path)  # used now: the last to go (`_bounded`)
    except OSError:
        return None
    try:
        out_structure, serialized = pickle.loads(data)
        return out_structure, jax.export.deserialize(bytearray(serialized))
    except Exception:  # noqa: BLE001 - any unreadable entry is only a miss
        path.unlink(missing_ok=True)
        return None


def _export(jitted, structure, specs, static, path: Path, name: str):
    """Trace and export jitted's program with its arguments and results flattened, keep it at
    `path` (written whole or not at all), and return (the outputs' structure, the exported
    program); None where `jax.export` cannot export it."""
    out_structure = []

    def flat(*leaves):
        outputs, tree = jax.tree.flatten(jitted(*jax.tree.unflatten(structure, leaves), **static))
        out_structure.append(tree)
        return outputs
    try:
        exported = jax.export.export(jax.jit(_named(flat, jitted)))(*specs)
        data = pickle.dumps((out_structure[0], bytes(exported.serialize())))
    except Exception:  # noqa: BLE001 - e.g. a custom call or callback without a stable form
        with _lock:
            _unexportable.add(name)
        return None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, delete=False, suffix=".part") as part:
            part.write(data)
        os.replace(part.name, path)  # atomic: readers see the whole entry or none
        _bounded(path.parent)
    except OSError:  # a store that cannot be written is only a slower next start
        pass
    return out_structure[0], exported


def _bounded(where: Path, kept: int | None = None) -> None:
    """Remove the least recently used entries beyond KEPT_BYTES in all (each edit of diffforce's
    source keys new ones, so the old would otherwise stay for good)."""
    entries = []
    for entry in where.glob("*.exported"):
        try:
            entries.append((entry.stat().st_mtime, entry.stat().st_size, entry))
        except OSError:  # removed by another process meanwhile
            pass
    total, limit = sum(e[1] for e in entries), KEPT_BYTES if kept is None else kept
    for _, size, entry in sorted(entries, key=lambda e: e[0]):
        if total <= limit:
            break
        entry.unlink(missing_ok=True)
        total -= size


# JAX's own timings of making a program: tracing, lowering, and compiling it or loading it from the
# persistent cache (the last one covers both)
_COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                   "/jax/core/compile/backend_compile_duration")
_clocks: list = []
_listening = False


class CompileClock:
    """`with CompileClock() as clock:` — clock.seconds is the time JAX spent inside the block making
    programs (tracing, lowering, compiling or loading them from the cache); the rest ran them."""

    def __init__(self):
        self.seconds = 0.0

    def __enter__(self):
        global _listening
        if not _listening:  # JAX's listeners cannot be removed: one, for every clock
            from jax import monitoring
            monitoring.register_event_duration_secs_listener(_record)
            _listening = True
        _clocks.append(self)
        return self

    def __exit__(self, *exc):
        _clocks.remove(self)
        return False


def _record(event: str, duration: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        for clock in _clocks:
            clock.seconds += duration
