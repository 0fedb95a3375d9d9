"""The tuning benchmark (benchmarks/bench_tuning.py) in its small mode: it runs, so it cannot go
stale, and on the planar tasks the default tuner reaches the target in the evaluations it took
before its CMA-ES phases existed (13 and 31, measured at the commit before them: the slope checks
find the gradient right until then, and cost loss calls only)."""
import importlib.util
import json

import pytest
from paths import ROOT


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
        assert mine["evaluations_to_target"] <= {"hybrid_slanted_robust": 13, "stiffness_impact": 31}[name], name
        for label, m in r["methods"].items():
            assert m["loss_equivalents"] <= r["budget"] + 1e-9 or label.startswith("diffforce"), label
            assert m["best_within_budget"] >= m["best"] - 1e-15, label
