"""Sweeps: what a sweep is (definition.py), evaluating its rows over devices (evaluation.py), storing them (store.py) and running it into a folder (run.py)."""
