"""A short grid sweep of stiffness control on the slanted plane (12 rows), as a config: the sweeps'
tests' (tests/unit/studies/sweeps/test_sweep.py), also run by the records' tests."""
import textwrap

SHORT = """
scenario = "stiffness_slanted"
duration = {duration}
chunk = {chunk}
[axes]
k_e = [300.0, 3000.0]
kp = {{ log = [2.0, 50.0, 3] }}
kv = [15.0, 40.0]
"""


def parsed(text: str) -> dict:
    import tomllib
    return tomllib.loads(textwrap.dedent(text))


def short_sweep(duration=1.0, chunk=5, **changes):
    return parsed(SHORT.format(duration=duration, chunk=chunk)) | changes
