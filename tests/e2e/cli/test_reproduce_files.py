"""`diffforce reproduce FILE.toml ... --out DIR` (issue 36): each scenario file's response figure and
its row in DIR/summary.md beside the rows it did not recompute, kept and marked."""
import matplotlib.image
import numpy as np
import pytest

from diffforce.cli import main, reproduce
from diffforce.simulation import robots
from diffforce.simulation.library import scenario
from diffforce.simulation.parameters import with_params
from diffforce.simulation.rollout import simulate

needs_robots = pytest.mark.skipif(not robots.available(), reason="the robot descriptions (example-robot-data) are not installed")


def press_file(path, k_e="30000.0", duration="0.2"):
    """The shipped Panda press as a file (`diffforce scenarios --export`), its table stiffer and its horizon short."""
    assert main(["scenarios", "--export", "panda_press_table", "--out", str(path)]) == 0
    text = path.read_text()
    assert "k_e = 20000.0" in text and "duration = 3.0" in text
    path.write_text(text.replace("k_e = 20000.0", f"k_e = {k_e}").replace("duration = 3.0", f"duration = {duration}"))
    return path


@pytest.mark.slow
@needs_robots
def test_a_file_gets_its_figure_and_its_row_and_the_others_are_kept_marked(tmp_path, capsys):
    cell = press_file(tmp_path / "cell.toml")
    out = tmp_path / "out"
    out.mkdir()
    earlier = [{"scenario": "stiffness_slanted", "f_n(T) [N]": "1.5", "v(T) [m]": "2.5"}]
    (out / "summary.md").write_text(reproduce.markdown_table(earlier))
    assert main(["reproduce", str(cell), "--out", str(out)]) == 0
    image = matplotlib.image.imread(out / "fig_file_cell.png")
    assert image.ndim == 3 and min(image.shape[:2]) > 300 and np.ptp(image[..., :3]) > 0.5  # drawn, not blank
    rows = {r["scenario"]: r for r in reproduce.read_table((out / "summary.md").read_text())}
    assert list(rows) == ["stiffness_slanted", str(cell)]
    assert rows["stiffness_slanted"]["f_n(T) [N]"] == "1.5" and rows["stiffness_slanted"][reproduce.RECOMPUTED].startswith("no:")
    row = rows[str(cell)]
    assert row[reproduce.RECOMPUTED] == "yes"
    # the built-in press in Python with the file's two changes: the same plant, read another way
    traj = simulate(with_params(scenario("panda_press_table", duration=0.2), k_e=30000.0))
    assert float(row["f_n(T) [N]"]) == pytest.approx(float(traj["f_n"][-1]), abs=2e-6)
    assert float(row["v(T) [m]"]) == pytest.approx(float(traj["v"][-1]), abs=2e-6)
    assert row["t_s force (2 %)"] != "n/a (tracking)"  # an exported press is a set point, as the built-in
    assert f"wrote {out / 'fig_file_cell.png'}" in capsys.readouterr().out


def test_files_are_checked_before_anything_runs(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    same = [str(tmp_path / "a" / "cell.toml"), str(tmp_path / "b" / "cell.toml")]
    assert main(["reproduce", *same, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("diffforce reproduce: error: scenario files") and "fig_file_cell.png" in err and "\n" not in err
    missing = str(tmp_path / "nowhere.toml")
    assert main(["reproduce", missing, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"diffforce reproduce: error: scenario file {missing!r} does not exist"
    assert not (tmp_path / "out" / "summary.md").exists()  # nothing written


def test_a_name_that_is_neither_a_scenario_nor_a_file_is_refused(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["reproduce", "cell.yaml"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'cell.yaml'" in err and "a path to a .toml scenario file" in err
