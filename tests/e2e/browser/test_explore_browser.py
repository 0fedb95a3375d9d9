"""`diffforce explore` in a real browser: headless Chromium (Debian's `chromium`, driven by
Playwright with that executable; nothing downloads a browser) loads the page the command serves,
moves a slider, types a bad value, and checks what the page shows against `diffforce settling`.

Where no Chromium is installed these tests are skipped, unless DIFFFORCE_REQUIRE_BROWSER=1 (set by
.ci/run, which installs it) makes that a failure. Screenshots go to $DIFFFORCE_ARTIFACTS (else the
test's temporary folder).
"""
import csv
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from diffforce.simulation import robots
from diffforce.web.explore import _fmt

playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
if CHROMIUM is None:
    if os.environ.get("DIFFFORCE_REQUIRE_BROWSER") == "1":
        raise RuntimeError("DIFFFORCE_REQUIRE_BROWSER=1 but no chromium executable is on PATH (apt-get install chromium)")
    pytest.skip("no chromium executable (Debian: apt-get install chromium)", allow_module_level=True)

# what the machine's closed network needs: no background connections, no sandbox as root
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]
DURATION = "4"


def artifacts(tmp_path) -> Path:
    folder = Path(os.environ.get("DIFFFORCE_ARTIFACTS") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


class Server:
    """`diffforce explore NAME --port 0` in a process of its own, stopped at the end."""

    def __init__(self, *args):
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.process = subprocess.Popen([sys.executable, "-m", "diffforce.cli", "explore", *args, "--port", "0"], env=env,
                                        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = self.process.stdout.readline()
            if not line:
                break
            self.lines.append(line)
            found = re.search(r"at (http://127\.0\.0\.1:\d+/)", line)
            if found:
                self.url = found.group(1)
                return
        self.stop()
        raise AssertionError("diffforce explore did not start:\n" + "".join(self.lines))

    def stop(self):
        self.process.terminate()
        try:
            self.process.wait(10)
        except subprocess.TimeoutExpired:
            self.process.kill()


@pytest.fixture
def browser():
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()


def open_page(browser, url):
    """The page, with every JavaScript error and every request leaving this server recorded."""
    page = browser.new_page(viewport={"width": 1500, "height": 1150})
    page.errors, page.foreign = [], []
    page.on("console", lambda m: page.errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    local = url.rstrip("/")

    def route(r):
        if r.request.url.startswith(local):
            r.continue_()
        else:
            page.foreign.append(r.request.url)
            r.abort()
    page.route("**/*", route)
    page.goto(url)
    return page


def shown(page) -> int:
    return page.evaluate("window.diffforce ? window.diffforce.shown : 0")


def wait_for_redraw(page, after: int, timeout=60_000):
    page.wait_for_function(f"window.diffforce && window.diffforce.shown > {after} && window.diffforce.t0 === null",
                           timeout=timeout)


def wait_for_text(page, selector: str, part: str, timeout=10.0) -> str:
    """The text of a Bokeh widget (rendered in its shadow root) once it contains part."""
    deadline = time.monotonic() + timeout
    while True:
        text = page.locator(selector).first.evaluate(
            "e => Array.from((e.shadowRoot || e).children).filter(c => c.tagName !== 'STYLE').map(c => c.innerText).join('')")
        if part in text or time.monotonic() > deadline:
            assert part in text, (selector, text)
            return text.strip()
        time.sleep(0.05)


def compiles(page) -> int:
    return int(page.locator("[data-compiles]").get_attribute("data-compiles"))


def settling_command(tmp_path, gains: str, channel: str) -> float:
    out = tmp_path / f"settling_{channel}"
    subprocess.run([sys.executable, "-m", "diffforce.cli", "settling", "stiffness_slanted", "--channel", channel, "--ke",
                    "1000", "--gains", gains, "--duration", DURATION, "--out", str(out)], check=True, capture_output=True)
    with open(out / "settling.csv") as f:
        return float(next(csv.DictReader(f))["t_s"])


@pytest.mark.slow
def test_a_slider_moves_the_response_and_the_page_agrees_with_the_settling_command(browser, tmp_path):
    server = Server("stiffness_slanted", "--duration", DURATION)
    try:
        page = open_page(browser, server.url)
        page.wait_for_function("window.diffforce && window.diffforce.shown >= 1 && window.diffforce.poles >= 1",
                               timeout=120_000)
        handle = page.locator(".df-slider-kp .noUi-handle").first
        handle.focus()
        page.keyboard.press("ArrowRight")  # one slider step: the compiled programs re-run
        wait_for_redraw(page, 1)
        before = compiles(page)
        for key in ["ArrowRight"] * 5 + ["ArrowLeft"]:
            n = shown(page)
            page.keyboard.press(key)
            wait_for_redraw(page, n)
        kp = float(page.locator(".df-box-kp input").input_value())
        assert kp > 10.0  # the slider moved the gain up from its start
        kv = float(page.locator(".df-box-kv input").input_value())
        gains = f"kp={kp:.6g},kv={kv:.6g}"
        for channel in ("position", "force"):
            on_page = page.locator(f".df-metrics [data-key='{channel}.settling_time']").inner_text()
            assert on_page == f"{_fmt(settling_command(tmp_path, gains, channel))} s", (channel, gains)
        page.wait_for_function("window.diffforce.poles >= 2", timeout=30_000)  # poles follow once the knobs rest
        assert compiles(page) == before, "moving a slider compiled a program"

        # a bad typed value: a message beside the box, the last valid result stays
        settled = page.locator(".df-metrics [data-key='position.settling_time']").inner_text()
        box = page.locator(".df-box-kv input")
        box.fill("-3")
        box.press("Enter")
        note = wait_for_text(page, ".df-note-kv", "kv = -3")
        assert "must be >= 0" in note
        time.sleep(0.5)
        assert page.locator(".df-metrics [data-key='position.settling_time']").inner_text() == settled

        page.locator(".df-export-gains").locator("button").click()
        assert wait_for_text(page, ".df-export", "--gains kp=").startswith(f"--gains {gains}")
        page.screenshot(path=str(artifacts(tmp_path) / "explore_stiffness_slanted.png"), full_page=True)
        assert page.errors == [] and page.foreign == []
    finally:
        server.stop()


@pytest.mark.slow
def test_a_panda_page_opens_and_redraws(browser, tmp_path):
    if not robots.available():
        pytest.skip("the robot descriptions (example-robot-data) are not installed")
    server = Server("panda_press_table", "--duration", "1.0")
    try:
        page = open_page(browser, server.url)
        page.wait_for_function("window.diffforce && window.diffforce.shown >= 1", timeout=300_000)
        handle = page.locator(".df-slider-k_n .noUi-handle").first
        handle.focus()
        page.keyboard.press("ArrowRight")
        wait_for_redraw(page, 1)
        assert float(page.locator(".df-box-k_n input").input_value()) > 400.0
        page.screenshot(path=str(artifacts(tmp_path) / "explore_panda_press_table.png"), full_page=True)
        assert page.errors == [] and page.foreign == []
    finally:
        server.stop()


@pytest.mark.slow
def test_tuning_from_the_page_draws_its_loss_and_hands_back_its_gains(browser):
    server = Server("stiffness_slanted", "--duration", DURATION)
    try:
        page = open_page(browser, server.url)
        page.wait_for_function("window.diffforce && window.diffforce.shown >= 1", timeout=120_000)
        page.locator(".df-config select").select_option("stiffness_robust.toml")
        steps = page.locator(".df-steps input")
        steps.fill("4")
        steps.press("Enter")
        page.locator(".df-tune button").click()
        done = wait_for_text(page, ".df-tune-status", "→", timeout=240)
        found = re.search(r"in (\d+) evaluations.*; kp=([-+\d.e]*\d), kv=([-+\d.e]*\d)", done)
        assert found and int(found.group(1)) <= 4, done
        n = shown(page)
        page.locator(".df-use-tuned button").click()
        wait_for_redraw(page, n)
        for name, value in zip(("kp", "kv"), found.groups()[1:]):
            assert float(page.locator(f".df-box-{name} input").input_value()) == pytest.approx(float(value), rel=1e-3)
        assert page.errors == [] and page.foreign == []
    finally:
        server.stop()
