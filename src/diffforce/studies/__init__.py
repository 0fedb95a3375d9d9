"""Many rollouts: tuning/ (task, optimisers, loop), sweeps/ (definition, evaluation, storage, run),
settling curves (settling.py), the TOML configs they read (config/), and the run folder that tune
and sweep write into (runs.py)."""
