import os
import sys
import tempfile
from pathlib import Path

# The helper modules the tests import by their own names (`import oracle`, `from planar_urdf import
# ...`, `from paths import ROOT`) live in tests/support/: on the path before any test module is imported.
sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))

# Most of the suite's time is XLA compiling programs that then run for milliseconds: LLVM at its
# optimisation level 0 compiles a robot's value and gradient in 16 s instead of 56 s, runs it
# 6.5x slower, and gives results equal to round-off (a test of results, not of speed; the
# benchmarks measure the default). Set before JAX starts its backend, and inherited by the fresh
# processes that tests start. DIFFFORCE_TEST_OPTIMIZED=1 tests XLA's default code generation instead.
if os.environ.get("DIFFFORCE_TEST_OPTIMIZED") != "1" and "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_backend_optimization_level=0".strip()

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

# One throwaway compilation cache per test run, shared by every pytest-xdist worker (they inherit
# the folder from the controlling process, which loads this file first) and the fresh processes
# that tests start (the command line, the examples): a program compiled once is loaded after that,
# by every process. Eviction is on in every one of them (JAX_COMPILATION_CACHE_MAX_SIZE, inherited),
# so every process takes JAX's cache lock to write and keeps each entry's access time (a process
# without it wrote entries that the others' eviction then failed on). The user's own cache is left alone; the cache has tests of its own, with
# folders of their own.
if "DIFFFORCE_TEST_CACHE" not in os.environ:
    _CACHE = tempfile.TemporaryDirectory(prefix="diffforce-test-cache-")  # removed when the controller exits
    os.environ["DIFFFORCE_TEST_CACHE"] = _CACHE.name
_cache = os.environ["DIFFFORCE_TEST_CACHE"]
os.environ["DIFFFORCE_CACHE_DIR"] = _cache
os.environ.pop("DIFFFORCE_COMPILATION_CACHE", None)
jax.config.update("jax_compilation_cache_dir", _cache)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
jax.config.update("jax_compilation_cache_max_size", 2**32)
os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"] = str(2**32)
os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache  # for plain Python in fresh processes (examples)
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"


# Each worker compiles hundreds of programs: kept, two workers held 11.9 and 10.5 GiB of CI's 24 at
# the end of a run (measured), and one was killed. After each file the worker gives them back (the
# shared cache on disk keeps them for later files).
@pytest.fixture(autouse=True, scope="module")
def _programs_freed_after_each_file():
    yield
    from diffforce import runtime
    runtime.free_programs()


# `-n 2 --dist loadfile` hands out whole files in collection order: the file of the robots'
# linearisations (about 3.5 minutes on its worker, measured) goes first, so it is not the run's tail
LONGEST_FIRST = ("test_spatial_stability.py",)


def pytest_collection_modifyitems(items):
    items.sort(key=lambda item: item.path.name not in LONGEST_FIRST)  # stable: the rest keep their order
