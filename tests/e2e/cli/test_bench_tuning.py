"""The tuning benchmark (benchmarks/bench_tuning.py) in its small mode: it runs, so it cannot go
stale, and on the planar tasks the default tuner reaches the target in no more evaluations than
L-BFGS alone (search = "none": the tuner before its CMA-ES phases existed), run here in the same
process: the slope checks find the gradient right until then, and cost loss calls only. (The
count itself depends on XLA's code generation: 13 and 31 at its default optimisation, 13 and 35
at the level the suite compiles with.)"""
import importlib.util
import json

import pytest
from paths import ROOT

from diffforce.studies.config import reader
from diffforce.studies.tuning import loop as tuning


@pytest.mark.slow
def test_the_tuning_benchmark_runs_in_its_small_mode(tmp_path):
    spec = importlib.util.spec_from_file_location("bench_tuning", ROOT / "benchmarks" / "bench_tuning.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    bench.main(["--small", "--out", str(tmp_path / "tuning.json")])
    tasks = json.loads((tmp_path / "tuning.json").read_text())["tasks"]
    assert set(tasks) == set(bench.PLANAR)
    for name, r in tasks.items():
        mine = r["methods"]["diffforce tune (defaults)"]
        cfg = reader.load(ROOT / "tuning" / f"{name}.toml")
        cfg["tune"] = {**cfg["tune"], "search": "none"}
        alone = tuning.tune(cfg, None, progress=False, stability=False)
        plain = next(h["evaluation"] for h in alone.history if h["loss"] <= r["target"])
        assert mine["evaluations_to_target"] is not None and mine["evaluations_to_target"] <= plain, (name, plain)
        for label, m in r["methods"].items():
            assert m["loss_equivalents"] <= r["budget"] + 1e-9 or label.startswith("diffforce"), label
            assert m["best_within_budget"] >= m["best"] - 1e-15, label
