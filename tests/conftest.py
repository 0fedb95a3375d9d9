import os
import tempfile

import jax

jax.config.update("jax_enable_x64", True)

# One throwaway compilation cache per test run, shared by this process and the fresh processes
# that tests start (the command line, the examples): a program compiled once is loaded after
# that. The user's own cache is left alone; the cache has tests of its own, with folders of their own.
_CACHE = tempfile.TemporaryDirectory(prefix="diffforce-test-cache-")
os.environ["DIFFFORCE_CACHE_DIR"] = _CACHE.name
os.environ.pop("DIFFFORCE_COMPILATION_CACHE", None)
jax.config.update("jax_compilation_cache_dir", _CACHE.name)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE.name  # for plain Python in fresh processes (examples)
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
