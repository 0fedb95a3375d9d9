"""Every tuning loss term against a NumPy evaluation of the stored trajectory; the model rule;
schedules and stopping rules of the tuner; the smooth settling surrogate against the exact metric."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce.analysis import metrics
from diffforce.studies.config import schema
from diffforce.studies.tuning import loop as tuning

STEPS, DT = 800, 1e-3


def single_plant_task(terms, scenario="stiffness_slanted"):
    cfg = {"scenario": scenario, "duration": STEPS * DT, "loss": {"terms": terms}, "tune": {"gains": ["kv"]}}
    return tuning.task_and_settings(cfg)[0]


def numpy_loss(term, tr):
    """docs/spec.md §5's left Riemann sums written out over the stored samples (the last has weight 0)."""
    key, ref_key = {"position": ("v", "v_d"), "force": ("f_n", "f_d")}.get(term.get("channel"), (None, None))
    t = tr["t"][:-1]
    w = term.get("weight", 1.0)
    if term["kind"] in ("ise", "iae", "itae"):
        e = (tr[ref_key] - tr[key])[:-1] / term.get("scale", 1.0)
        f = {"ise": e**2, "iae": np.abs(e), "itae": t * np.abs(e)}[term["kind"]]
        return w * np.mean(f)
    if term["kind"] == "effort":
        return w * np.mean(tr["tau1"][:-1] ** 2 + (tr["tau2"][:-1] - 2 * 9.81) ** 2)
    if term["kind"] == "torque_limit":
        soft = term.get("softness", 0.1)
        excess = lambda tau: (soft * np.logaddexp(0.0, (np.abs(tau) - term["limit"]) / soft)) ** 2
        return w * np.mean(excess(tr["tau1"][:-1]) + excess(tr["tau2"][:-1]))
    if term["kind"] == "peak":
        b = term.get("sharpness", 10.0)
        y = tr[key]
        return w * (np.log(np.sum(DT * np.exp(b * (y[:-1] - y.max())))) + b * y.max() - np.log(STEPS * DT)) / b
    raise ValueError(term)


@pytest.mark.parametrize("term", [
    {"kind": "ise", "channel": "force", "scale": 0.1},
    {"kind": "iae", "channel": "position", "scale": 0.05, "weight": 3.0},
    {"kind": "itae", "channel": "force", "scale": 0.5},
    {"kind": "effort", "weight": 1e-3},
    {"kind": "torque_limit", "limit": 15.0, "weight": 2.0, "softness": 0.5},
    {"kind": "peak", "channel": "force", "sharpness": 4.0},
], ids=lambda t: t["kind"])
@pytest.mark.slow
def test_each_loss_term_equals_its_numpy_evaluation(term):
    task = single_plant_task([term])
    tr = {k: np.asarray(v) for k, v in df.simulate(task.base).items()}
    np.testing.assert_allclose(float(task.loss(jnp.log(jnp.asarray(task.initial)))), numpy_loss(term, tr), rtol=1e-10)


@pytest.mark.slow
def test_terms_add_and_the_batch_aggregates():
    terms = [{"kind": "ise", "channel": "force", "scale": 0.1}, {"kind": "peak", "channel": "force", "sharpness": 4.0}]
    cfg = {"scenario": "stiffness_slanted", "duration": STEPS * DT, "batch": {"k_e": [500.0, 2000.0]},
           "loss": {"terms": terms, "aggregate": "max"}, "tune": {"gains": ["kv"]}}
    task = tuning.task_and_settings(cfg)[0]
    per_plant = []
    for k_e in (500.0, 2000.0):
        tr = {k: np.asarray(v) for k, v in df.simulate(df.with_params(task.base, k_e=k_e, k_e_model=1000.0)).items()}
        per_plant.append(sum(numpy_loss(t, tr) for t in terms))
    np.testing.assert_allclose(float(task.loss(jnp.log(jnp.asarray(task.initial)))), max(per_plant), rtol=1e-10)


@pytest.mark.slow
def test_smooth_settling_approaches_the_exact_settling_time():
    # A response that leaves its band once: the surrogate tends to the exact metric as sharpness grows.
    scn = df.scenario("hybrid_slanted").replace(steps=8000)
    m = metrics.response_metrics(scn, "force")
    assert int(m["band_crossings"]) == 1
    exact = float(m["settling_time"])
    gaps = [abs(float(metrics.smooth_settling_time(scn, "force", sharpness=s)) - exact) for s in (10.0, 100.0, 1000.0)]
    # down to the Riemann sum's resolution: half a sample period
    assert gaps[2] <= gaps[1] < gaps[0] and gaps[2] < 1e-3


@pytest.mark.slow
def test_a_plant_parameter_sets_the_model_unless_the_model_is_named():
    # Hybrid control decouples exactly when the model is the plant (docs/spec.md §4), for any masses.
    exact = lambda t: np.sin(t) - (np.exp((-5 + 15**0.5) * t) - np.exp((-5 - 15**0.5) * t)) / (2 * 15**0.5)
    both = df.simulate(df.with_params(df.scenario("hybrid_slanted").replace(steps=3000), m1=2.0, m2=0.5))
    np.testing.assert_allclose(np.asarray(both["v"]), exact(np.asarray(both["t"])), atol=1e-6)
    apart = df.simulate(df.with_params(df.scenario("hybrid_slanted").replace(steps=3000), m1=2.0, m1_model=1.0))
    assert np.max(np.abs(np.asarray(apart["v"]) - exact(np.asarray(apart["t"])))) > 1e-3


@pytest.mark.parametrize("schedule,expected", [
    ("cosine", lambda k: 0.1 * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi * k / 20)))),
    ("exponential", lambda k: 0.1 * 0.05 ** (k / 20)),
    ("constant", lambda k: 0.1 + 0 * k),
])
def test_schedules_give_the_learning_rates_they_name(schedule, expected):
    settings = schema.TunerSettings(optimizer="sgd", learning_rate=0.1, steps=20, schedule=schedule).resolved()
    opt = tuning._optimizer(settings, np.full(1, -1e9), np.full(1, 1e9))
    state = opt.init(np.zeros(1))
    steps = []
    for k in range(6):  # gradient 1 everywhere: each step is -lr_k
        x_before = state["trial"].copy()
        state, _ = opt.tell(state, 0.0, np.ones(1))
        steps.append(float(state["trial"][0] - x_before[0]) if k else None)
    got = [-s for s in steps[1:]]
    np.testing.assert_allclose(got, [expected(k) for k in range(1, 6)], rtol=1e-6)


def stop_reason(history_losses, **settings):
    base = {"target": None, "gtol": 0.0, "rtol": 0.0, "window": 3, "patience": 0}
    history = [{"evaluation": i + 1, "loss": v, "accepted": True} for i, v in enumerate(history_losses)]

    class Flat:  # a converged-nowhere optimiser state: only the history decides
        lo, hi = np.zeros(1), np.ones(1)

        def converged(self, state):
            return False

        def current(self, state):
            return np.full(1, 0.5), 0.0, np.full(1, 1.0)
    return tuning._should_stop(history, None, Flat(), schema.TunerSettings(**base | settings))


def test_stopping_rules():
    assert stop_reason([3.0, 2.0, 1.0], target=1.5) == "target"
    assert stop_reason([3.0, 2.0, 1.0], target=0.5) is None
    assert stop_reason([1.0, 0.99999, 0.99998, 0.99997], rtol=1e-4) == "converged"
    assert stop_reason([1.0, 0.9, 0.8, 0.7], rtol=1e-4) is None
    assert stop_reason([1.0, 2.0, 2.0, 2.0], patience=3) == "patience"
    assert stop_reason([1.0, 2.0, 2.0], patience=3) is None
    assert stop_reason([1.0], gtol=2.0) == "gradient"


@pytest.mark.slow
def test_the_sweep_one_pass_path_equals_single_rollouts():
    from diffforce.studies.sweeps import definition as sweep
    cfg = {"scenario": "hybrid_slanted", "duration": 1.0, "axes": {"kNp": [5.0, 40.0], "kNv": [3.0, 12.0]},
           "metrics": {"target": "reference"}}
    s = sweep.sweep_from_config(cfg)
    assert s.passes == 1
    rows = jax.jit(jax.vmap(s.row_metrics))(s.parameters(0, 4))
    for i, (kNp, kNv) in enumerate(s.parameters(0, 4)):
        scn = df.with_params(s.base, kNp=kNp, kNv=kNv)
        end = s.base.steps * float(s.base.dt)
        m = metrics.response_metrics(scn, "force", target=float(scn.reference.force(end)))
        for name in ("settling_time", "peak", "ise", "final"):
            np.testing.assert_allclose(rows[f"force_{name}"][i], m[name], rtol=1e-10, err_msg=name)


@pytest.mark.slow
def test_metric_terms_equal_their_definitions():
    # settling: the smooth surrogate; overshoot: weight·softplus(overshoot - limit)², the overshoot
    # from the exact step metrics (tested against python-control in test_metrics)
    settle = {"kind": "settling", "channel": "force", "sharpness": 20.0}
    over = {"kind": "overshoot", "channel": "force", "limit": 100.0, "weight": 0.001}
    scn = single_plant_task([settle]).base
    for term, expected in ((settle, float(metrics.smooth_settling_time(scn, "force", sharpness=20.0))),
                           (over, 0.001 * np.logaddexp(0.0, float(metrics.response_metrics(scn, "force")["overshoot"]) - 100.0) ** 2)):
        task = single_plant_task([term])
        np.testing.assert_allclose(float(task.loss(jnp.log(jnp.asarray(task.initial)))), expected, rtol=1e-10)


@pytest.mark.slow
def test_saturation_and_lateral_terms_equal_their_numpy_evaluation():
    """On a spatial arm whose effort limits are lowered to 3 N m: the saturation term integrates the
    command before the clip (the sample's tau_cmd, whose clip is the applied tau), and the lateral
    channel is the second tangent coordinate."""
    import msgspec

    from diffforce.analysis import terms as T
    base = df.scenario("panda_wipe_impedance", duration=0.3)
    limit = 3.0
    scn = base.replace(plant=base.plant._replace(arm=base.plant.arm.replace(effort_limit=jnp.full(7, limit))))
    tr = {k: np.asarray(v) for k, v in df.simulate(scn).items()}
    cmd, tau = (np.stack([tr[f"{p}{i + 1}"] for i in range(7)]) for p in ("tau_cmd", "tau"))
    assert np.mean(np.abs(cmd) > limit) > 0.05  # it saturates
    np.testing.assert_array_equal(tau, np.clip(cmd, -limit, limit))
    w, soft = 2.0, 0.05
    hinge = (soft * np.logaddexp(0.0, (np.abs(cmd) / limit - 1.0) / soft)) ** 2
    expected = {"saturation": w * np.mean(np.sum(hinge, axis=0)[:-1]),
                "lateral": np.mean(((tr["c2_d"] - tr["c2"]) / 1e-3)[:-1] ** 2)}
    for kind, term in (("saturation", {"kind": "saturation", "weight": w, "softness": soft}),
                       ("lateral", {"kind": "ise", "channel": "lateral", "scale": 1e-3})):
        got = float(T.plant_loss([msgspec.convert(term, T.AnyTerm)], scn))
        np.testing.assert_allclose(got, expected[kind], rtol=1e-10)
    assert expected["lateral"] > 1.0  # the tip leaves the circle's start: a term that can fail


def test_saturation_and_lateral_terms_refuse_planar_arms():
    from diffforce.analysis import losses
    scn = df.scenario("stiffness_slanted", duration=0.01)
    with pytest.raises(df.InputError, match="saturation term needs an arm with effort limits"):
        losses.saturation(scn.plant.arm)
    with pytest.raises(df.InputError, match="channel='lateral' needs the sample column 'c2'"):
        df.rollout(scn, losses.time_average([losses.tracking("lateral")], scn.duration))
