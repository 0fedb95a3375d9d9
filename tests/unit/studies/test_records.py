"""The typed records at the study seams (studies/records.py): each one's JSON is the file's documented
keys (docs/spec.md §7), reads back strictly (an unknown key is an error) and equal; optimiser states
checkpointed mid-run continue bit for bit as an uninterrupted run."""
import json
import math

import msgspec
import numpy as np
import pytest
from paths import ROOT

from diffforce import _io
from diffforce.errors import InputError
from diffforce.studies import records
from diffforce.studies.config import schema
from diffforce.studies.sweeps import run as sweep_run
from diffforce.studies.sweeps.evaluation import Float64Difference, Spread
from diffforce.studies.tuning import loop as tuning
from diffforce.studies.tuning import margins, optimize

# The keys docs/spec.md §7 and docs/tuning.md give each file, in the order they are written.
REPORT_KEYS = ["margin", "stable_below", "units", "plants", "ranges"]
RANGE_KEYS = ["unit", "training", "status", "stable_from", "stable_to", "searched", "log"]
START_KEYS = ["config", "config_digest", "scenario", "rows", "columns", "dtype", "passes", "steps", "devices",
              "versions", "complete"]
SUMMARY_KEYS = START_KEYS + ["resumed_at_row", "evaluated_rows", "chunk", "compile_s", "wall_s", "written_s",
                             "unstable_rows", "invalid_rows", "rows_per_s", "rollout_steps_per_s"]


def through_json(record, enc_hook=records.encode_hook):
    """The record as write_json writes it, parsed back (strict JSON: a non-standard token fails)."""
    return json.loads(_io.json_text(records.builtins(record, enc_hook)), parse_constant=lambda name: pytest.fail(name))


# ---------------------------------------------------------------------------------------------
# The tuner's settings

def test_tuner_settings_fill_in_the_optimisers_defaults_and_round_trip():
    lbfgs = schema.decode({"bounds": {"kp": [1.0, 2.0]}}, schema.TunerSettings).resolved()
    adam = schema.decode({"optimizer": "adam"}, schema.TunerSettings).resolved()
    # docs/tuning.md: learning rate 0.05 and a constant schedule; rtol 1e-4 for lbfgs, off for first-order
    assert (adam.learning_rate, adam.schedule, adam.rtol, lbfgs.rtol) == (0.05, "constant", 0.0, 1e-4)
    for settings in (lbfgs, adam):
        assert records.decode(through_json(settings), schema.TunerSettings) == settings
    with pytest.raises(msgspec.ValidationError, match="unknown field `gains`"):  # what to tune is the Tune's
        records.decode(through_json(lbfgs) | {"gains": ["kp"]}, schema.TunerSettings)


def test_tuner_settings_encode_as_the_settings_a_checkpoint_digest_was_made_of(tmp_path):
    """The digest of a tuning run's settings is what a resume checks: the record encodes every key
    of the settings table, the CMA-ES phases' too (a checkpoint of L-BFGS alone, made before
    them, is another tuner's and is refused rather than resumed into this one)."""
    from tuning_configs import small_cfg
    _, settings = tuning.task_and_settings(small_cfg(tmp_path, "lbfgs", steps=3))
    assert type(settings) is schema.TunerSettings
    assert records.builtins(settings) == {
        "optimizer": "lbfgs", "learning_rate": 0.05, "schedule": "constant", "steps": 3, "bounds": {}, "target": None,
        "patience": 0, "checkpoint_every": 2, "optimizer_args": {}, "gradient": "auto", "gtol": 1e-8, "rtol": 1e-4,
        "window": 5, "search": "cma", "search_evaluations": 250, "search_sigma": 0.3, "search_seed": 0,
        "check_gradient": True}


# ---------------------------------------------------------------------------------------------
# Optimiser states: checkpointed after any evaluation, a run continues to the same iterates

def rosenbrock(x):
    """Rosenbrock's function in 3 variables and its gradient (hand-derived); NaN beyond x2 = 0.7,
    so a first-order step there is rejected and the step halved."""
    if x[2] > 0.7:
        return float("nan"), np.full(3, np.nan)
    f = sum(100 * (x[i + 1] - x[i] ** 2) ** 2 + (1 - x[i]) ** 2 for i in range(2))
    g = np.zeros(3)
    for i in range(2):
        g[i] += -400 * x[i] * (x[i + 1] - x[i] ** 2) - 2 * (1 - x[i])
        g[i + 1] += 200 * (x[i + 1] - x[i] ** 2)
    return float(f), g


KINDS = [("lbfgs", {})] + [(name, {"learning_rate": 0.05, "schedule": "cosine"}) for name in schema.OPTIMIZERS[1:]]


def same_state(a, b) -> bool:
    """Field by field, bit for bit (arrays by value and dtype)."""
    if type(a) is not type(b):
        return False
    for name in a.__struct_fields__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, msgspec.Struct) or isinstance(y, msgspec.Struct):  # a phase's state inside the tuner's
            if not same_state(x, y):
                return False
        elif isinstance(x, tuple) and isinstance(y, tuple) and not all(isinstance(u, str) for u in x + y):
            if len(x) != len(y) or not all(np.array_equal(u, v) and u.dtype == v.dtype for u, v in zip(x, y)):
                return False
        elif isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.dtype == y.dtype
                    and np.array_equal(x, y)):
                return False
        elif x != y:
            return False
    return True


@pytest.mark.parametrize("name,args", KINDS, ids=[k for k, _ in KINDS])
def test_a_checkpointed_optimiser_continues_bit_for_bit(tmp_path, name, args):
    """Every optimiser the tuner offers, checkpointed through checkpoint.json's own encoding after
    each evaluation and restored into a fresh optimiser (as a resumed process builds it), asks for
    exactly the points an uninterrupted run asks for, mid-line-search included."""
    settings = schema.TunerSettings(optimizer=name, steps=16, **args).resolved()
    lo, hi, x0 = np.full(3, -3.0), np.full(3, 3.0), np.array([-1.2, 1.0, 0.5])
    whole_opt, steps = tuning._optimizer(settings, lo, hi), settings.steps
    state, asked, states, history = whole_opt.init(x0), [], [], []
    for k in range(steps):
        asked.append(whole_opt.ask(state).copy())
        value, grad = rosenbrock(asked[-1])
        state, accepted = whole_opt.tell(state, value, grad)
        history.append({"evaluation": k + 1, "loss": value, "gains": asked[-1].tolist(), "accepted": accepted})
        states.append(state)
    assert not all(h["accepted"] for h in history)  # a line-search trial, or a rejected step, is among them
    fresh = tuning._optimizer(settings, lo, hi)
    counts = dict.fromkeys(tuning.COUNTS, 0)
    for k in range(1, steps):
        saved = json.loads(_io.json_text(tuning._checkpoint("digest", states[k - 1], counts, history[:k], 1.0)))
        state, _, restored_history, _ = tuning._restore(saved, fresh.init(x0), tmp_path / "checkpoint.json")
        assert same_state(state, states[k - 1]), k
        np.testing.assert_array_equal([h["loss"] for h in restored_history], [h["loss"] for h in history[:k]])
        for j in range(k, steps):
            assert np.array_equal(fresh.ask(state), asked[j]), (k, j)
            state, _ = fresh.tell(state, *rosenbrock(asked[j]))
        assert same_state(state, states[-1]), k


def test_a_state_of_another_optimiser_is_named():
    lbfgs = optimize.Lbfgs(np.zeros(2), np.ones(2))
    adam = tuning._optimizer(schema.TunerSettings(optimizer="adam").resolved(), np.zeros(2), np.ones(2))
    with pytest.raises(msgspec.ValidationError, match="unknown field `s`"):
        optimize.from_json(optimize.to_json(lbfgs.init(np.full(2, 0.5))), adam.init(np.full(2, 0.5)))
    with pytest.raises(InputError, match="trial has shape \\(3,\\)"):
        optimize.from_json(optimize.to_json(optimize.Lbfgs(np.zeros(3), np.ones(3)).init(np.full(3, 0.5))),
                           lbfgs.init(np.full(2, 0.5)))


# ---------------------------------------------------------------------------------------------
# The tuned gains' stability report

def hand_report() -> margins.MarginsReport:
    return margins.MarginsReport(
        margin="spectral_radius", stable_below=1.0,
        units={"spectral_radius": "1", "damping_ratio": "1", "natural_frequency": "rad/s", "k_e": "N/m"},
        plants=[{"k_e": 500.0, "spectral_radius": 0.95, "damping_ratio": 0.7, "natural_frequency": 44.7, "stable": True},
                {"k_e": 2000.0, "spectral_radius": 1.02, "damping_ratio": -0.1, "natural_frequency": 9.0, "stable": False}],
        ranges={"k_e": margins.StableRange(unit="N/m", training=(500.0, 2000.0), status=margins.STABLE,
                                           stable_from=None, stable_to=2100.5, searched=(5.0, 2e5), log=True)})


def test_the_margins_report_writes_its_documented_keys_and_reads_back_equal():
    rep = hand_report()
    data = through_json(rep)
    assert list(data) == REPORT_KEYS and list(data["ranges"]["k_e"]) == RANGE_KEYS
    assert margins.read(data) == rep
    assert rep["ranges"]["k_e"]["stable_to"] == rep.ranges["k_e"].stable_to == 2100.5  # read as its JSON is
    with pytest.raises(KeyError):
        rep["stable"]
    for where in (data, data["ranges"]["k_e"]):
        where["extra"] = 1
        with pytest.raises(msgspec.ValidationError, match="unknown field `extra`"):
            margins.read(data)
        del where["extra"]
    # a plant whose linearisation found no fixed point: its NaN margin is null, and reads back as None
    rep = msgspec.structs.replace(rep, plants=[{"k_e": 500.0, "spectral_radius": math.nan, "damping_ratio": math.nan,
                                                "natural_frequency": math.nan, "stable": None}])
    assert margins.read(through_json(rep)).plants[0] == {"k_e": 500.0, "spectral_radius": None, "damping_ratio": None,
                                                         "natural_frequency": None, "stable": None}


def test_gains_yaml_says_an_open_end_in_words():
    doc = margins.document(hand_report())
    assert doc["ranges"]["k_e"]["stable_from"] == "below the searched range (5 N/m)"
    assert doc["ranges"]["k_e"]["stable_to"] == 2100.5 and list(doc) == REPORT_KEYS


@pytest.mark.parametrize("path", sorted((ROOT / "figures").glob("tuning_*_result.json")), ids=lambda p: p.name)
def test_the_shipped_tuning_results_decode_strictly(path):
    """Every result.json kept in figures/ that this report wrote (an older one has `level`, not
    `stable_below`) decodes into the record with no key left over or missing."""
    stability = json.loads(path.read_text())["stability"]
    if "level" in stability:
        pytest.skip("written by an older report (docs/generate.py reads it as such)")
    rep = margins.read(stability)
    assert through_json(rep) == stability


@pytest.mark.slow
def test_a_short_tunes_result_json_decodes_strictly(tmp_path):
    """A real short tune (the tuning tests' small task, tests/support/tuning_configs.py, 2
    evaluations): result.json's stability report and checkpoint.json read back into their records
    strictly, equal to what the run returned."""
    from tuning_configs import small_cfg
    result = tuning.tune(small_cfg(tmp_path, "lbfgs", steps=2), tmp_path / "run", progress=False)
    saved = json.loads((tmp_path / "run" / "result.json").read_text())
    rep = margins.read(saved["stability"])
    assert isinstance(rep, margins.MarginsReport) and list(saved["stability"]) == REPORT_KEYS
    assert through_json(rep) == through_json(result.stability) == saved["stability"]
    assert [p["k_e"] for p in rep.plants] == [800.0, 1200.0] and set(rep.ranges) == {"k_e"}
    with pytest.raises(msgspec.ValidationError, match="unknown field `extra`"):
        margins.read(saved["stability"] | {"extra": None})
    ckpt = json.loads((tmp_path / "run" / "checkpoint.json").read_text())
    back = records.decode(ckpt, tuning._Checkpoint[optimize.HybridState], optimize.decode_array)
    assert [h.evaluation for h in back.history] == [1, 2] and back.counts == result.counts
    with pytest.raises(msgspec.ValidationError, match="unknown field `extra`"):
        records.decode(ckpt | {"state": ckpt["state"] | {"extra": 1}}, tuning._Checkpoint[optimize.HybridState],
                       optimize.decode_array)


# ---------------------------------------------------------------------------------------------
# The sweep's summary

def hand_summary(**changes) -> sweep_run.SweepSummary:
    return sweep_run.SweepSummary(**{
        "config": {"scenario": "stiffness_slanted", "axes": {"k_e": [300.0, 3000.0]}}, "config_digest": "0123456789abcdef",
        "scenario": "stiffness_slanted", "rows": 2, "columns": ["row", "k_e", "stable"], "dtype": "float64", "passes": 1,
        "steps": 1000, "devices": ["TFRT_CPU_0"], "versions": {"diffforce": "0.1"}, "complete": True, "resumed_at_row": 0,
        "evaluated_rows": 2, "chunk": 2, "compile_s": 1.5, "wall_s": 0.25, "written_s": 0.3, "unstable_rows": 0,
        "invalid_rows": 0, "rows_per_s": 8.0, "rollout_steps_per_s": 8000.0} | changes)


def test_the_sweep_summary_writes_its_documented_keys_and_reads_back_equal():
    plain = hand_summary()
    assert list(through_json(plain)) == SUMMARY_KEYS  # float64: no float64_difference key at all
    assert "float64_difference" not in through_json(plain) and records.decode(through_json(plain), type(plain)) == plain
    with pytest.raises(KeyError):
        plain["float64_difference"]
    f32 = hand_summary(dtype="float32", rows_per_s=None, float64_difference=Float64Difference(
        rows=2, relative_difference={"force_final": Spread(max=1e-4, median=5e-5), "force_ise": Spread(max=None, median=None)}))
    data = through_json(f32)
    assert list(data) == SUMMARY_KEYS + ["float64_difference"] and data["rows_per_s"] is None
    assert data["float64_difference"] == {"rows": 2, "relative_difference": {"force_final": {"max": 1e-4, "median": 5e-5},
                                                                           "force_ise": {"max": None, "median": None}}}
    assert records.decode(data, sweep_run.SweepSummary) == f32
    assert f32["float64_difference"]["relative_difference"]["force_final"]["max"] == 1e-4
    start = sweep_run.SweepStart(**{k: getattr(plain, k) for k in sweep_run.SweepStart.__struct_fields__})
    assert list(through_json(start)) == START_KEYS and records.decode(through_json(start), sweep_run.SweepStart) == start
    with pytest.raises(msgspec.ValidationError, match="missing required field `resumed_at_row`"):
        records.decode(through_json(start), sweep_run.SweepSummary)  # a sweep still running has no timing yet


@pytest.mark.slow
def test_a_short_sweeps_json_decodes_strictly(tmp_path):
    from sweep_configs import short_sweep
    result = sweep_run.run(short_sweep(duration=0.2, chunk=12), tmp_path, progress=False)
    saved = json.loads((tmp_path / "sweep.json").read_text())
    assert list(saved) == SUMMARY_KEYS
    assert records.decode(saved, sweep_run.SweepSummary) == result.summary
    with pytest.raises(msgspec.ValidationError, match="unknown field `extra`"):
        records.decode(saved | {"extra": 0}, sweep_run.SweepSummary)
