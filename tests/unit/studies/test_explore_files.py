"""`diffforce explore FILE.toml` without a browser: exports that name the file so that a config
saved anywhere reads it, the configs beside a file that name it, and a deployed law's robot file.
The page of such a file in a browser: tests/e2e/browser/test_explore_file_page.py."""
import pytest
from explore_cell import FORCE, cell_file, needs_robots
from paths import ROOT

from diffforce.simulation.library import scenario
from diffforce.studies.config import reader
from diffforce.studies.explore import Explorer
from diffforce.web.explore import shipped_configs


@needs_robots
def test_the_exports_name_the_file_and_a_config_saved_elsewhere_reads_it(tmp_path, monkeypatch):
    (tmp_path / "cells").mkdir()
    cell = cell_file(tmp_path / "cells" / "cell.toml")
    monkeypatch.chdir(tmp_path / "cells")
    ex = Explorer(scenario("cell.toml", duration=0.05), file="cell.toml")  # a relative name, as typed
    assert ex.base.name == "panda_press_table"  # the file's name key: not what a config may name it by
    snippet = ex.toml_snippet(ex.initial())
    assert snippet.splitlines()[0] == f'scenario = "{cell.resolve()}"'
    saved = tmp_path / "elsewhere" / "deeper" / "tune.toml"
    saved.parent.mkdir(parents=True)
    saved.write_text(snippet)
    monkeypatch.chdir(tmp_path)
    cfg = reader.load(saved)
    assert ex.names_this(cfg["scenario"]) and not ex.names_this("panda_press_table")
    force = scenario(cfg["scenario"], duration=0.05).reference.force
    assert float(force(100.0)) == pytest.approx(FORCE)  # the file's set point, not the shipped 10 N


@needs_robots
def test_configs_beside_a_file_are_offered_when_they_name_it(tmp_path):
    cell = cell_file(tmp_path / "cell.toml")
    (tmp_path / "tune.toml").write_text('scenario = "cell.toml"\n')  # relative to the config, as examples/ur10_square
    (tmp_path / "other.toml").write_text('scenario = "other_cell.toml"\n')
    (tmp_path / "builtin.toml").write_text('scenario = "panda_press_table"\n')  # the built-in, not this file
    ex = Explorer(scenario(str(cell), duration=0.05), file=cell)
    assert shipped_configs(ex, [tmp_path]) == {"tune.toml": tmp_path / "tune.toml"}
    assert set(shipped_configs(Explorer(scenario("panda_press_table", duration=0.05)), [tmp_path])) == {"builtin.toml"}


def test_the_explorers_robot_file_export_reads_back_as_the_gains(tmp_path):
    """The explorer's "robot's file" export (explore.deployed_export) for a deployed law: the
    Franka controller's rosparam file, which reads back as the gains the knobs show; a textbook
    law has none."""
    import diffforce as df
    from diffforce.control import deployed
    from diffforce.studies import explore
    pytest.importorskip("cmeel")
    df.configure()
    base = df.scenario(str(ROOT / "tuning" / "scenarios" / "panda_press_franka_sensed.toml"),
                       duration=0.01)
    gains = {"translational_stiffness": 321.0, "rotational_stiffness": 12.5, "nullspace_stiffness": 0.75}
    files = explore.deployed_export(base, gains)
    assert files and len(files) == 1
    (name, text), = files.items()
    (tmp_path / name).write_text(text)
    back = deployed.read_franka_parameters(tmp_path / name)
    for key, value in gains.items():
        assert float(getattr(back, key)) == value
    assert explore.deployed_export(df.scenario("panda_press_table", duration=0.01), {"k_n": 500.0}) is None
