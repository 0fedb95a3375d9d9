"""What the figures and the summary table show (plots.py, cli/reproduce.py): rows never dropped,
axes and labels that say what they are, and the drawn instants and poles read as they should."""
import math

import numpy as np
import pytest

from diffforce.cli import reproduce
from diffforce.simulation import robots
from diffforce.simulation.library import scenario


def test_reproduce_without_the_robots_keeps_their_rows_marked(tmp_path, monkeypatch):
    """A run without example-robot-data rewrites summary.md with its planar rows and keeps every
    robot row of the earlier table, marked as not recomputed and why (issue 38)."""
    monkeypatch.setattr(robots, "available", lambda: False)
    monkeypatch.setattr(reproduce, "scenario", lambda name: scenario(name, duration=0.5))
    earlier = [{"scenario": name, "f_n(T) [N]": "1.5", "v(T) [m]": "2.5"} for name in ("stiffness_slanted", "panda_hold", "ur5_hold")]
    (tmp_path / "summary.md").write_text(reproduce.markdown_table(earlier))
    reproduce.run(tmp_path, ["stiffness_slanted", "panda_hold"])
    rows = {r["scenario"]: r for r in reproduce.read_table((tmp_path / "summary.md").read_text())}
    assert list(rows) == ["stiffness_slanted", "panda_hold", "ur5_hold"]  # the catalogue's order, none dropped
    assert rows["stiffness_slanted"][reproduce.RECOMPUTED] == "yes"
    assert rows["stiffness_slanted"]["f_n(T) [N]"] != "1.5"  # recomputed: 0.5 s into the press
    for name in ("panda_hold", "ur5_hold"):
        assert rows[name]["f_n(T) [N]"] == "1.5" and rows[name]["v(T) [m]"] == "2.5"
        assert rows[name][reproduce.RECOMPUTED].startswith("no: example-robot-data is not installed")
    assert (tmp_path / "fig_9_2_7.png").is_file() and not (tmp_path / "fig_panda_hold.png").exists()


def test_a_full_run_drops_the_mark():
    rows = [{"scenario": "stiffness_slanted", "f_n(T) [N]": "2"}]
    earlier = [{"scenario": "stiffness_slanted", "f_n(T) [N]": "1", reproduce.RECOMPUTED: "no: x"}]
    assert reproduce.merged_rows(rows, earlier, {}) == rows
    table = reproduce.markdown_table(rows)
    assert reproduce.RECOMPUTED not in table and reproduce.read_table(table) == rows
