"""The command line's contracts (docs/spec.md §7)."""
import csv

import numpy as np
import pytest

from diffforce import cli

REQUIRED = ["t", "q1", "q2", "dq1", "dq2", "u", "v", "f_n", "f_t", "tau1", "tau2", "v_d", "f_d"]


def read_csv(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def test_scenarios_lists_all_with_sources(capsys):
    assert cli.main(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in ("stiffness_slanted", "hybrid_slanted", "hybrid_wall", "stiffness_ellipse", "hybrid_ellipse"):
        assert name in out
    assert "Fig. 9.2.7" in out and "Fig. 9.3.2" in out


@pytest.mark.slow
def test_simulate_writes_the_csv_contract(tmp_path):
    out = tmp_path / "traj.csv"
    assert cli.main(["simulate", "stiffness_slanted", "--gains", "kp=25,kv=7", "--set", "k_e=3000,k_e_model=1000",
                     "--duration", "0.5", "--out", str(out)]) == 0
    data = read_csv(out)
    assert set(REQUIRED) <= set(data) and "u_d" in data
    assert len(data["t"]) == 501 and data["t"][0] == 0.0 and abs(data["t"][-1] - 0.5) < 1e-12
    # the controller's own k_e and kp set u_d: u_e + f_d/kp
    np.testing.assert_allclose(data["u_d"], 3 / np.sqrt(2) + 2.0 / 25, rtol=1e-12)
    np.testing.assert_allclose(np.hypot(data["u"], data["v"]), np.hypot(data["q1"], data["q2"]), rtol=1e-12)


@pytest.mark.slow
def test_simulate_sampled_hybrid(tmp_path):
    out = tmp_path / "h.csv"
    assert cli.main(["simulate", "hybrid_wall", "--control", "sampled", "--dt", "0.002", "--duration", "0.2", "--out", str(out)]) == 0
    data = read_csv(out)
    assert "u_d" not in data and len(data["t"]) == 101
    np.testing.assert_allclose(data["u"], data["q1"])  # the wall's task coordinates are q


@pytest.mark.slow
def test_stability_with_delays_writes_the_largest_stable_stiffness(tmp_path, capsys):
    out = tmp_path / "limits"
    assert cli.main(["stability", "stiffness_slanted", "--control", "sampled", "--delays", "0,4", "--ke", "1e4:1e6:9",
                     "--out", str(out)]) == 0
    data = read_csv(out / "stiffness_limits.csv")
    assert list(data["delay"]) == [0, 4] and data["k_e_max"][0] == np.inf and 1e4 < data["k_e_max"][1] < 1e6
    assert {"dk_e_max_dkp", "dk_e_max_dkv"} <= set(data) and (out / "stiffness_limits.png").exists()
    assert "4 period(s) of delay: stable up to k_e = " in capsys.readouterr().out


def test_explore_refuses_bad_options_before_serving(capsys):
    for args, said in ((["--port", "70000"], "--port=70000: must be 0 (any free port) to 65535"),
                       (["--plant", "kp"], "--plant: 'kp' is not a plant parameter of stiffness_slanted"),
                       (["--family", "k_e=5:1"], "--family 'k_e=5:1': expected NAME=lo:hi"),
                       (["--gains", "kp=-3"], "kp=-3.0 is invalid: must be > 0")):
        assert cli.main(["explore", "stiffness_slanted", *args]) == 2
        assert said in capsys.readouterr().err


def test_a_compilation_cache_that_cannot_be_written_is_said_once(capsys):
    from diffforce.cli import CACHE_WRITE, _one_line_warnings
    show = _one_line_warnings("explore")
    for entry in ("jit_a", "jit_b", "jit_c"):
        show(f"{CACHE_WRITE} for {entry!r}: FileNotFoundError")
    show("something else")
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and "said once; results are unaffected" in err[0] and err[1].endswith("something else")


def test_an_entry_a_killed_process_left_without_its_time_is_removed_and_the_cache_writes_again(tmp_path):
    """JAX's own cache (its LRU eviction on): an entry without its -atime makes every later write
    fail; the repair removes only such entries."""
    from jax._src.lru_cache import LRUCache

    from diffforce.cli import repair_compilation_cache
    cache = LRUCache(str(tmp_path), max_size=2**20)
    cache.put("kept", b"x" * 10)
    (tmp_path / "cut-cache").write_bytes(b"y" * 5)  # written, then killed before its time
    with pytest.raises(FileNotFoundError):
        cache.put("new", b"z")
    assert repair_compilation_cache(tmp_path) == 1
    cache.put("new", b"z")
    assert cache.get("kept") == b"x" * 10 and cache.get("new") == b"z" and cache.get("cut") is None
    assert repair_compilation_cache(tmp_path / "missing") == 0


def test_reproduce_has_a_figure_for_every_scenario():
    """`diffforce reproduce` draws every named scenario: a scenario without its figure stopped it
    (panda_wipe_impedance, until this test)."""
    from diffforce.cli.reproduce import FIGURES
    from diffforce.simulation.library import SCENARIOS
    assert set(FIGURES) == set(SCENARIOS)
    files = [file for file, _ in FIGURES.values()]
    assert len(set(files)) == len(files)
