"""Long work that says what it costs, and --out's rule for every command (issue 50, classes 4 and 6).

A horizon planned beyond an hour asks for --allow-large on every command that rolls one out, before
anything compiles, with its estimate; long work prints its plan before it starts; a folder holding
a finished run is refused unless --resume continues it or --force replaces it, for tune, sweep and
identify alike. The planned seconds are checked against the planar arm's planned rate by hand."""
import json
import re

import pytest

from diffforce import cli
from diffforce.errors import ConfigError, InputError
from diffforce.simulation import robots
from diffforce.simulation.library import scenario
from diffforce.studies import budget

PLANAR_SINGLE_RATE = 2.2e7  # steps/s: the planar arm's one rollout alone (benchmarks/bench_rollout.py)


def run(capsys, argv):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def never_compiles(monkeypatch):
    import jax
    monkeypatch.setattr(jax.stages.Lowered, "compile", lambda *a, **k: pytest.fail("compiled before refusing"))


@pytest.mark.parametrize("argv", [
    ["settling", "stiffness_slanted", "--channel", "force", "--ke", "300,1000", "--duration", "5e7", "--out", "{tmp}/st"],
    ["sweep", "{tmp}/sweep.toml", "--out", "{tmp}/sw"],
    ["tune", "{tmp}/tune.toml", "--out", "{tmp}/tu"],
    ["stability", "panda_press_table", "--duration", "1e6", "--out", "{tmp}/sb"],
], ids=["settling", "sweep", "tune", "stability"])
def test_a_horizon_planned_beyond_an_hour_asks_for_allow_large_before_compiling(capsys, tmp_path, monkeypatch, argv):
    if argv[1] == "panda_press_table" and not robots.available():
        pytest.skip("needs example-robot-data")
    (tmp_path / "sweep.toml").write_text('sweep = "long"\nscenario = "hybrid_slanted"\nduration = 1e8\n'
                                         '[axes]\nk_e = [300.0, 1000.0]\n')
    (tmp_path / "tune.toml").write_text('task = "t"\nscenario = "stiffness_slanted"\nduration = 1e8\n[loss]\nterms = '
                                        '[{ kind = "ise", channel = "force" }]\n[tune]\ngains = ["kp"]\nsteps = 1\n')
    never_compiles(monkeypatch)
    code, _, err = run(capsys, [a.format(tmp=tmp_path) for a in argv])
    assert code == 2 and err.count("\n") == 1 and "beyond 1 h" in err and "--allow-large" in err, err
    assert re.search(r"about [0-9.]+ (h|days)", err), err
    assert {p.name for p in tmp_path.iterdir()} == {"sweep.toml", "tune.toml"}


def test_the_plan_is_the_horizons_steps_at_the_planned_rate():
    scn = scenario("hybrid_slanted", duration=2000.0)
    steps = scn.steps * scn.substeps
    assert budget.plan(scn, "x", rollouts=3, cost=2.0) == pytest.approx(3 * 2 * steps / PLANAR_SINGLE_RATE, rel=1e-12)
    hours = 3.0  # one rollout alone planned at 3 h: refused even where the work could be resumed
    long = scenario("hybrid_slanted", duration=hours * 3600 * PLANAR_SINGLE_RATE * float(scn.dt) / scn.substeps)
    with pytest.raises(ConfigError, match=r"one rollout of its horizon .* about 3 h .* beyond 1 h"):
        budget.plan(long, "the sweep", resumable=True)
    assert budget.plan(long, "the sweep", resumable=True, allow_large=True) == pytest.approx(hours * 3600, rel=1e-9)
    # rollouts of 0.6 h each: two of them pass the hour, refused for work that cannot be resumed only
    part = scenario("hybrid_slanted", duration=0.6 * 3600 * PLANAR_SINGLE_RATE * float(scn.dt) / scn.substeps)
    with pytest.raises(ConfigError, match=r"its 2 rollout\(s\)"):
        budget.plan(part, "settling", rollouts=2)
    assert budget.plan(part, "a tune", rollouts=2, resumable=True) == pytest.approx(2 * 0.6 * 3600, rel=1e-9)


def test_long_work_prints_its_plan_before_it_starts(capfd, tmp_path, monkeypatch):
    from diffforce.cli import commands

    def stop(*a, **k):
        raise InputError("stopped here by the test")
    monkeypatch.setattr(commands.settling, "settling_curve", stop)
    argv = ["settling", "stiffness_slanted", "--channel", "force", "--ke", "300,1000", "--out", str(tmp_path / "st")]
    code, _, err = run(capfd, argv + ["--duration", "2e5"])
    # 2 plants × 2·10⁸ steps × 2 (the tangent) at 2 × 2.2·10⁷ steps/s (two lanes fill no batch): 18 s
    assert code == 2 and "planned: about 18.2 s" in err.splitlines()[0], err
    code, _, err = run(capfd, argv + ["--duration", "20"])  # 1.8 ms: nothing to announce
    assert code == 2 and "planned" not in err, err


@pytest.mark.parametrize("kind", ["tune", "sweep"])
def test_a_finished_run_is_refused_replaced_with_force_and_force_with_resume_is_refused(capsys, tmp_path, kind):
    if kind == "tune":
        cfg = tmp_path / "t.toml"
        cfg.write_text('task = "t"\nscenario = "stiffness_slanted"\nduration = 0.5\n[loss]\nterms = [{ kind = "ise", '
                       'channel = "force" }]\n[tune]\ngains = ["kp"]\nsteps = 2\nsearch = "none"\ncheck_gradient = false\n')
        argv = ["tune", str(cfg), "--out", str(tmp_path / "o")]
        record = tmp_path / "o" / "result.json"
    else:
        cfg = tmp_path / "s.toml"
        cfg.write_text('sweep = "s"\nscenario = "stiffness_slanted"\nduration = 0.5\n[axes]\nkp = [10.0, 20.0]\n')
        argv = ["sweep", str(cfg), "--out", str(tmp_path / "o")]
        record = tmp_path / "o" / "sweep.json"
    assert run(capsys, argv)[0] == 0
    (tmp_path / "o" / "chunks" / "stale.parquet").parent.mkdir(exist_ok=True)
    (tmp_path / "o" / "chunks" / "stale.parquet").write_text("left over")  # a replaced run's leftovers go too
    first = json.loads(record.read_text())
    code, _, err = run(capsys, argv)
    assert code == 2 and "holds a" in err and "--force" in err and err.count("\n") == 1, err
    code, _, err = run(capsys, argv + ["--force", "--resume"])
    assert code == 2 and "give one" in err, err
    assert run(capsys, argv + ["--force"])[0] == 0
    assert json.loads(record.read_text()).keys() == first.keys()
    if kind == "sweep":
        assert not (tmp_path / "o" / "chunks" / "stale.parquet").exists()
