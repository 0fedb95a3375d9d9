"""Every script in examples/ runs as a user would run it, in a fresh process, and checks itself."""
import os
import subprocess
import sys

import pytest
from paths import ROOT

EXAMPLES = sorted((ROOT / "examples").glob("*.py"))


def test_there_are_examples_for_the_three_uses_and_more():
    names = {p.stem for p in EXAMPLES}
    assert {"quickstart", "autotune", "vmapped_study", "settling_sensitivity", "stability"} <= names


@pytest.mark.slow
@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.stem)
def test_example_runs(path, tmp_path):
    env = {**os.environ, "DIFFFORCE_COMPILATION_CACHE": "0"}
    run = subprocess.run([sys.executable, str(path)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.strip(), "an example says what it found"
    assert not list(tmp_path.iterdir()), "examples leave no files behind"
