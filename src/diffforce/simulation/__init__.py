"""One rollout: the Scenario (scenario), the named ones (library), parameters by name (parameters),
validation (validation) and the lax.scan time loop (rollout)."""
