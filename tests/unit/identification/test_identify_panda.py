"""A Panda identification (example-robot-data's URDF, the hand lumped into link 7) on the
benchmark's synthetic logs (benchmarks/bench_identify.py: a perturbed Panda, noise, quantisation,
jitter, offsets): the validation error at the noise floor, every link physical."""
import importlib.util
import json

import numpy as np
import pytest
from paths import ROOT

from diffforce.cli import main


@pytest.mark.slow
def test_panda_identification_reaches_the_noise_floor(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_identify", ROOT / "benchmarks" / "bench_identify.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    noise = bench.logs(tmp_path, samples=6000)["noise_tau"]
    bench.config(tmp_path)
    assert main(["identify", str(tmp_path / "panda.toml"), "--out", str(tmp_path / "out")]) == 0
    result = json.loads((tmp_path / "out" / "result.json").read_text())
    assert all(result["consistent"]) and len(result["consistent"]) == 7
    identified = np.asarray(result["identified"]["validation"]["rms_tau"])
    assert np.all(identified < 1.25 * noise) and np.all(np.asarray(result["prior"]["validation"]["rms_tau"]) > 4 * noise)
