"""Counting XLA compilations, for the tests that say a path compiles nothing."""
import jax


class CompileCounter:
    """XLA backend compilations heard through jax.monitoring, from its creation on."""

    def __init__(self):
        self.count = 0
        jax.monitoring.register_event_duration_secs_listener(self)

    def __call__(self, event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            self.count += 1
