import os

import jax

jax.config.update("jax_enable_x64", True)
# Tests that call the command line in this process leave the user's compilation cache alone; the
# cache has a test of its own, in fresh processes with a cache folder of their own.
os.environ.setdefault("DIFFFORCE_COMPILATION_CACHE", "0")
