"""`diffforce explore`: the interactive tuner in the browser (docs/spec.md §13).

A Bokeh server on this machine (127.0.0.1 by default) serves one page per browser tab, with
BokehJS from the server itself: nothing is fetched from the internet. Each page holds the knobs'
values; a change runs `Explorer.responses` in a worker thread (the compiled program, never a new
compile) and then `Explorer.stability`, and draws what they return. Changes that arrive while a
run is under way are folded into the next run, so a dragged slider never queues up stale work.

What the page measures of itself (for benchmarks/bench_explore.py and the browser tests) lives in
`window.diffforce`: the time from each knob change to the frame after the redraw that shows it.
"""
import base64
import concurrent.futures
import dataclasses
import errno
import html
import logging
import math
import os
import socket
import threading
import time
from pathlib import Path

os.environ.setdefault("BOKEH_RESOURCES", "server")  # BokehJS from this server, never a CDN (before bokeh loads)

import jax  # noqa: E402
import msgspec  # noqa: E402
import numpy as np  # noqa: E402
from bokeh.application import Application  # noqa: E402
from bokeh.application.handlers.function import FunctionHandler  # noqa: E402
from bokeh.events import DocumentReady  # noqa: E402
from bokeh.layouts import column, row  # noqa: E402
from bokeh.models import (  # noqa: E402
    Button,
    ColumnDataSource,
    CustomJS,
    CustomJSTickFormatter,
    Div,
    FileInput,
    PreText,
    Select,
    Slider,
    Span,
    Spinner,
    TabPanel,
    Tabs,
    TextInput,
)
from bokeh.plotting import figure  # noqa: E402
from bokeh.server.server import Server  # noqa: E402

from diffforce.errors import InputError, UsageError  # noqa: E402
from diffforce.plots import s_plane  # noqa: E402
from diffforce.simulation import catalog, scenario_file  # noqa: E402
from diffforce.simulation.system import system_of  # noqa: E402
from diffforce.studies.config import reader  # noqa: E402
from diffforce.studies.explore import FRAMES, Explorer, Responses, Stability  # noqa: E402
from diffforce.studies.tuning import loop as tuning  # noqa: E402

# One thread runs the responses, one the poles: a slow linearisation never holds up the responses.
WORKER = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="diffforce-responses")
POLES = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="diffforce-poles")
POLES_AFTER_S = 0.25
COLORS = {"position": "#1f77b4", "force": "#d62728"}
CHANNEL_KEYS = {"position": ("v", "v_d", "tangent position v [m]"), "force": ("f_n", "f_d", "normal force f_n [N]")}
STEP_METRICS = (("settling", "settling time"), ("overshoot", "overshoot"), ("peak", "peak"), ("peak_time", "peak at"),
                ("final", "final value"))
# a channel held at its reference, or tracking a moving one: how far it is off, not a step's shape
ERROR_METRICS = (("settling", "settling time"), ("largest_error", "largest error"), ("rms_error", "RMS error"),
                 ("final_error", "final error"))
INSTRUCTIONS = ("Move a slider or type a value (Enter): the responses, metrics and poles redraw for the current plant "
                "(colour) and its family (grey). Export the gains under the sliders, or tune from them at the bottom right.")
PAGE_WIDTH = 1340  # [px] the page fits a 1366 px wide screen
KNOBS_WIDTH, SLIDER_WIDTH, PLOT_WIDTH = 330, 215, 490  # [px] the sliders' column, a slider, a response plot

# Run in the browser: stamp each change, and time the frame after the redraw the server sends.
STAMP_JS = "window.diffforce.t0 = performance.now();"
# A redraw comes as one message, the tags of a model drawn nowhere: every array in one buffer, cut
# out here, and two texts. Measured in Chromium here, each thing Bokeh would otherwise do costs a
# frame: a message per source (it paints between messages, 25-40 ms apiece), an array received
# (compared and walked element by element, ~2 us each: base64 text is one string), and a Div's
# new text (it lays out the whole page again, 20-30 ms: the text goes into the Div's element, the
# sizes being fixed). The parts are set locally (sync: false): the server has no use for them.
REDRAW_JS = """
const [packed, layout, metrics_html, status_html] = cb_obj.tags;
if (typeof packed !== "string") return;
const bytes = Uint8Array.from(atob(packed), c => c.charCodeAt(0));
const flat = new Float64Array(bytes.buffer);
const data = {};
for (const [name, column, start, stop] of layout)
  (data[name] = data[name] || {})[column] = flat.subarray(start, stop);
for (const name in data) sources[name].setv({data: data[name]}, {sync: false, check_eq: false});
for (const [div, html] of [[metrics, metrics_html], [status, status_html]]) {
  const view = Bokeh.index.find_one(div);
  if (view != null && view.markup_el != null) {
    div.setv({text: html}, {silent: true});
    view.markup_el.innerHTML = html;
  } else div.setv({text: html}, {sync: false});  // a full layout, but shown all the same
}
const df = window.diffforce;
df.redraws += 1;
const t0 = df.t0;
// Bokeh paints in animation-frame callbacks it asked for before this one; the timeout runs after
// that frame is on screen.
requestAnimationFrame(() => setTimeout(() => {
  if (t0 !== null) { df.latencies.push(performance.now() - t0); df.t0 = null; }
  df.shown = df.redraws;
  painted.tags = [df.redraws];  // tells the server the responses are on screen: the poles come next
}, 0));
"""
SETUP_JS = "window.diffforce = window.diffforce || {t0: null, latencies: [], redraws: 0, shown: 0};"


@dataclasses.dataclass
class Compiled:
    """The server's one compile of each program, shared by every page, with its progress."""

    explorer: Explorer
    stage: str = "starting"
    started: float = dataclasses.field(default_factory=time.perf_counter)
    seconds: dict = dataclasses.field(default_factory=dict)
    error: str | None = None
    responses_ready: threading.Event = dataclasses.field(default_factory=threading.Event)
    stability_ready: threading.Event = dataclasses.field(default_factory=threading.Event)

    def compile(self) -> None:
        """Compile (and run once) both programs at the knobs' start: the pages wait for this."""
        try:
            values = self.explorer.initial()
            for name, program, ready in (("responses", self.explorer.responses, self.responses_ready),
                                         ("stability", self.explorer.stability, self.stability_ready)):
                self.stage, t0 = name, time.perf_counter()
                program(values)
                self.seconds[name] = time.perf_counter() - t0
                ready.set()
            self.stage = "ready"
        except Exception as err:  # shown on the page; the server keeps running
            self.error = f"{type(err).__name__}: {err}"
            self.responses_ready.set()
            self.stability_ready.set()


class Compiles:
    """Counts XLA compilations in this process (jax.monitoring), shown on the page: moving a knob
    must not add any."""

    EVENT = "/jax/core/compile/backend_compile_duration"

    def __init__(self):
        self.count = 0
        jax.monitoring.register_event_duration_secs_listener(self._heard)

    def _heard(self, event, duration, **_):
        if event == self.EVENT:
            self.count += 1


def shipped_configs(explorer: Explorer, folders=None) -> dict[str, Path]:
    """The tuning configs whose scenario is this one (`Explorer.names_this`), from ./tuning, the
    source checkout's tuning/ and a scenario file's own folder (where its configs sit beside it)."""
    folders = folders or [Path.cwd() / "tuning", Path(__file__).resolve().parents[3] / "tuning",
                          *([explorer.file.parent] if explorer.file is not None else [])]
    found = {}
    for folder in folders:
        for path in sorted(folder.glob("*.toml")) if folder.is_dir() else []:
            if path.resolve() == explorer.file:
                continue  # the scenario file itself
            try:
                cfg = reader.load(path)
            except (OSError, InputError):  # not offered; `diffforce tune` on it says what is wrong
                continue
            if explorer.names_this(cfg.get("scenario")):
                found.setdefault(path.name, path)
    return found


SOURCES = {"lines": [f"{c}{part}_{xy}" for c in CHANNEL_KEYS for part in ("_ref", "") for xy in "ty"],  # current plant
           "family": [f"{c}_{xy}" for c in CHANNEL_KEYS for xy in "ty"],  # the family's lines, NaN between them
           "frames": ["x", "y"], "arm": ["x", "y"], "surface": ["x", "y"]}  # the arm's poses over time, the one drawn


def _joined(lines: np.ndarray) -> np.ndarray:
    """(p, k) lines as one array with NaN between them: one line glyph, one buffer to send."""
    return np.concatenate([lines, np.full((len(lines), 1), np.nan)], axis=1).ravel()


def _packed(arrays: dict[str, dict[str, np.ndarray]]) -> tuple[str, list]:
    """{source: {column: array}} as one float64 buffer (base64) and its layout [source, column, start, stop]."""
    parts, layout, start = [], [], 0
    for name, columns in arrays.items():
        for key, values in columns.items():
            values = np.asarray(values, dtype=np.float64).ravel()
            parts.append(values)
            layout.append([name, key, start, start + values.size])
            start += values.size
    return base64.b64encode(np.concatenate(parts).astype("<f8").tobytes()).decode("ascii"), layout


class Html(str):
    """Text the page may show as HTML: built by `markup` from this module's literal tags and escaped values."""


def safe(value) -> Html:
    """value as the page shows it: Html as it is; anything else (a message, a file name, a config's
    value, a number) escaped, so it shows as the text it is and never becomes markup."""
    return value if isinstance(value, Html) else Html(html.escape(str(value), quote=True))


def markup(template: str, *values) -> Html:
    """template (a literal of this module, tags and all) with each {} filled by a value, escaped by `safe`."""
    return Html(template.format(*map(safe, values)))


def joined(separator: str, parts) -> Html:
    return Html(safe(separator).join(map(safe, parts)))


def show(div: Div, content) -> None:
    """The one way a Div of this page gets its text: `safe`, so only markup built here is HTML."""
    div.text = safe(content)


def _one_line(err: Exception) -> str:
    """An exception as the page says it: the user's mistake as its own message, anything else named by its type."""
    text = str(err) if isinstance(err, InputError) else f"{type(err).__name__}: {err}"
    return " ".join(text.split())


def is_step(t, y, ref, tolerance=0.01) -> bool:
    """Whether a response (t, y) with reference ref is a step to a set point: the reference holds its
    final value over the horizon's second half (within 2 % of the step) and the response starts more
    than `tolerance` (0.01 m or N, the tracking band) from it."""
    t, y, ref = (np.asarray(a, float) for a in (t, y, ref))
    ok = np.isfinite(t) & np.isfinite(ref)
    if not ok.any() or not np.isfinite(y[0]):
        return False
    target, late = ref[ok][-1], ok & (t >= 0.5 * t[ok][-1])
    moved = abs(target - y[0])
    return bool(moved > tolerance and np.ptp(ref[late]) <= 0.02 * moved)


def _fmt(value, digits=4) -> str:
    return f"{value:.{digits}g}" if math.isfinite(value) else ("never" if value > 0 else "-inf")


class Page:
    """One browser tab: its widgets, its knob values and its runs."""

    def __init__(self, doc, compiled: Compiled, compiles: Compiles, configs: dict[str, Path]):
        self.doc, self.compiled, self.compiles, self.configs = doc, compiled, compiles, configs
        self.ex = compiled.explorer
        # a robot's tool moves by millimetres: its position in mm, a planar arm's in m
        self.position_unit, self.position_scale = system_of(self.ex.base).POSITION_UNIT
        self.values = self.ex.initial()
        self.shown_values = None  # the values whose results are on screen
        self.running, self.dirty, self.quiet, self.missed_stability = False, False, False, False
        self.poles_busy = False
        self.tuning = None
        # fixed sizes: a text change then redraws the Div alone, not the page's layout
        self.status = Div(text="", css_classes=["df-status"], width=PAGE_WIDTH, height=24)
        self._build()
        # the first run starts once the browser shows the page: its redraw is then one the page sees
        self.said = 0
        self._say(markup("<b>starting</b>"))
        self._poll = None
        doc.on_event(DocumentReady, lambda event: self._start())

    def _start(self):
        if self._poll is None:
            self._poll = self.doc.add_periodic_callback(self._wait_for_compile, 250)

    # -- layout ---------------------------------------------------------------------------------
    def _build(self):
        self.setup = CustomJS(code=SETUP_JS)
        self.doc.js_on_event("document_ready", self.setup)
        self.knob_rows = {k.name: self._knob_row(k) for k in self.ex.knobs}
        groups = [("gain", "Gains"), ("plant", "Plant (real)"), ("model", "Model (assumed)")]
        panels = [TabPanel(title=title, child=column([self.knob_rows[k.name]["row"] for k in self.ex.knobs if k.group == g]))
                  for g, title in groups if any(k.group == g for k in self.ex.knobs)]
        knobs = column(Tabs(tabs=panels), self._export_panel(), width=KNOBS_WIDTH)
        self._figures()
        self.redraws = 0
        title = Div(text=self._header(), width=PAGE_WIDTH, css_classes=["df-header"])
        plots = column(row(self.fig["position"], self.fig["force"]), row(self.metrics, self.fig["poles"], self.fig["margin"]),
                       row(column(self.fig["arm"], self.scrub), self._tune_panel()))
        self.doc.add_root(column(title, self.status, row(knobs, plots), width=PAGE_WIDTH))
        self.doc.add_root(self.redraw)
        self.doc.title = f"diffforce explore: {self.ex.file.name if self.ex.file else self.ex.base.name}"

    def _header(self) -> Html:
        """The plant the page shows (scenario, arm, surface, controller, timing, family) and what to do."""
        b, fam = self.ex.base, self.ex.family
        arm = b.plant.arm
        arm_text = system_of(b).describe(arm)
        surface = type(b.plant.surface).__name__.lower()
        timing = (f"sampled at {1 / float(b.dt):g} Hz" + (f", {b.delay} periods delay" if b.delay else "")
                  if b.control == "sampled" else "continuous")
        unit = self.ex.field_unit(fam.name)
        if self.ex.file is not None:  # the file's name as the title, its path and its own description under it
            what = markup("<span class='df-file'>scenario file {}</span>: {}", str(self.ex.file),
                          scenario_file.read(self.ex.file).description or b.name)
            title = self.ex.file.name
        else:
            what, title = catalog.ALL.get(b.name, ""), b.name
        return markup("<h2 style='margin:2px 0'>diffforce explore: {}</h2><div>{}</div><div style='font-size:12px'>"
                      "arm: {}; surface: {} (k_e {} N/m); controller: {} ({} control); horizon {} s; family (grey): {} "
                      "plants, {} {} to {} {} (the controller's model kept)</div><div class='df-instructions' "
                      "style='margin-top:3px;color:#06c'><b>{}</b></div>", title, what, arm_text,
                      surface, f"{float(b.plant.contact.k_e):.4g}", type(b.gains).__name__, timing, f"{b.duration:g}",
                      len(fam.values), fam.name, f"{fam.values[0]:.4g}", f"{fam.values[-1]:.4g}", unit, INSTRUCTIONS)

    def _knob_row(self, knob):
        unit = f" [{knob.field.unit}]" if knob.field.unit else ""
        if knob.log:
            slider = Slider(start=math.log10(knob.lo), end=math.log10(knob.hi), value=math.log10(knob.value),
                            step=(math.log10(knob.hi) - math.log10(knob.lo)) / 400, title=f"{knob.name}{unit} (log)",
                            format=CustomJSTickFormatter(code="return Number(Math.pow(10, tick).toPrecision(4)).toString();"),
                            width=SLIDER_WIDTH, css_classes=[f"df-slider-{knob.name}"])
        else:
            slider = Slider(start=knob.lo, end=knob.hi, value=knob.value, step=(knob.hi - knob.lo) / 400,
                            title=f"{knob.name}{unit}", format="0[.]0000", width=SLIDER_WIDTH, css_classes=[f"df-slider-{knob.name}"])
        box = TextInput(value=f"{knob.value:.6g}", width=90, css_classes=[f"df-box-{knob.name}"], description=knob.field.help)
        note = Div(text="", width=KNOBS_WIDTH - 20, css_classes=[f"df-note-{knob.name}"],
                   styles={"color": "#b00", "font-size": "11px"})
        stamp = CustomJS(code=SETUP_JS + STAMP_JS)
        slider.js_on_change("value", stamp)
        box.js_on_change("value", stamp)
        slider.on_change("value", lambda attr, old, new, k=knob: self._slid(k, new))
        box.on_change("value", lambda attr, old, new, k=knob: self._typed(k, new))
        return {"row": column(row(slider, box), note), "slider": slider, "box": box, "note": note, "knob": knob}

    def _figures(self):
        self.fig = {}
        self.metrics = Div(text="", width=330, height=300, css_classes=["df-metrics"])
        # A source per length (a line glyph draws only part of a column padded with NaN), not per
        # line: each source is a message the browser applies and draws apart, 15-30 ms apiece
        self.src = {name: ColumnDataSource({c: [] for c in columns}) for name, columns in SOURCES.items()}
        # a redraw travels in the tags of a model drawn nowhere (REDRAW_JS); the browser answers in
        # another's once it is on screen
        self.redraw, self.painted = ColumnDataSource(name="redraw"), ColumnDataSource(name="painted")
        self.redraw.js_on_change("tags", CustomJS(
            args={"sources": {n: self.src[n] for n in ("lines", "family", "frames")}, "metrics": self.metrics,
                  "status": self.status, "painted": self.painted}, code=SETUP_JS + REDRAW_JS))
        self.painted.on_change("tags", lambda attr, old, new: self._painted())
        fam = self.ex.family
        for channel, (_key, _ref, label) in CHANNEL_KEYS.items():
            label = label.replace("[m]", f"[{self.position_unit}]")
            f = figure(width=PLOT_WIDTH, height=300, x_axis_label="time t [s]", y_axis_label=label, title=f"{channel} response",
                       tools="pan,wheel_zoom,box_zoom,reset,save")
            lines = self.src["lines"]
            f.line(f"{channel}_t", f"{channel}_y", source=self.src["family"], color="#999999", alpha=0.55, line_width=1,
                   legend_label=f"family ({fam.name})")
            f.line(f"{channel}_ref_t", f"{channel}_ref_y", source=lines, color="black", line_dash="dashed", line_width=1.2,
                   legend_label="desired")
            f.line(f"{channel}_t", f"{channel}_y", source=lines, color=COLORS[channel], line_width=2.2,
                   legend_label="current plant")
            f.legend.location = "bottom_right"
            f.legend.label_text_font_size = "9pt"
            self.fig[channel] = f
        # sampled poles in the s-plane (s = ln z / T) too, as plots.plot_poles draws them: in the z-plane
        # a robot's all sit at z = 1 (issue 38); the boundary is Re s = 0 either way
        f = figure(width=300, height=300, title="poles of the held loop (current plant)", match_aspect=True,
                   x_axis_label="Re s [1/s]", y_axis_label="Im s [1/s]", tools="pan,wheel_zoom,box_zoom,reset,save")
        f.add_layout(Span(location=0, dimension="height", line_color="black", line_dash="dashed"))
        self.src["poles"] = ColumnDataSource({"re": [], "im": []})
        self.src["poles"].js_on_change("data", CustomJS(code=SETUP_JS + "window.diffforce.poles = (window.diffforce.poles || 0) + 1;"))
        f.scatter("re", "im", source=self.src["poles"], marker="x", size=9, color="#9467bd", line_width=2)
        self.fig["poles"] = f
        log_x = bool(np.all(fam.values > 0) and fam.values[-1] / fam.values[0] > 20)
        unit = self.ex.field_unit(fam.name)
        f = figure(width=330, height=300, x_axis_type="log" if log_x else "linear", title="stability margin over the family",
                   x_axis_label=f"plant {fam.name}" + (f" [{unit}]" if unit else " [-]"), y_axis_label="max Re s [1/s]",
                   tools="pan,wheel_zoom,box_zoom,reset,save")
        f.add_layout(Span(location=0.0, dimension="width", line_color="black", line_dash="dashed"))
        self.src["margin"] = ColumnDataSource({"x": [], "y": []})
        self.src["margin_now"] = ColumnDataSource({"x": [], "y": []})
        f.line("x", "y", source=self.src["margin"], color="#555555")
        f.scatter("x", "y", source=self.src["margin"], size=6, color="#555555", legend_label="family")
        f.scatter("x", "y", source=self.src["margin_now"], marker="star", size=14, color="#ff7f0e", legend_label="current plant")
        f.legend.location = "top_left"
        f.legend.label_text_font_size = "8pt"
        self.fig["margin"] = f
        spatial = self.ex.view.across is not None
        f = figure(width=420, height=330, match_aspect=True, title="arm and surface" + (" (side view)" if spatial else ""),
                   x_axis_label="horizontal, base to tool [m]" if spatial else "x [m]",
                   y_axis_label="z [m]" if spatial else "y [m]", tools="pan,wheel_zoom,box_zoom,reset,save")
        f.line("x", "y", source=self.src["surface"], color="#666666", line_width=4, legend_label="surface (plant)")
        f.line("x", "y", source=self.src["arm"], color="#2ca02c", line_width=3)
        f.scatter("x", "y", source=self.src["arm"], size=7, color="#2ca02c", legend_label="arm")
        f.legend.location = "top_left"
        f.legend.label_text_font_size = "8pt"
        self.fig["arm"] = f
        self.scrub = Slider(start=0, end=self.ex.base.duration, value=self.ex.base.duration, step=self.ex.base.duration / 120,
                            title="time of the drawing [s]", width=420, css_classes=["df-scrub"])
        # scrubbing redraws from the poses already sent: no server round trip
        # frames holds FRAMES poses of `points` points, then the surface's line: the browser cuts out the
        # pose at the scrubbed time and the surface itself (one message from the server, not three)
        pose = CustomJS(args={"frames": self.src["frames"], "arm": self.src["arm"], "surface": self.src["surface"],
                              "scrub": self.scrub, "n": FRAMES, "T": self.ex.base.duration,
                              "points": self.ex.points_per_frame}, code="""
            const d = frames.data; if (!d.x || d.x.length < n * points) return;
            const i = Math.max(0, Math.min(n - 1, Math.floor(scrub.value / T * (n - 1) + 1e-9)));
            arm.setv({data: {x: d.x.slice(i * points, (i + 1) * points), y: d.y.slice(i * points, (i + 1) * points)}},
                     {sync: false});
            if (cb_obj === frames)
              surface.setv({data: {x: d.x.slice(n * points), y: d.y.slice(n * points)}}, {sync: false});""")
        self.scrub.js_on_change("value", pose)
        self.src["frames"].js_on_change("data", pose)

    def _export_panel(self):
        self.export_text = PreText(text="", width=KNOBS_WIDTH - 10, height=160, css_classes=["df-export"])
        kinds = (("gains", "--gains text"), ("toml", "TOML snippet"), ("yaml", "result YAML"), ("robot", "robot's file"))
        buttons = [Button(label=label, width=(KNOBS_WIDTH - 30) // len(kinds), css_classes=[f"df-export-{kind}"])
                   for kind, label in kinds]
        for b, (kind, _) in zip(buttons, kinds):
            b.on_click(lambda kind=kind: self._export(kind))
        return column(row(*buttons), self.export_text)

    def _tune_panel(self):
        options = list(self.configs)
        self.config_select = Select(title="tuning config (shipped, same scenario)", options=options or ["(none shipped)"],
                                    value=(options or ["(none shipped)"])[0], width=300, css_classes=["df-config"])
        self.upload = FileInput(accept=".toml", title="or upload a config", width=300)
        self.uploaded = None  # (file name, base64 content) once the user picks a file
        # the browser sends the file, then its name, in one message: read both once all of it is applied
        self.upload.on_change("value", lambda attr, old, new: self.doc.add_next_tick_callback(self._read_upload))
        self.tune_steps = Spinner(title="evaluations", low=1, high=10000, step=1, value=30, width=100, css_classes=["df-steps"])
        self.tune_button = Button(label="tune from these gains", button_type="primary", width=180, css_classes=["df-tune"])
        self.tune_button.on_click(self._start_tune)
        self.use_button = Button(label="use the tuned gains", width=180, disabled=True, css_classes=["df-use-tuned"])
        self.use_button.on_click(self._use_tuned)
        self.tune_status = Div(text="", width=420, css_classes=["df-tune-status"])
        f = figure(width=420, height=200, title="tuning loss", x_axis_label="evaluation (count)", y_axis_label="loss J [-]",
                   y_axis_type="log", tools="pan,wheel_zoom,box_zoom,reset,save")
        self.src["loss"] = ColumnDataSource({"n": [], "loss": [], "best": []})
        f.scatter("n", "loss", source=self.src["loss"], size=4, color="#999999", legend_label="each evaluation")
        f.line("n", "best", source=self.src["loss"], color="#1f77b4", line_width=2, legend_label="best so far")
        f.legend.label_text_font_size = "8pt"
        self.fig["loss"] = f
        return column(self.config_select, self.upload, row(self.tune_steps, self.tune_button), self.use_button, f,
                      self.tune_status)

    # -- knob changes ---------------------------------------------------------------------------
    def _slid(self, knob, position):
        if self.quiet:
            return
        value = 10.0 ** position if knob.log else float(position)
        value = float(f"{value:.6g}")  # what the box shows is what runs
        widgets = self.knob_rows[knob.name]
        self.quiet = True
        widgets["box"].value = f"{value:.6g}"
        self.quiet = False
        show(widgets["note"], "")
        self._set(knob.name, value)

    def _typed(self, knob, text):
        if self.quiet:
            return
        widgets = self.knob_rows[knob.name]
        problem = knob.problem(text.strip())
        if problem is not None:  # the message beside the box; the last valid result stays
            show(widgets["note"], problem)
            return
        show(widgets["note"], "")
        value = float(text)
        self._move_slider(knob, value)
        self._set(knob.name, value)

    def _move_slider(self, knob, value):
        s = self.knob_rows[knob.name]["slider"]
        position = math.log10(value) if knob.log and value > 0 else value
        if knob.log and value <= 0:
            return
        self.quiet = True
        s.start, s.end = min(s.start, position), max(s.end, position)
        s.value = position
        self.quiet = False

    def _set(self, name, value):
        self.values[name] = value
        self._request()

    def set_values(self, values: dict) -> None:
        """Move knobs to values (the tuner's result), boxes and sliders with them, then run once."""
        for name, value in values.items():
            if name in self.knob_rows:
                knob = self.knob_rows[name]["knob"]
                self.quiet = True
                self.knob_rows[name]["box"].value = f"{value:.6g}"
                self.quiet = False
                self._move_slider(knob, float(value))
                self.values[name] = float(f"{value:.6g}")
        self._request()

    # -- runs -----------------------------------------------------------------------------------
    def _wait_for_compile(self):
        c = self.compiled
        if c.error:
            self._say(markup("<b style='color:#b00'>could not compile: {}</b>", c.error))
        elif not c.responses_ready.is_set():
            self._say(markup("<b>compiling the responses of {} plants ({} s so far)</b>; this happens once per scenario "
                             "structure, every change afterwards re-runs the compiled program",
                             len(c.explorer.family.values) + 1, f"{time.perf_counter() - c.started:.0f}"))
            return
        elif not c.stability_ready.is_set():
            self.fig["poles"].title.text = f"poles: compiling the linearisation ({time.perf_counter() - c.started:.0f} s)"
        if c.error:
            self.doc.remove_periodic_callback(self._poll)
            return
        if self.shown_values is None and not self.running:
            self._request()  # the first result, as soon as the responses can run
        elif c.stability_ready.is_set():
            self.doc.remove_periodic_callback(self._poll)  # the poles compiled: one more run draws them
            if self.missed_stability and self.shown_values is not None:
                self._poles_if_quiet(self.shown_values)

    def _request(self):
        if not self.compiled.responses_ready.is_set() or self.compiled.error:
            return
        if self.running:
            self.dirty = True  # folded into the run after this one
            return
        self.running, self.dirty = True, False
        WORKER.submit(self._work, dict(self.values))

    def _work(self, values):
        """In the worker thread: the responses, and why they cannot be shown if they cannot. The
        result goes to the page in a callback of its own, so the browser gets it at once."""
        try:
            t0 = time.perf_counter()
            result = self.ex.responses(values)
            seconds = time.perf_counter() - t0
            problem = self.ex.diagnose(values) if self.ex.flagged(result) else None
        except Exception as err:  # shown on the page; the server keeps running
            message = f"internal error: {type(err).__name__}: {err}"
            self.doc.add_next_tick_callback(lambda: self._failed(message))
            return
        self.doc.add_next_tick_callback(lambda: self._show(values, result, problem, seconds))

    def _show(self, values, result, problem, seconds):
        self.running = False
        if problem is None:
            self._draw(values, result, seconds)
        else:
            self._say(markup("<b style='color:#b00'>{}</b>; the last valid result stays on screen", problem))
        if self.dirty:  # newer values arrived meanwhile: run those
            self._request()

    def _painted(self):
        """The browser shows the responses: the poles follow once the knobs rest for POLES_AFTER_S
        (they cost a linearisation per plant, and must not hold up the next responses)."""
        self.missed_stability = not self.compiled.stability_ready.is_set()
        values = self.shown_values
        if values is not None and not self.missed_stability:
            self.doc.add_timeout_callback(lambda: self._poles_if_quiet(values), int(1000 * POLES_AFTER_S))

    def _poles_if_quiet(self, values):
        if values is not self.shown_values or self.running or self.poles_busy:
            return  # newer values are (or will be) on screen; their own paint asks again
        self.poles_busy = True
        POLES.submit(self._work_stability, values)

    def _work_stability(self, values):
        try:
            stab = self.ex.stability(values)
        except Exception as err:
            message = f"poles: {type(err).__name__}: {err}"
            self.doc.add_next_tick_callback(lambda: self._failed(message))
            return
        self.doc.add_next_tick_callback(lambda: self._show_stability(values, stab))

    def _show_stability(self, values, stab):
        self.poles_busy = False
        if values is self.shown_values:
            self._draw_stability(stab)
        elif self.shown_values is not None:
            self._poles_if_quiet(self.shown_values)

    def _failed(self, message):
        self._say(markup("<b style='color:#b00'>{}</b>", message))
        self.running = self.poles_busy = False

    # -- drawing --------------------------------------------------------------------------------
    def _draw(self, values, r: Responses, seconds: float):
        self.shown_values = values
        fam = self.ex.family
        lines, family = {}, {}
        for channel, (key, ref, _) in CHANNEL_KEYS.items():
            scale = self.position_scale if channel == "position" else 1.0
            (t, y), (tr, yr) = r.lines[key], r.lines[ref]
            y, yr = scale * y, scale * yr
            family |= {f"{channel}_t": _joined(t[1:]), f"{channel}_y": _joined(y[1:])}
            lines |= {f"{channel}_ref_t": tr[0], f"{channel}_ref_y": yr[0], f"{channel}_t": t[0], f"{channel}_y": y[0]}
        frames = r.frames
        arrays = {"lines": lines, "family": family,
                  "frames": {"x": np.concatenate([frames[:, :, 0].ravel(), r.surface[:, 0]]),
                             "y": np.concatenate([frames[:, :, 1].ravel(), r.surface[:, 1]])}}
        notes = []
        if not r.step_ok[0]:
            notes.append(markup("<b style='color:#a60'>the step-size rule is broken for the current plant: dt is too long "
                                "for its stiffest mode, so `diffforce simulate` would refuse these values</b>"))
        if r.diverged_at[0] <= r.frame_times[0]:
            notes.append(markup("<b style='color:#b00'>no solution to draw: the step is beyond the integrator's own "
                                "stability bound for these values</b>"))
        elif math.isfinite(r.diverged_at[0]):
            notes.append(markup("<b style='color:#b00'>the current plant's rollout diverges at t = {} s</b> (drawn up to "
                                "there)", f"{r.diverged_at[0]:.4g}"))
        n_div = int(np.sum(np.isfinite(r.diverged_at[1:])))
        if n_div:
            notes.append(markup("<b style='color:#b00'>{} of {} family plants diverge</b>", n_div, len(fam.values)))
        ms = 1e3 * seconds
        seconds = self.compiled.seconds
        poles = f"poles {seconds['stability']:.1f} s" if "stability" in seconds else "poles still compiling"
        n = self.compiles.count
        # what compiled is the server's concern, not the plant's: kept in the page (tests, benchmarks), not shown
        compiled = markup("answered in <span data-computed-ms='{}'>{} ms</span><span hidden data-compiles='{}'>; compiled "
                          "once at start (responses {} s, {}); {} XLA compilations in all</span>", f"{ms:.1f}", f"{ms:.0f}",
                          n, f"{seconds.get('responses', 0):.1f}", poles, n)
        self.redraws += 1
        status = markup("{}<span data-redraw='{}'></span>", joined("; ", notes + [compiled]), self.redraws)
        # REDRAW_JS writes both as the Divs' innerHTML: `safe` is the rule there too
        self.redraw.tags = [*_packed(arrays), safe(self._metrics_html(r)), safe(status)]

    def _say(self, message) -> None:
        """A status message from the server: plain text, or Html from `markup`. The browser sets the
        text of each redraw itself, so a message is made to differ from the last one the server sent
        (Bokeh sends changes only)."""
        self.said += 1
        show(self.status, markup("{}<span data-said='{}'></span>", message, self.said))

    def _metrics_html(self, r: Responses) -> Html:
        """The current plant's metrics per channel: a step's shape (settling, overshoot, peak) where the
        channel steps to a set point (`is_step`), else how far it is off its reference (largest, RMS
        and final error); the position in the page's unit."""
        rows = []
        for channel in ("position", "force"):
            m = {k: float(v[0]) for k, v in r.metrics[channel].items()}
            scale, unit = (self.position_scale, self.position_unit) if channel == "position" else (1.0, "N")
            settling = m[self.ex.settling_metric]
            key, ref, _ = CHANNEL_KEYS[channel]
            step = is_step(r.lines[key][0][0], r.lines[key][1][0], r.lines[ref][1][0])
            cells = {"settling": f"{_fmt(settling)} s" if math.isfinite(settling) else "never",
                     "overshoot": f"{m['overshoot']:.3g} %", "peak": f"{scale * m['peak']:.4g} {unit}",
                     "peak_time": f"{m['peak_time']:.4g} s", "final": f"{scale * m['final']:.4g} {unit}",
                     "largest_error": f"{scale * m['largest_error']:.3g} {unit}",
                     "rms_error": f"{scale * m['rms_error']:.3g} {unit}",
                     "final_error": f"{scale * abs(m['steady_state_error']):.3g} {unit}"}
            keys = {"settling": self.ex.settling_metric}
            what = "step to its set point" if step else "held at or tracking its reference"
            rows.append(markup("<tr><th colspan=2 style='text-align:left;color:{}'>{} <span style='font-weight:normal;"
                               "color:#555'>({})</span></th></tr>", COLORS[channel], channel, what))
            for name, label in STEP_METRICS if step else ERROR_METRICS:
                rows.append(markup("<tr><td>{}</td><td data-key='{}.{}'>{}</td></tr>", label, channel, keys.get(name, name),
                                   cells[name]))
        fam_ts = r.metrics["force"][self.ex.settling_metric][1:]
        done = fam_ts[np.isfinite(fam_ts)]
        spread = (f"family force settling: {done.min():.3g} to {done.max():.3g} s" if done.size else
                  "no family plant's force settles") + (f" ({len(fam_ts) - done.size} never)" if done.size < len(fam_ts) else "")
        band = ("2 % band" if self.ex.settling_metric == "settling_time" else
                f"|error| < 0.01 ({0.01 * self.position_scale:g} mm, 0.01 N)" if self.position_scale != 1 else "|error| < 0.01 m or N")
        return markup("<b>current plant</b> (settling: {}, as <code>diffforce settling</code>)<table style='font-size:12px;border-spacing:0;line-height:1.25'>"
                      "{}</table><div style='font-size:11px'>{}</div>", band, joined("", rows), spread)  # noqa: E501

    def _draw_stability(self, s: Stability):
        lam, margin, family = s.poles, s.margin, s.family_margins
        note = ""
        if s.kind == "spectral_radius":  # sampled: s = ln z / T, and max Re s = ln(max |z|) / T
            dt = float(self.ex.base.dt)
            lam = s_plane(lam, dt)
            with np.errstate(divide="ignore"):
                margin, family = np.log(margin) / dt, np.log(family) / dt
            at_zero = int(np.sum(~np.isfinite(lam)))
            note = f" ({at_zero} at z = 0 not drawn)" if at_zero else ""
        self.src["poles"].data = {"re": np.real(lam), "im": np.imag(lam)}
        self.src["margin"].data = {"x": self.ex.family.values, "y": family}
        now = float(self.values.get(self.ex.family.name, np.nan))
        self.src["margin_now"].data = {"x": [now], "y": [margin]}
        verdict = "stable" if s.margin < s.level else "UNSTABLE"
        self.fig["poles"].title.text = f"poles: max Re s {float(margin):.4g} 1/s, {verdict}{note}"

    # -- export and tuning ----------------------------------------------------------------------
    def _export(self, kind):
        v = self.shown_values or self.values
        if kind == "gains":
            self.export_text.text = f"--gains {self.ex.gains_text(v)}"
            moved = self.ex.moved_plant(v)
            if moved:
                self.export_text.text += "\n--set " + ",".join(f"{n}={x:.6g}" for n, x in moved.items())
        elif kind == "toml":
            self.export_text.text = self.ex.toml_snippet(v)
        elif kind == "robot":  # the parameter file the deployed controller loads (docs/deployed.md)
            files = self.ex.deployed_files(v)
            self.export_text.text = ("\n".join(f"# {name}\n{text}" for name, text in files.items()) if files else
                                     f"{type(self.ex.base.gains).__name__} is diffforce's own law: no deployed "
                                     "controller loads a file for it (docs/deployed.md lists those that do)")
        else:
            gains = {k.name: v[k.name] for k in self.ex.knobs if k.group == "gain" and v[k.name] != k.value}
            doc = {"controller": type(self.ex.base.gains).__name__, "scenario": self.ex.scenario_ref,
                   "gains": tuning.gains_document(self.ex.base, gains),
                   "plant": {k.name: v[k.name] for k in self.ex.knobs if k.group == "plant"},
                   "model": {k.name: v[k.name] for k in self.ex.knobs if k.group == "model"}}
            self.export_text.text = msgspec.yaml.encode(doc).decode()

    def _config(self) -> dict:
        """The chosen config, read as `diffforce tune` reads a file: InputError for anything unreadable."""
        if self.uploaded is not None:
            name, content = self.uploaded
            where = f"the uploaded config {name!r}"
            try:
                data = base64.b64decode(content, validate=True)
            except (TypeError, ValueError):  # binascii.Error is a ValueError
                raise InputError(f"{where}: the browser sent no readable file; pick it again") from None
            return reader.parse(data, where)
        if self.config_select.value not in self.configs:
            raise InputError(f"no tuning config for {self.ex.scenario_ref} is shipped: upload one")
        return reader.load(self.configs[self.config_select.value])

    def _read_upload(self):
        try:
            name = self.upload.filename
        except ValueError:  # bokeh's UnsetValueError: a browser that sent no name
            name = "(no name)"
        self._uploaded(name, self.upload.value)

    def _uploaded(self, name, content):
        """Read the picked file at once: what is wrong with it shows before anyone presses tune."""
        self.uploaded = (name, content)
        try:
            cfg = self._config()
        except Exception as err:  # InputError, or a fault of the upload itself: a message, never a silent failure
            show(self.tune_status, markup("<span style='color:#b00'>{}</span>", _one_line(err)))
            return
        show(self.tune_status, f"{name}: tunes {cfg.get('scenario')!r}; press the button to tune from these gains")

    def _start_tune(self):
        if self.tuning is not None and self.tuning.is_alive():
            show(self.tune_status, "a tuning run is under way")
            return
        try:
            cfg = self._config()
            if not self.ex.names_this(cfg.get("scenario")):
                raise InputError(f"the config tunes scenario {cfg.get('scenario')!r}, this page shows {self.ex.scenario_ref!r}")
            if not isinstance(self.tune_steps.value, int) or self.tune_steps.value < 1:
                raise InputError(f"evaluations = {self.tune_steps.value!r}: give a whole number >= 1")
            tune = cfg.get("tune")
            if isinstance(tune, dict) and isinstance(tune.get("gains"), list):  # else the tuner says what is wrong
                tune["initial"] = {g: self.values[g] for g in tune["gains"] if isinstance(g, str) and g in self.values}
        except Exception as err:  # a message on the page, never a callback failing in silence
            show(self.tune_status, markup("<span style='color:#b00'>{}</span>", _one_line(err)))
            return
        self.src["loss"].data = {"n": [], "loss": [], "best": []}
        self.tune_button.disabled, self.use_button.disabled = True, True
        history, steps = [], int(self.tune_steps.value)
        show(self.tune_status, "compiling the tuning loss (once per config)...")
        def post(callback) -> bool:
            """Hand callback to the page; False once its tab is closed (the tuning then stops)."""
            try:
                self.doc.add_next_tick_callback(callback)
                return True
            except Exception:
                return False

        def heard(entry, best):
            history.append((entry["evaluation"], entry["loss"], best["loss"] if best else entry["loss"]))
            return not post(lambda: self._tune_progress(list(history), steps))

        def run():
            try:
                result = tuning.tune(cfg, steps=steps, progress=False, stability=False, on_evaluation=heard)
                post(lambda: self._tune_done(result))
            except Exception as err:
                message = _one_line(err)
                post(lambda: self._tune_failed(message))
        self.tuning = threading.Thread(target=run, daemon=True, name="diffforce-tune")
        self.tuning.start()

    def _tune_progress(self, history, steps):
        n, loss, best = zip(*history)
        self.src["loss"].data = {"n": list(n), "loss": list(loss), "best": list(best)}
        show(self.tune_status, f"evaluation {n[-1]} of at most {steps}: J = {loss[-1]:.5g}, best {best[-1]:.5g}")

    def _tune_done(self, result):
        self.tuned = result.final.gains
        self.tune_button.disabled, self.use_button.disabled = False, False
        gains = ", ".join(f"{k}={v:.4g}" for k, v in result.final.gains.items())
        show(self.tune_status, markup("J {} → {} in {} evaluations ({}); {}. The margins over its training plants: "
                                      "<code>diffforce tune</code> reports them", f"{result.initial.loss:.5g}",
                                      f"{result.final.loss:.5g}", result.evaluations, result.stopped, gains))

    def _tune_failed(self, message):
        self.tune_button.disabled = False
        show(self.tune_status, markup("<span style='color:#b00'>{}</span>", message))

    def _use_tuned(self):
        self.set_values(self.tuned)


def listen_error(address: str, port: int, err: OSError) -> UsageError:
    """Why the server cannot listen at address:port, naming the option at fault and its value (an
    OSError here is the command line's, not the disk's)."""
    if isinstance(err, socket.gaierror):
        return UsageError(f"--address={address}: not an IP address or a host name that resolves ({err.strerror}); "
                          "give an address of this machine, e.g. 127.0.0.1 (this machine only) or 0.0.0.0 (every interface)")
    if err.errno == errno.EADDRNOTAVAIL:
        return UsageError(f"--address={address}: not an address of this machine ({err.strerror}); give one of its "
                          "own, e.g. 127.0.0.1 (this machine only) or 0.0.0.0 (every interface)")
    if err.errno == errno.EADDRINUSE:
        return UsageError(f"--port={port}: already in use at {address}; choose another port, or 0 for any free one")
    if err.errno == errno.EACCES:
        return UsageError(f"--port={port}: not allowed at {address} ({err.strerror}; ports below 1024 need privileges); "
                          "choose another port, or 0 for any free one")
    return UsageError(f"--address={address} --port={port}: cannot listen there ({err.strerror or err}); choose "
                      "another address or port (0: any free one)")


def _free_port(address: str, port: int) -> int:
    """port, or a free one at address for port 0 (the page's origin must be named before the server
    starts); a bad address fails here as `listen_error`."""
    if port != 0:
        return port
    try:
        family = socket.getaddrinfo(address, 0, type=socket.SOCK_STREAM)[0][0]
        with socket.socket(family) as probe:
            probe.bind((address, 0))
            return probe.getsockname()[1]
    except OSError as err:
        raise listen_error(address, 0, err) from None


def serve(explorer: Explorer, port: int = 5006, address: str = "127.0.0.1", ready=None) -> None:
    """Serve the page until interrupted; print its address. ready(url), if given, is called once
    the server listens (tests use it)."""
    logging.basicConfig(level=logging.WARNING, format="diffforce explore: %(levelname)s: %(message)s")  # callbacks' errors
    port = _free_port(address, port)
    compiled, compiles = Compiled(explorer), Compiles()
    configs = shipped_configs(explorer)
    def page(doc):
        try:
            Page(doc, compiled, compiles, configs)
        except Exception:  # said where the user started the server, not only as the browser's 500
            import traceback
            traceback.print_exc()
            raise
    app = Application(FunctionHandler(page))
    hosts = {"127.0.0.1", "localhost", address}
    if address in ("0.0.0.0", "::"):  # every interface: the pages come from this machine's names
        name = socket.gethostname()
        try:
            hosts |= {name, *socket.gethostbyname_ex(name)[2]}
        except OSError:  # a machine whose own name does not resolve: its name alone
            hosts.add(name)
    origins = [f"{host}:{port}" for host in sorted(hosts)]
    try:
        server = Server({"/": app}, port=port, address=address, allow_websocket_origin=origins, num_procs=1)
    except OSError as err:
        raise listen_error(address, port, err) from None
    server.start()
    url = f"http://{'127.0.0.1' if address in ('127.0.0.1', '0.0.0.0') else address}:{port}/"
    threading.Thread(target=compiled.compile, daemon=True, name="diffforce-compile").start()
    print(f"diffforce explore: serving {explorer.scenario_ref} at {url} (compiling; the page shows progress); "
          "Ctrl-C stops", flush=True)
    if ready is not None:
        ready(url)
    try:
        server.io_loop.start()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
