"""Configs of `tune` and `sweep`: their schema (schema.py) and reading them into a scenario (reader.py)."""
