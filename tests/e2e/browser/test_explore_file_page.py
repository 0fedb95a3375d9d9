"""`diffforce explore FILE.toml` in a real browser (as tests/e2e/browser/test_explore_browser.py:
Debian's Chromium driven by Playwright): the page of a scenario file draws its path in the header,
the file's own values, and the poles of a sampled loop in the s-plane (issue 38). Without a
browser: tests/unit/studies/test_explore_files.py."""
import numpy as np
import pytest
from explore_cell import FORCE, RATE, cell_file, needs_robots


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
