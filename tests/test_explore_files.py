"""`diffforce explore FILE.toml`: the page of a scenario file (its path in the header, the file's
own values drawn), exports that name the file so that a config saved anywhere reads it, and the
poles of a sampled loop in the s-plane (issue 38). Browser driven as tests/test_explore_browser.py."""
from pathlib import Path

import numpy as np
import pytest

from diffforce.cli import main
from diffforce.simulation import robots
from diffforce.simulation.library import scenario
from diffforce.studies.config import reader
from diffforce.studies.explore import Explorer
from diffforce.web.explore import shipped_configs

needs_robots = pytest.mark.skipif(not robots.available(), reason="the robot descriptions (example-robot-data) are not installed")
FORCE, RATE = 14.0, 6.0  # the file's force set point [N] (the shipped press: 10 N) and its rise rate [1/s]


def cell_file(path):
    """The shipped Panda press exported (`diffforce scenarios --export`), pressing 14 N instead of 10."""
    assert main(["scenarios", "--export", "panda_press_table", "--out", str(path)]) == 0
    text = path.read_text()
    assert "value = 10.0  # [N]" in text
    path.write_text(text.replace("value = 10.0  # [N]", f"value = {FORCE}  # [N]")
                    .replace('description = "Panda,', 'description = "A stronger press: Panda,'))
    return path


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


@pytest.mark.slow
@needs_robots
def test_a_file_s_page_draws_its_values_and_its_poles_in_the_s_plane(tmp_path):
    playwright = pytest.importorskip("playwright.sync_api")
    from test_explore_browser import CHROMIUM, FLAGS, Server, artifacts, open_page, wait_for_text
    from test_explore_page import axis_labels
    cell = cell_file(tmp_path / "cell.toml")
    server = Server(str(cell), "--duration", "0.3", "--family", "k_e=5000:50000:2")
    try:
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = open_page(browser, server.url)
            page.wait_for_function("window.diffforce && window.diffforce.shown >= 1 && window.diffforce.poles >= 1",
                                   timeout=600_000)
            header = page.locator(".df-header").first.evaluate("e => (e.shadowRoot || e).textContent")
            assert "diffforce explore: cell.toml" in header and str(cell.resolve()) in header
            assert "A stronger press" in header
            ref = page.evaluate("""() => { for (const doc of Bokeh.documents) for (const m of doc._all_models.values())
                if (m.data && m.data.force_ref_y && m.data.force_ref_y.length)
                    return [Array.from(m.data.force_ref_t), Array.from(m.data.force_ref_y)]; }""")
            t, f_d = np.asarray(ref[0]), np.asarray(ref[1])
            assert t.size > 100 and t[-1] == pytest.approx(0.3)
            np.testing.assert_allclose(f_d, FORCE * (1 - np.exp(-RATE * t)), atol=1e-9)  # the file's step, closed form
            labels = axis_labels(page)
            assert "Re s [1/s]" in labels and "Im s [1/s]" in labels and not any(x.startswith(("Re z", "Im z", "max |z|")) for x in labels)
            assert labels.count("max Re s [1/s]") == 1  # the family's margin, in the same s-plane terms
            poles = page.evaluate("""() => { for (const doc of Bokeh.documents) for (const m of doc._all_models.values())
                if (m.data && m.data.re && m.data.im) return [Array.from(m.data.re), Array.from(m.data.im)]; }""")
            re_s = np.asarray(poles[0])
            assert re_s.size == 15 and np.all(re_s < 0) and re_s.min() > -1e3  # seconds-scale modes, not z near 1
            title = page.evaluate("""() => { for (const doc of Bokeh.documents) for (const m of doc._all_models.values())
                if (m.type === 'Title' && m.text.startsWith('poles:')) return m.text; }""")
            assert title.startswith(f"poles: max Re s {re_s.max():.4g} 1/s, stable")
            page.locator(".df-export-toml").locator("button").click()
            assert wait_for_text(page, ".df-export", "scenario =").startswith(f'scenario = "{cell.resolve()}"')
            page.screenshot(path=str(artifacts(tmp_path) / "explore_file_cell.png"), full_page=True)
            assert not page.errors and not page.foreign
            browser.close()
    finally:
        server.stop()


def test_the_explorers_robot_file_export_reads_back_as_the_gains(tmp_path):
    """The explorer's "robot's file" export (explore.deployed_export) for a deployed law: the
    Franka controller's rosparam file, which reads back as the gains the knobs show; a textbook
    law has none."""
    import diffforce as df
    from diffforce.control import deployed
    from diffforce.studies import explore
    pytest.importorskip("cmeel")
    df.configure()
    base = df.scenario(str(Path(__file__).resolve().parents[1] / "tuning" / "scenarios" / "panda_press_franka_sensed.toml"),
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
