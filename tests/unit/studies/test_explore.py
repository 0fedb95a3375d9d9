"""The interactive tuner's computation (studies/explore.py), without a browser: its numbers against
the commands and functions that compute them on their own, its compile count, its input errors."""
import tomllib

import numpy as np
import pytest
from compile_counter import CompileCounter

from diffforce.analysis import stability
from diffforce.errors import InputError
from diffforce.simulation import robots
from diffforce.simulation.library import scenario
from diffforce.simulation.parameters import vary
from diffforce.simulation.rollout import simulate
from diffforce.studies import settling
from diffforce.studies.config import schema
from diffforce.studies.config.reader import base_scenario
from diffforce.studies.explore import Explorer, envelope, family_of

GAINS = {"kp": 25.0, "kv": 7.0}


@pytest.fixture(scope="module")
def explorer():
    return Explorer(scenario("stiffness_slanted", duration=4.0), family=family_of(scenario("stiffness_slanted"), "k_e=300:30000:4"))


@pytest.mark.slow
def test_moving_the_knobs_never_compiles_again(explorer):
    counter = CompileCounter()
    explorer.responses(explorer.initial())
    explorer.stability(explorer.initial())
    before = counter.count
    for i in range(4):
        values = {**explorer.initial(), "kp": 10.0 + 7 * i, "k_e": 500.0 * (i + 1), "offset_model": 2.1 + 0.01 * i}
        explorer.responses(values)
        explorer.stability(values)
    assert counter.count == before


@pytest.mark.slow
def test_the_settling_times_are_those_of_the_settling_command(explorer):
    """The explorer measures the stored samples; `settling_curve` runs the metric inside the scan,
    with its band from a first rollout: two paths to the same numbers."""
    values = {**explorer.initial(), **GAINS, "k_e": 2000.0}  # the model keeps its k_e of 1000
    r = explorer.responses(values)
    scn = explorer.scenario(values)
    plants = np.concatenate([[2000.0], explorer.family.values])
    for channel in ("position", "force"):
        curve = settling.settling_curve(scn, channel, plants, "step")
        np.testing.assert_allclose(r.metrics[channel]["settling_time"], curve.t_s, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_each_line_is_its_plants_rollout_thinned_without_losing_a_peak(explorer):
    values = {**explorer.initial(), **GAINS}
    r = explorer.responses(values)
    for i, k_e in enumerate(np.concatenate([[values["k_e"]], explorer.family.values])):
        traj = simulate(vary(explorer.scenario(values), {"k_e": k_e}))
        for key in ("v", "f_n"):
            t, y = r.lines[key][0][i], r.lines[key][1][i]
            full = np.asarray(traj[key])
            assert np.max(y) == np.max(full) and np.min(y) == np.min(full)
            # every kept sample is the rollout's own, at its own time
            np.testing.assert_array_equal(np.interp(t, np.asarray(traj["t"]), full)[:50], y[:50])


def test_envelope_keeps_each_buckets_extremes_in_time_order():
    t = np.linspace(0.0, 1.0, 1001)
    y = np.sin(40 * t) + 0.1 * np.cos(333 * t)
    tt, yy = (np.asarray(a) for a in envelope(t, y, 50))
    assert tt.shape == (100,) and np.all(np.diff(tt) >= 0)
    width = -(-1001 // 50)
    padded = np.concatenate([y, np.full(50 * width - 1001, y[-1])])  # the last buckets repeat the last sample
    for b in range(50):
        chunk = padded[b * width:(b + 1) * width]
        assert sorted(yy[2 * b:2 * b + 2]) == [chunk.min(), chunk.max()]


@pytest.mark.slow
def test_the_poles_and_margins_are_those_of_the_stability_curve(explorer):
    values = {**explorer.initial(), **GAINS}
    s = explorer.stability(values)
    scn = explorer.scenario(values)
    curve = stability.stability_curve(scn, explorer.family.values)
    np.testing.assert_allclose(s.family_margins, curve.margin.value, rtol=1e-10)
    direct = np.sort_complex(np.asarray(stability.poles(scn)))
    np.testing.assert_allclose(np.sort_complex(s.poles), direct, rtol=1e-10)


@pytest.mark.slow
def test_a_diverging_rollout_is_reported_where_it_diverges():
    ex = Explorer(scenario("stiffness_slanted", duration=4.0, control="sampled", delay=20))
    r = ex.responses({**ex.initial(), "kp": 500.0, "kv": 0.0, "k_e": 1e5})
    t = r.diverged_at[0]
    assert 0 < t < 4.0
    drawn = r.lines["v"][0][0][np.isfinite(r.lines["v"][1][0])]
    assert drawn.max() < t  # drawn up to the divergence, not beyond
    assert np.isinf(ex.responses(ex.initial()).diverged_at[0])


def test_bad_values_are_named_with_what_is_allowed(explorer):
    problems = explorer.problems({"kp": -1.0, "kv": "abc", "k_e": float("nan"), "offset": 2.0})
    assert set(problems) == {"kp", "kv", "k_e"}
    assert "kp = -1" in problems["kp"] and "> 0" in problems["kp"]
    assert "'abc'" in problems["kv"] and "not a number" in problems["kv"]
    with pytest.raises(InputError, match="unknown knob.*'kq'"):
        explorer.problems({"kq": 1.0})
    # a start inside the surface: the compiled program flags it, `check` says why
    values = {**explorer.initial(), "offset": 1.0}
    r = explorer.responses(values)
    assert r.start_depth[0] > 0.1 and explorer.flagged(r) and not explorer.flagged(explorer.responses(explorer.initial()))
    assert "inside the plant surface" in explorer.diagnose(values)


def test_plant_and_family_options_are_checked():
    scn = scenario("stiffness_slanted")
    with pytest.raises(InputError, match="--plant: 'kp' is not a plant parameter"):
        Explorer(scn, plant=("kp",))
    with pytest.raises(InputError, match="absent.*--set b_e"):
        Explorer(scn, plant=("b_e",))
    for bad in ("k_e=1:0", "k_e=-5:10", "q=1:2", "k_e=1:2:0", "k_e"):
        with pytest.raises(InputError, match="--family"):
            family_of(scn, bad)
    assert np.allclose(family_of(scn, "offset=2:2.2:3").values, [2.0, 2.1, 2.2])  # linear where it may be negative


def test_the_exports_give_back_the_same_controller(explorer):
    values = {**explorer.initial(), **GAINS, "k_e": 3000.0}
    assert explorer.gains_text(values) == "kp=25,kv=7"
    snippet = tomllib.loads(explorer.toml_snippet(values))
    assert snippet["tune"]["initial"] == GAINS
    assert snippet["set"] == {"k_e": 3000.0, "k_e_model": 1000.0}  # else [set] would move the model with the plant
    scn = base_scenario(schema.decode({k: v for k, v in snippet.items() if k != "tune"}, schema.Base))
    assert scn.steps == explorer.base.steps
    assert float(scn.plant.contact.k_e) == 3000.0 and float(scn.model.contact.k_e) == 1000.0


@pytest.mark.slow
def test_a_spatial_arm_is_drawn_from_the_side_with_its_table():
    if not robots.available():
        pytest.skip("the robot descriptions (example-robot-data) are not installed")
    ex = Explorer(scenario("panda_press_table", duration=0.05))
    assert [k.name for k in ex.knobs if k.group != "gain"] == ["k_e", "offset", "payload", "k_e_model", "offset_model",
                                                             "payload_model"]
    r = ex.responses(ex.initial())
    assert r.frames.shape[1:] == (ex.points_per_frame, 2) == (9, 2)
    np.testing.assert_allclose(r.surface[:, 1], float(ex.base.plant.surface.offset))  # the table, flat at its height
    tool = r.frames[0, -1]
    assert tool[1] - float(ex.base.plant.surface.offset) == pytest.approx(0.05, abs=1e-6)  # 5 cm above it at t = 0


@pytest.mark.slow
def test_the_tuner_reports_each_evaluation_and_stops_when_asked():
    from diffforce.studies.tuning import loop
    heard = []

    def listen(entry, best):
        heard.append((entry["evaluation"], entry["loss"], best["loss"]))
        return len(heard) == 3  # the page's "stop" would say this
    cfg = {"task": "hook", "scenario": "stiffness_slanted", "duration": 1.0,
           "loss": {"terms": [{"kind": "ise", "channel": "position"}]},
           "tune": {"gains": ["kp", "kv"], "optimizer": "adam", "steps": 10, "initial": {"kp": 20.0, "kv": 5.0}}}
    result = loop.tune(cfg, progress=False, stability=False, on_evaluation=listen)
    assert result.stopped == "caller" and result.evaluations == 3
    assert [h[1] for h in heard] == [h["loss"] for h in result.history]
    assert all(b == min(h[1] for h in heard[:i + 1]) for i, (_, _, b) in enumerate(heard))
