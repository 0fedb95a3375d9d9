"""`diffforce explore` against hostile and absurd input, without a browser: what the page shows is
text, never markup from a config or a file name; an unreadable config is a message; a bad address,
a port in use and a horizon too long for a page are one-line errors before anything compiles.

The page's HTML is read back with Python's own HTML parser (html.parser), not by looking for the
strings the page's code writes."""
import base64
import json
import socket
from html.parser import HTMLParser

import numpy as np
import pytest
from bokeh.document import Document
from compile_counter import CompileCounter

from diffforce import cli
from diffforce.errors import InputError, UsageError
from diffforce.simulation.library import scenario
from diffforce.studies import explore as studies
from diffforce.studies.explore import MAX_STEPS, Explorer, Family, Responses
from diffforce.web import explore as web

HOSTILE = "<img src=x onerror=\"window.pwned=1\">'&"
TAGS = {"b", "span", "code", "table", "tr", "td", "th", "div", "h2"}  # what the page's own markup uses


class Parsed(HTMLParser):
    """The tags, attributes and text of a piece of HTML, as a browser's parser would split them."""

    def __init__(self, text):
        super().__init__(convert_charrefs=True)
        self.tags, self.attrs, self.data = [], [], []
        self.feed(text)
        self.close()
        self.text = "".join(self.data)

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.attrs += [name for name, _ in attrs]

    def handle_data(self, data):
        self.data.append(data)


def assert_inert(text, shows=HOSTILE):
    """text is HTML with only the page's own tags and no event handler, and shows `shows` as text."""
    parsed = Parsed(text)
    assert set(parsed.tags) <= TAGS, parsed.tags
    assert not [a for a in parsed.attrs if a.startswith("on") or a == "src"], parsed.attrs
    assert shows in parsed.text, (shows, parsed.text)


class FakeCompiles:
    count = 0


@pytest.fixture(scope="module")
def page():
    """A page on a plain Bokeh document (no server, nothing compiled); its family named hostilely."""
    scn = scenario("stiffness_slanted", duration=0.1)
    ex = Explorer(scn, family=Family(HOSTILE, np.array([500.0, 2000.0])))
    return web.Page(Document(), web.Compiled(ex), FakeCompiles(), {})


def fake_responses(ex: Explorer) -> Responses:
    """Responses of the shape `Explorer.responses` returns, for 1 + 2 plants, with no rollout."""
    p, k = 3, 4
    t = np.tile(np.linspace(0, 0.1, k), (p, 1))
    lines = {key: (t, np.ones((p, k))) for key in studies.LINE_KEYS}
    names = ("settling_time", "error_settling_time", "overshoot", "peak", "peak_time", "final", "largest_error",
             "rms_error", "steady_state_error")
    m = {ch: {n: np.array([0.05, np.inf, 0.02]) for n in names} for ch in ("position", "force")}
    return Responses(lines, m, np.array([0.05, 0.07, np.inf]), np.ones(p, bool), np.zeros(p, bool), np.zeros(p),
                     np.linspace(0, 0.1, studies.FRAMES), np.zeros((studies.FRAMES, ex.points_per_frame, 2)), np.zeros((2, 2)))


def test_markup_escapes_every_value_and_keeps_its_own_tags():
    made = web.markup("<b style='color:{}'>{}</b><span data-x='{}'></span>", HOSTILE, HOSTILE, HOSTILE)
    assert_inert(made)
    assert Parsed(made).tags == ["b", "span"]
    assert web.safe(HOSTILE) == "&lt;img src=x onerror=&quot;window.pwned=1&quot;&gt;&#x27;&amp;"
    assert web.safe(made) is made  # built markup is not escaped twice


def test_status_messages_show_hostile_text_as_text(page):
    page._failed(HOSTILE)
    assert_inert(page.status.text)
    page.compiled.error = HOSTILE
    page._start()  # the poll the page removes once it has said so
    page._wait_for_compile()
    assert_inert(page.status.text, f"could not compile: {HOSTILE}")
    page.compiled.error = None
    page._show(page.values, None, HOSTILE, 0.0)
    assert_inert(page.status.text)
    page.running = False


def test_a_typed_hostile_value_shows_as_text_beside_its_box(page):
    knob = page.ex.knobs[0]
    page._typed(knob, HOSTILE)
    assert_inert(page.knob_rows[knob.name]["note"].text, f"{knob.name} = {HOSTILE!r}")


def test_the_title_and_a_redraw_carry_no_markup_from_their_values(page, monkeypatch):
    title = page.doc.roots[0].children[0]
    assert_inert(title.text, f"family (grey): 2 plants, {HOSTILE} 500 to 2000")
    # a metric label and the family's name in the redraw REDRAW_JS writes as innerHTML
    for table in ("STEP_METRICS", "ERROR_METRICS"):
        rows = getattr(web, table)
        monkeypatch.setattr(web, table, ((rows[0][0], HOSTILE), *rows[1:]))
    page._draw(page.values, fake_responses(page.ex), 0.01)
    metrics, status = page.redraw.tags[2:]
    assert_inert(metrics)
    assert_inert(status, "1 of 2 family plants diverge")
    assert isinstance(metrics, web.Html) and isinstance(status, web.Html)


def upload(page, name: str, text: str | bytes):
    data = text if isinstance(text, bytes) else text.encode()
    page._uploaded(name, base64.b64encode(data).decode())
    return page.tune_status.text


def test_an_uploaded_config_with_markup_shows_it_as_text(page):
    shown = upload(page, HOSTILE + ".toml", f"scenario = {json.dumps(HOSTILE)}\n")  # a JSON string is a TOML one
    assert_inert(shown, f"{HOSTILE}.toml")
    page._start_tune()  # the config tunes another scenario: said, with its value, as text
    assert_inert(page.tune_status.text, "the config tunes scenario")
    assert "onerror" in Parsed(page.tune_status.text).text
    assert page.tuning is None


@pytest.mark.parametrize("text, says", [
    ('scenario = "stiffness_slanted"\na = ' + "[" * 3000 + "]" * 3000 + "\n", "nest too deeply"),
    ('scenario = "stiffness_slanted"\na = ' + "{b = " * 3000 + "1" + "}" * 3000 + "\n", "nest too deeply"),
    ('scenario = "stiffness_slanted"\n[tune\n', "not valid TOML"),
    (b'scenario = "\xff"\n', "not UTF-8 text"),
])
def test_an_unreadable_upload_is_one_line_on_the_page(page, text, says):
    for shown in (upload(page, "deep<b>.toml", text), (page._start_tune(), page.tune_status.text)[1]):
        parsed = Parsed(shown)
        assert_inert(shown, "the uploaded config 'deep<b>.toml'")
        assert says in parsed.text and "\n" not in parsed.text
    assert page.tuning is None  # nothing started


def test_an_upload_the_browser_garbled_is_a_message(page):
    page._uploaded("x.toml", "not base64!")
    assert "pick it again" in Parsed(page.tune_status.text).text


def test_a_config_of_the_wrong_shape_is_left_to_the_tuner_not_a_failing_callback(page, monkeypatch):
    started = []
    monkeypatch.setattr(web.threading, "Thread", lambda target, **_: type("T", (), {
        "start": lambda self: started.append(target), "is_alive": lambda self: False})())
    for tune in ("tune = 3", "[tune]\ngains = [{}, [1], 'kp']"):
        upload(page, "shape.toml", f'scenario = "stiffness_slanted"\n{tune}\n')
        page._start_tune()
    assert len(started) == 2  # both went to the tuner, whose ConfigError the page then shows
    page.tuning = None


# -- the server's address and port ------------------------------------------------------------------

@pytest.fixture(scope="module")
def explorer():
    return Explorer(scenario("stiffness_slanted", duration=0.1))


@pytest.mark.parametrize("address", ["999.1.1.1", "no-such-host.invalid", "192.0.2.1"])  # 192.0.2/24: TEST-NET-1, no machine's
@pytest.mark.parametrize("port", [0, 5006])
def test_a_bad_address_names_the_address(explorer, address, port):
    with pytest.raises(UsageError) as err:
        web.serve(explorer, port=port, address=address)
    assert str(err.value).startswith(f"--address={address}: not ") and "\n" not in str(err.value)


def test_a_port_in_use_names_the_port(explorer):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(UsageError, match=rf"^--port={port}: already in use at 127\.0\.0\.1; "):
            web.serve(explorer, port=port, address="127.0.0.1")


def test_the_command_line_says_the_address_not_the_disk(capsys):
    assert cli.main(["explore", "stiffness_slanted", "--duration", "0.1", "--address", "999.1.1.1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("diffforce explore: error: --address=999.1.1.1: ") and "free space" not in err
    assert err.count("\n") == 1


# -- a horizon too long for a page ------------------------------------------------------------------

@pytest.mark.parametrize("duration, dt, steps", [(1e9, None, 10**12), (None, 1e-7, 10**8), (100.1, None, 100_100)])
def test_too_many_steps_are_refused_before_any_compile(duration, dt, steps):
    counter = CompileCounter()
    scn = scenario("stiffness_slanted", duration, dt)
    assert scn.steps == steps  # duration / dt, the scenario's dt being 1 ms and its horizon 10 s
    with pytest.raises(InputError) as err:
        Explorer(scn)
    message = str(err.value)
    assert message.startswith(f"--duration={scn.duration:g} s at --dt={float(scn.dt):g} s is {steps} steps")
    assert f"at most {MAX_STEPS}" in message and "\n" not in message
    assert counter.count == 0


def test_the_limit_itself_is_allowed_and_substeps_count():
    assert Explorer(scenario("stiffness_slanted", MAX_STEPS * 1e-3)).base.steps == MAX_STEPS
    scn = scenario("stiffness_slanted", MAX_STEPS * 1e-3, substeps=2)
    with pytest.raises(InputError, match=rf"is {MAX_STEPS} steps of 2 substeps each \({2 * MAX_STEPS} in all\)"):
        Explorer(scn)


def test_the_command_line_refuses_a_huge_duration(capsys):
    assert cli.main(["explore", "stiffness_slanted", "--duration", "1e9"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("diffforce explore: error: --duration=1e+09 s at --dt=0.001 s is 1000000000000 steps")
