"""The explorer page as a newcomer meets it (issue 38): a line saying what to do, a header about
the plant, axes with units, metrics that fit the scenario, and a page that fits a 1366 px screen.
Driven like tests/e2e/browser/test_explore_browser.py (Debian's Chromium through Playwright)."""
import re

import numpy as np
import pytest
from test_explore_browser import CHROMIUM, FLAGS, Server, artifacts  # noqa: F401 (skips without a browser)

from diffforce.simulation import robots
from diffforce.web.explore import INSTRUCTIONS, is_step

playwright = pytest.importorskip("playwright.sync_api")
UNIT = re.compile(r"\[[^\]]+\]|\(count\)$")  # "[N/m]", "[-]", or a count


def test_a_step_is_told_from_a_held_or_tracked_reference():
    t = np.linspace(0.0, 10.0, 101)
    assert is_step(t, 3 * (1 - np.exp(-t)), np.full_like(t, 3.0))  # to a set point
    assert not is_step(t, 1e-5 * np.sin(t), np.zeros_like(t))  # held at 0: the press's tangent position
    assert not is_step(t, np.sin(t), np.sin(t))  # tracking a moving reference
    assert is_step(t, 1 - np.exp(-t), 1 - np.exp(-t))  # a reference that settles in the first half


def axis_labels(page) -> list[str]:
    """Every axis title Bokeh drew (its canvas text is not in the DOM: read from the document's models)."""
    return page.evaluate("""() => {
        const out = [];
        for (const doc of Bokeh.documents) for (const m of doc._all_models.values())
            if (m.type === 'LinearAxis' || m.type === 'LogAxis' || m.constructor.name.endsWith('Axis'))
                if (m.axis_label) out.push(m.axis_label);
        return out; }""")


def look(browser, name, tmp_path, *args):
    server = Server(name, *args)
    try:
        page = browser.new_page(viewport={"width": 1366, "height": 768})
        page.goto(server.url)
        page.wait_for_function("window.diffforce && window.diffforce.shown >= 1", timeout=300_000)
        width = page.evaluate("document.documentElement.scrollWidth")
        header = page.locator(".df-header").first.evaluate("e => (e.shadowRoot || e).textContent")
        metrics = page.locator(".df-metrics").first.evaluate("e => (e.shadowRoot || e).textContent")
        labels = axis_labels(page)
        page.screenshot(path=str(artifacts(tmp_path) / f"explore_{name}_1366.png"), full_page=True)
        return width, header, metrics, labels
    finally:
        server.stop()


@pytest.fixture
def browser():
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


@pytest.mark.slow
def test_a_planar_page_fits_1366_px_says_what_to_do_and_labels_its_axes_with_units(browser, tmp_path):
    width, header, metrics, labels = look(browser, "stiffness_slanted", tmp_path, "--duration", "2")
    assert width <= 1366
    assert INSTRUCTIONS in header and "stiffness_slanted" in header and "StiffnessGains" in header
    assert "XLA" not in header
    assert len(labels) >= 8 and all(UNIT.search(label) for label in labels), labels
    assert "plant k_e [N/m]" in labels and "tangent position v [m]" in labels


@pytest.mark.slow
def test_the_panda_press_page_shows_mm_and_the_press_s_own_metrics(browser, tmp_path):
    if not robots.available():
        pytest.skip("the robot descriptions (example-robot-data) are not installed")
    width, header, metrics, labels = look(browser, "panda_press_table", tmp_path)  # its 3 s: the force settles
    assert width <= 1366
    assert INSTRUCTIONS in header and "panda (7 joints)" in header and "ImpedanceGains" in header
    assert "tangent position v [mm]" in labels and all(UNIT.search(label) for label in labels), labels
    assert "n/a" not in metrics and "largest error" in metrics and " mm" in metrics  # the held position's error
    assert "overshoot" in metrics and "10 N" in metrics  # the force steps to 10 N and holds it
