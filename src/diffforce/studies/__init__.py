"""Many rollouts: tuning (task, tuning, optimize), sweeps (sweep, evaluation, sweep_run, table),
settling curves (settling), and the TOML configs they read (config, schema)."""
