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


def test_s_plane_is_the_log_of_z_over_the_period_and_leaves_out_a_pure_delay():
    from diffforce.plots import s_plane
    s = np.array([-2.0 + 30.0j, 5.0, -700.0 - 1.0j])
    dt = 1e-3
    np.testing.assert_allclose(s_plane(np.exp(s * dt), dt), s, rtol=1e-12)
    assert np.isnan(s_plane(np.array([0.0]), dt)).all()
    assert s_plane(np.array([-0.5]), dt)[0].imag == pytest.approx(math.pi / dt)  # the principal branch


class Curve:  # what plots.shaded_jumps reads of a SettlingCurve
    def __init__(self, n, jumps, settled=None):
        self.k_e = np.geomspace(100.0, 1e5, n)
        self.settled = np.ones(n, bool) if settled is None else np.asarray(settled)
        self._jumps = np.asarray(jumps)

    def jumps(self):
        return self._jumps


def test_a_jump_is_shaded_only_where_the_grid_can_tell():
    from diffforce.plots import JUMP_POINTS, shaded_jumps
    assert JUMP_POINTS == 5
    assert not shaded_jumps(Curve(3, [True, True])).any()  # 3 points: every interval is a decade
    lost = Curve(3, [False, True], settled=[True, True, False])  # settling lost: certain on any grid
    assert shaded_jumps(lost).tolist() == [False, True]
    assert shaded_jumps(Curve(6, [False, False, True, False, False])).tolist() == [False, False, True, False, False]


def test_drawn_poses_differ_and_their_times_are_round():
    assert reproduce.nice_step(3.0) == pytest.approx(0.1) and reproduce.nice_step(8.0) == pytest.approx(0.2)
    assert reproduce.nice_step(10.0) == pytest.approx(0.25) and reproduce.nice_step(2.667) == pytest.approx(0.1)
    still = np.zeros((9, 4, 3))
    assert reproduce.distinct_instants(still) == [0]  # an arm that does not move: drawn once
    moving = still + np.linspace(0.0, 0.1, 9)[:, None, None]  # 10 cm along every axis
    chosen = reproduce.distinct_instants(moving, most=4, apart=0.02)
    assert chosen[0] == 0 and chosen[-1] == 8 and len(chosen) == 4
    gaps = [np.max(np.linalg.norm(moving[i] - moving[j], axis=-1)) for i in chosen for j in chosen if i < j]
    assert min(gaps) > 0.02


def test_the_environment_label_stays_on_its_side_of_a_wall_and_inside_the_axes():
    import matplotlib.pyplot as plt

    from diffforce import plots
    fig, ax = plt.subplots(figsize=(4, 5))
    wall = np.array([[1.2, -1.1], [1.2, 1.7]])
    drawing = {"surface": wall, "inside": np.array([1.45, 0.3]), "times": np.array([0.0]),
               "links": np.array([[[0.0, 0.0], [0.8, -0.6], [1.2, 0.3]]])}
    plots.plot_arm(ax, drawing)
    fig.canvas.draw()
    (text,) = [t for t in ax.texts if "environment" in t.get_text()]
    box, axes_box = text.get_window_extent(), ax.get_window_extent()
    wall_x = ax.transData.transform((1.2, 0.0))[0]
    assert box.x0 > wall_x  # on the environment's side, never across the wall
    assert axes_box.x0 <= box.x0 and box.x1 <= axes_box.x1 and axes_box.y0 <= box.y0 and box.y1 <= axes_box.y1
    plt.close(fig)


def test_the_robot_figure_keeps_its_joint_legend_off_the_curves_and_names_its_lower_panel(tmp_path, monkeypatch):
    from diffforce import plots
    t = np.linspace(0.0, 1.0, 11)
    traj = {"t": t, "f_n": 10 * t, "f_d": 10 * t, "h": 0.05 * (1 - t), "e_t": 0 * t, "x": t, "y": t, "z": t,
            **{f"q{i}": i * t for i in (1, 2, 3)}, **{f"sat{i}": 0 * t for i in (1, 2, 3)}}
    drawing = {"links": np.zeros((2, 5, 3)) + [[[0.0]], [[0.1]]], "times": [0.0, 1.0],
               "surface": np.stack(np.meshgrid([0.0, 1.0], [0.0, 1.0], [0.0]), -1)[:, :, 0], "path": np.zeros((11, 3))}
    figures = []
    monkeypatch.setattr(plots._io, "save_figure", lambda fig, path, dpi: figures.append(fig))
    monkeypatch.setattr(plots.plt, "close", lambda fig: None)
    plots.plot_robot_response(traj, "a robot", tmp_path / "r.png", drawing)
    (fig,) = figures
    fig.canvas.draw()
    ax_q = next(ax for ax in fig.axes if ax.get_ylabel() == "joint position [rad]")
    assert not ax_q.get_legend().get_window_extent().overlaps(ax_q.get_window_extent())
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "height h, tangent error $e_t$ [mm]" in labels
