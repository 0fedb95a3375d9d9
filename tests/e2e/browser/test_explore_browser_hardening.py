"""`diffforce explore` in a real browser (as tests/e2e/browser/test_explore_browser.py: Debian's
Chromium driven by Playwright) given a config someone sent: markup in its values and in its file
name shows as text and runs nothing; a config nested too deeply is a one-line message on the page."""
import json

import pytest
from test_explore_browser import Server, browser, open_page, wait_for_text  # noqa: F401 (browser: a fixture)

PWN = "<img src=x onerror=\"window.pwned=(window.pwned||0)+1\">"
# every element inside the tuning status, its shadow root included, and whether any handler ran
ELEMENTS = "e => Array.from((e.shadowRoot || e).querySelectorAll('*')).map(c => c.tagName.toLowerCase())"


def upload(page, name: str, text: str):
    page.locator("input[type=file]").first.set_input_files(files=[
        {"name": name, "mimeType": "application/toml", "buffer": text.encode()}])


@pytest.mark.slow
def test_an_uploaded_config_with_markup_shows_it_as_text(browser):  # noqa: F811
    server = Server("stiffness_slanted", "--duration", "0.5")
    try:
        page = open_page(browser, server.url)
        page.wait_for_function("window.diffforce && window.diffforce.shown >= 1", timeout=120_000)
        upload(page, f"{PWN}.toml", f"scenario = {json.dumps(PWN)}\n")  # a JSON string is a TOML one
        status = page.locator(".df-tune-status").first
        assert f"{PWN}.toml: tunes '{PWN}'" in wait_for_text(page, ".df-tune-status", "<img")
        page.locator(".df-tune button").click()
        assert f"the config tunes scenario '{PWN}'" in wait_for_text(page, ".df-tune-status", "the config tunes")
        page.wait_for_timeout(300)  # an image that failed to load would have fired its handler by now
        assert "img" not in status.evaluate(ELEMENTS)
        assert page.evaluate("window.pwned === undefined")

        deep = 'scenario = "stiffness_slanted"\na = ' + "[" * 3000 + "]" * 3000 + "\n"
        upload(page, "deep.toml", deep)
        said = wait_for_text(page, ".df-tune-status", "nest too deeply")
        assert said.startswith("the uploaded config 'deep.toml': values nest too deeply") and "\n" not in said
        assert page.errors == [] and page.foreign == []
    finally:
        server.stop()
