"""A warm start compiles nothing (issue #35): `diffforce tune` again in a fresh process, with the
persistent compilation cache the first run left, but another initial gain and other training
plants (traced values, not structure), adds no program to the cache: the loss, its gradient and
the stability report's programs all come from it. Counted as the cache's entries (every program
is written there: the minimum compile time to cache is 0)."""
import json
import os
import subprocess
import sys

import pytest
from paths import ROOT

CONFIG = (ROOT / "tuning" / "hybrid_slanted_robust.toml").read_text()


def _config(tmp_path, name, k_tp, k_e):
    text = CONFIG.replace("k_e_model = 1000.0", f"k_e_model = 1000.0\nkTp = {k_tp}").replace(
        "k_e = [500.0, 1000.0, 2000.0]", f"k_e = {k_e}")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_another_gain_and_other_plants_compile_no_program(tmp_path):
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    env |= {"DIFFFORCE_CACHE_DIR": str(cache), "DIFFFORCE_COMPILATION_CACHE": "1",
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0", "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    programs = lambda: sorted(p.name for p in cache.iterdir() if not p.name.endswith("-atime"))
    runs = [(_config(tmp_path, "first", 40.0, [500.0, 1000.0, 2000.0]), tmp_path / "first"),
            (_config(tmp_path, "second", 55.0, [700.0, 1500.0, 3000.0]), tmp_path / "second")]
    seen = []
    for config, out in runs:
        subprocess.run([sys.executable, "-m", "diffforce.cli", "tune", str(config), "--steps", "3", "--out", str(out)],
                       env=env, check=True, capture_output=True, cwd=tmp_path)
        result = json.loads((out / "result.json").read_text())
        assert result["stability"] is not None and result["report_s"] is not None  # the report was made
        assert 0 < result["report_compile_s"] < result["report_s"]  # making its programs, apart from running them
        seen.append(programs())
    assert seen[0], "the first run wrote no program to the cache"
    assert result["initial"]["gains"]["kTp"] == 55.0
    assert seen[1] == seen[0], f"the second run compiled {len(set(seen[1]) - set(seen[0]))} new program(s)"
