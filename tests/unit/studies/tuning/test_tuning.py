"""Gradients through the rollout, the canonical loss, and the tuner's contracts."""
import json

import jax
import jax.numpy as jnp
import msgspec
import numpy as np
import oracle as ref
import pytest
from jax.test_util import check_grads
from paths import ROOT
from tuning_configs import small_cfg

import diffforce as df
from diffforce.analysis import losses
from diffforce.errors import InputError
from diffforce.studies.config import reader as config
from diffforce.studies.config import schema
from diffforce.studies.tuning import loop as tuning
from diffforce.studies.tuning import optimize

CANONICAL = ROOT / "tuning" / "hybrid_slanted_robust.toml"


def short_loss(name, steps=100, spring="one_sided", **fixed):
    base = df.with_params(df.scenario(name, spring=spring).replace(steps=steps), **fixed)
    terms = [losses.tracking("position", 0.01), losses.tracking("force", 0.1)]
    return jax.jit(lambda **p: df.rollout(df.with_params(base, **p), losses.time_average(terms, steps * 1e-3)))


# stiffness_slanted (and stiffness_ellipse below) start on the surface and leave it inside the first RK4 step: the kink of one-sided contact inside a step
# makes the discrete loss non-smooth there, so its derivative check uses the two-sided spring.
@pytest.mark.parametrize("name,spring,params", [
    ("hybrid_slanted", "one_sided", {"kTp": 10.0, "kNv": 10.0, "k_e": 1200.0, "k_e_model": 1000.0}),
    ("stiffness_slanted", "two_sided", {"kp": 10.0, "kv": 10.0, "m1": 1.0, "angle_deg": 45.0}),
])
@pytest.mark.slow
def test_check_grads_both_modes(name, spring, params):
    loss = short_loss(name, spring=spring)
    keys = list(params)
    f = lambda x: loss(**dict(zip(keys, x)))
    check_grads(f, (jnp.array(list(params.values())),), order=1, modes=["fwd", "rev"], atol=1e-5, rtol=1e-5)


@pytest.mark.slow
def test_ellipse_axes_gradient_matches_central_differences():
    loss = short_loss("stiffness_ellipse", spring="two_sided")
    f = lambda x: loss(kp=10.0, a=x[0], b=x[1])
    x = jnp.array([2.0, 1.0])
    grad, h = jax.grad(f)(x), 1e-6
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        np.testing.assert_allclose(grad[i], (f(x + e) - f(x - e)) / (2 * h), rtol=1e-5)


def canonical_loss_numpy(gains, k_e):
    """docs/spec.md §5 recomputed with the independent NumPy model: ZOH, one RK4 step per 1 ms period."""
    system = ref.System("plane", "hybrid", gains, ref.sine(1.0), ref.rise, k_e=k_e, k_e_model=1000.0)
    q = np.array([(3 / np.sqrt(2)) / np.sqrt(2), -(3 / np.sqrt(2)) / np.sqrt(2)])
    y, dt, total = np.concatenate([q, np.zeros(2)]), 1e-3, 0.0
    for k in range(6000):
        t = k * dt
        f = system.force(y[:2])
        tau = system.torque(t, y[:2], y[2:], f)
        x = system.h(y[:2])
        total += ((np.sin(t) - x[1]) / 0.01) ** 2 + ((1 - np.exp(-t) - f[0]) / 0.1) ** 2 + 1e-3 * np.sum((tau - system.G) ** 2)
        field = lambda s, yy: np.concatenate([yy[2:], (tau - system.G - system.J(yy[:2]).T @ system.force(yy[:2])) / system.M])
        k1 = field(t, y); k2 = field(t, y + dt / 2 * k1); k3 = field(t, y + dt / 2 * k2); k4 = field(t, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return total / 6000


@pytest.mark.slow
def test_canonical_loss_is_spec_value_and_independent_recomputation():
    task, _ = tuning.task_and_settings(config.load(CANONICAL))
    J = float(task.loss(jnp.log(jnp.full(4, 10.0))))
    assert abs(J - 9.7752) < 5e-5  # docs/spec.md §5: J = 9.7752 at the book gains
    independent = np.mean([canonical_loss_numpy([10.0] * 4, k) for k in (500.0, 1000.0, 2000.0)])
    np.testing.assert_allclose(J, independent, rtol=1e-9)


@pytest.mark.slow
def test_canonical_gradient_matches_central_differences():
    task, _ = tuning.task_and_settings(config.load(CANONICAL))
    theta = jnp.log(jnp.array([30.0, 20.0, 50.0, 8.0]))
    value, grad = jax.jit(tuning.value_and_grad_forward(task.loss))(theta)
    f = jax.jit(task.loss)
    h = 1e-5
    for i in range(4):
        e = jnp.zeros(4).at[i].set(h)
        fd = (f(theta + e) - f(theta - e)) / (2 * h)
        np.testing.assert_allclose(grad[i], fd, rtol=1e-5)
    assert abs(float(value) - float(f(theta))) < 1e-12


@pytest.mark.slow
def test_gradients_finite_at_contact_onset():
    # Both scenarios start exactly on the surface (d = 0), where max(0, d) has its kink.
    for name, keys in (("stiffness_slanted", ("kp", "kv", "k_e")), ("hybrid_slanted", ("kNp", "kNv", "k_e"))):
        loss = short_loss(name, steps=50)
        f = lambda x: loss(**dict(zip(keys, x)))
        x = jnp.array([10.0, 10.0, 1000.0])
        for grad in (jax.grad(f)(x), jax.jacfwd(f)(x)):
            assert np.all(np.isfinite(np.asarray(grad))), grad


def test_aggregates():
    x = jnp.array([1.0, 5.0, 2.0, 8.0])
    assert float(losses.aggregate(x, "mean")) == 4.0
    assert float(losses.aggregate(x, "max")) == 8.0
    assert float(losses.aggregate(x, "cvar", 0.5)) == 6.5  # mean of the worst half


@pytest.mark.slow
@pytest.mark.parametrize("opt,steps", [("adam", 6), ("lbfgs", 12)])
def test_a_run_killed_at_any_evaluation_resumes_to_the_same_result(tmp_path, monkeypatch, opt, steps):
    cfg = small_cfg(tmp_path, opt, steps=steps)
    whole = tuning.tune(cfg, tmp_path / "whole", progress=False, stability=False)
    assert whole.final.loss < whole.initial.loss
    trials = [h["evaluation"] for h in whole.history if not h["accepted"]]  # mid-line-search points
    for kill_at in sorted({3, 4, *trials[:1]}):  # the process dies during evaluation kill_at, between checkpoints or on one
        real_tell, calls = type(tuning._optimizer(tuning.task_and_settings(cfg)[1], 0, 1)).tell, []

        def dying_tell(self, state, value, grad):
            calls.append(1)
            if len(calls) == kill_at:
                raise KeyboardInterrupt
            return real_tell(self, state, value, grad)

        monkeypatch.setattr(type(tuning._optimizer(tuning.task_and_settings(cfg)[1], 0, 1)), "tell", dying_tell)
        with pytest.raises(KeyboardInterrupt):
            tuning.tune(cfg, tmp_path / f"killed{kill_at}", progress=False, stability=False)
        monkeypatch.undo()
        resumed = tuning.tune(cfg, tmp_path / f"killed{kill_at}", resume=True, progress=False, stability=False)
        assert resumed.final == whole.final, kill_at
        assert [h["loss"] for h in resumed.history] == [h["loss"] for h in whole.history], kill_at
        assert resumed.counts == whole.counts, kill_at
    saved = json.loads((tmp_path / "whole" / "result.json").read_text())
    assert {"task", "initial", "final", "history", "rollouts", "wall_s", "versions", "counts", "compile_s"} <= set(saved)
    assert sum(saved["counts"].values()) - saved["counts"]["rollouts"] == saved["evaluations"] == len(saved["history"])
    assert saved["counts"]["rollouts"] == 2 * saved["evaluations"]  # two plants, one pass each


@pytest.mark.slow
def test_a_finished_run_is_not_overwritten_and_a_damaged_checkpoint_is_named(tmp_path):
    cfg = small_cfg(tmp_path, "lbfgs", steps=3)
    tuning.tune(cfg, tmp_path / "run", progress=False, stability=False)
    with pytest.raises(InputError, match="holds a tuning run already"):
        tuning.tune(cfg, tmp_path / "run", progress=False, stability=False)
    (tmp_path / "run" / "checkpoint.json").write_text('{"config": ')
    with pytest.raises(InputError, match="checkpoint.json is damaged"):
        tuning.tune(cfg, tmp_path / "run", resume=True, progress=False, stability=False)


@pytest.mark.slow
def test_the_default_tuner_compiles_once(tmp_path, caplog):
    import logging
    cfg = small_cfg(tmp_path, "lbfgs", steps=12)
    with jax.log_compiles(), caplog.at_level(logging.WARNING):
        result = tuning.tune(cfg, tmp_path / "run", progress=False)
    compiles = [r for r in caplog.records if "tuning_value_and_grad" in r.getMessage() and "Compiling" in r.getMessage()]
    assert result.evaluations >= 8 and len(compiles) == 1


@pytest.mark.slow
def test_non_finite_steps_are_rejected(tmp_path):
    cfg = small_cfg(tmp_path, opt="sgd", lr=5e4)  # a step of e^(huge) in the gains diverges
    result = tuning.tune(cfg, tmp_path / "bad", progress=False)
    rejected = [h for h in result.history if h.get("rejected")]
    assert rejected and not any(h["accepted"] for h in rejected)
    assert np.isfinite(result.final.loss)
    assert all(np.isfinite(result.final.gains[g]) for g in ("kTp", "kNp"))


@pytest.mark.parametrize("opt", [optimize.Lbfgs(np.zeros(2), np.ones(2)),
                                 optimize.FirstOrder(__import__("optax").adam(0.1), np.zeros(2), np.ones(2))])
def test_a_non_finite_initial_loss_is_an_error(opt):
    state = opt.init(np.full(2, 0.5))
    with pytest.raises(InputError, match="not finite at the initial point"):
        opt.tell(state, np.nan, np.zeros(2))


@pytest.mark.parametrize("change,message", [
    ({"learning_rate": 0.1}, "'learning_rate' applies to first-order optimizers"),
    ({"optimizer_args": {"momentum": 0.9}}, r"\[tune.optimizer_args\]: unknown key 'momentum'"),
    ({"gradient": "sideways"}, "key tune.gradient = 'sideways': Invalid enum value 'sideways'"),
    ({"patience": -1}, "key tune.patience = -1: Expected `int` >= 0"),
    ({"gains": ["kTp", "kTp"]}, "'kTp' appears more than once"),
    ({"gains": []}, r"key tune.gains = \[\]: Expected `array` of length >= 1"),
    ({"bounds": {"kTp": ["a", 2.0]}}, r"key tune.bounds.kTp\[0\] = 'a': Expected `float`, got `str`"),
    ({"optimizer_args": {"memory": 0}}, "key 'memory' = 0 must be a positive integer"),
    ({"optimizer_args": {"max_step": 0.0}}, "key 'max_step' = 0.0 must be a positive finite number"),
])
def test_tuner_settings_are_checked(tmp_path, change, message):
    cfg = small_cfg(tmp_path, "lbfgs")
    cfg["tune"].update(change)
    with pytest.raises(config.ConfigError, match=message):
        tuning.task_and_settings(cfg)


@pytest.mark.slow
def test_the_canonical_task_reaches_its_target_in_few_counted_evaluations(tmp_path):
    result = tuning.tune(config.load(CANONICAL), tmp_path, progress=False)
    first_hit = next(h["evaluation"] for h in result.history if h["loss"] <= 0.03)
    assert first_hit <= 20 and result.counts["value_and_grad_reverse"] == result.evaluations <= 60
    assert result.final.loss < 0.0284 and result.stopped.startswith(("converged", "stalled"))  # docs/spec.md §5: best known ≈ 0.0283


# Known minima, every optimiser path (as optax tests its optimisers): the projected L-BFGS, and the
# ask/tell state serialised and restored after every evaluation (checkpoints mid-line-search).
def rosenbrock(x):
    return float((1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2), np.array(
        [-2 * (1 - x[0]) - 400 * x[0] * (x[1] - x[0] ** 2), 200 * (x[1] - x[0] ** 2)])


def quadratic(x, c=np.array([3.0, -2.0, 0.5]), a=np.array([1.0, 10.0, 100.0])):
    return float(np.sum(a * (x - c) ** 2)), 2 * a * (x - c)


def minimise(opt, f, x0, evaluations, roundtrip=False):
    state = opt.init(x0)
    for _ in range(evaluations):
        if roundtrip:
            state = optimize.from_json(json.loads(json.dumps(optimize.to_json(state))), opt.init(x0))
        state, _ = opt.tell(state, *f(opt.ask(state)))
        if opt.converged(state):
            break
    return opt.current(state)


@pytest.mark.parametrize("roundtrip", [False, True])
@pytest.mark.parametrize("f,x0,minimum,budget", [
    (rosenbrock, [-1.2, 1.0], [1.0, 1.0], 120),
    (quadratic, [0.0, 0.0, 0.0], [3.0, -2.0, 0.5], 40),
])
def test_lbfgs_finds_known_minima(f, x0, minimum, budget, roundtrip):
    n = len(x0)
    x, value, _ = minimise(optimize.Lbfgs(np.full(n, -10.0), np.full(n, 10.0)), f, np.array(x0), budget, roundtrip)
    np.testing.assert_allclose(x, minimum, atol=1e-5)
    assert value < 1e-9


def test_lbfgs_stops_at_the_bound_the_minimum_lies_beyond():
    lo, hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    x, _, g = minimise(optimize.Lbfgs(lo, hi), quadratic, np.zeros(3), 60)
    np.testing.assert_allclose(x, [1.0, -1.0, 0.5], atol=1e-7)  # the box projection of the minimum
    assert g[0] < 0 and g[1] > 0 and abs(g[2]) < 1e-5  # KKT: the gradient pushes out at the active bounds
    assert optimize.projected_gradient_norm(x, g, lo, hi) < 1e-5


@pytest.mark.parametrize("name", ["adam", "sgd"])
def test_first_order_optimisers_find_the_quadratic_minimum(name):
    import optax
    opt = optimize.FirstOrder(getattr(optax, name)(0.02), np.full(3, -10.0), np.full(3, 10.0))
    f = lambda x: quadratic(x, a=np.array([1.0, 2.0, 4.0]))
    x, _, _ = minimise(opt, f, np.zeros(3), 3000)
    np.testing.assert_allclose(x, [3.0, -2.0, 0.5], atol=1e-3)


@pytest.mark.parametrize("change,message", [
    (("scenario", "nope"), "key scenario = 'nope': Invalid enum value 'nope'"),
    (("duration", "long"), "key duration = 'long': Expected `float | null`, got `str`"),
    (("colour", 3), "config: Object contains unknown field `colour`"),
])
def test_malformed_config_names_the_key(tmp_path, change, message):
    cfg = small_cfg(tmp_path)
    cfg[change[0]] = change[1]
    with pytest.raises(config.ConfigError, match=message):
        tuning.task_and_settings(cfg)


def test_malformed_nested_keys(tmp_path):
    cfg = small_cfg(tmp_path)
    cfg["tune"]["gains"] = ["kp"]
    with pytest.raises(config.ConfigError, match=r"\[tune\]: gain 'kp' in key 'gains' is not one of kTp"):
        tuning.task_and_settings(cfg)
    cfg = small_cfg(tmp_path)
    cfg["loss"]["terms"][0]["kind"] = "ise2"
    with pytest.raises(config.ConfigError, match=r"key loss.terms\[0\].kind = 'ise2': Invalid value 'ise2'; allowed: ise, iae"):
        tuning.task_and_settings(cfg)
    cfg = small_cfg(tmp_path)
    cfg["batch"]["k_e"] = [1.0, "x"]
    with pytest.raises(config.ConfigError, match=r"\[batch\] k_e: \[1.0, 'x'\] must be a non-empty list of numbers"):
        tuning.task_and_settings(cfg)
    with pytest.raises(config.ConfigError, match="does not exist"):
        config.load(tmp_path / "missing.toml")


@pytest.mark.slow
@pytest.mark.parametrize("path", sorted((ROOT / "tuning").glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_config_parses(path):
    task, settings = tuning.task_and_settings(config.load(path))
    assert task.n_plants >= 1 and settings.steps >= 1


@pytest.mark.slow
def test_tuned_gains_beyond_the_step_size_rule_are_reported_with_the_result():
    task, _ = tuning.task_and_settings(config.load(CANONICAL))
    values = np.array([3e6 if g == "kNp" else v for g, v in zip(task.gains, task.initial)])
    warnings = tuning._final_checks(task, values)  # what tune() records under "warnings"
    assert len(warnings) == 1 and "[batch] k_e=500: dt=0.001 s is too large" in warnings[0]
    assert tuning.tune(config.load(CANONICAL), steps=1, progress=False).warnings == []


def test_a_backtrack_uses_the_rejected_trials_slope():
    """The rejected trial's gradient is paid for, so the backtrack interpolates a cubic (value and
    slope at both ends): on f = 2x³ − x, which is cubic along any step, the trial after the first
    rejected one (x = 1) is the minimiser 1/√6 itself; value-only interpolation would ask for 0.25."""
    f = lambda x: (float(2 * x[0] ** 3 - x[0]), np.array([6 * x[0] ** 2 - 1]))
    opt = optimize.Lbfgs(np.array([-5.0]), np.array([5.0]))
    state, _ = opt.tell(opt.init(np.zeros(1)), *f(np.zeros(1)))
    np.testing.assert_allclose(opt.ask(state), [1.0])  # the first step: the largest move is 1
    state, accepted = opt.tell(state, *f(opt.ask(state)))
    assert not accepted
    np.testing.assert_allclose(opt.ask(state), [1 / np.sqrt(6)], rtol=1e-13)


def test_lbfgs_steps_are_capped_and_never_ask_a_rejected_point_again():
    """A quasi-Newton model built across active bounds can ask for steps of 1e10; projected onto the
    box they land on one corner whatever the backtracking does (the Panda wipe spent 29 evaluations
    on one point so). Every step moves a variable by at most max_step, and no point is asked twice."""
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    opt = optimize.Lbfgs(lo, hi)
    state, _ = opt.tell(opt.init(np.zeros(3)), *quadratic(np.zeros(3)))
    state = msgspec.structs.replace(state, s=(np.full(3, 1e-3),), y=(np.full(3, 1e-13),))  # curvature 1e-10: a step of ~1e10
    state = opt._next_search(state)
    assert np.max(np.abs(opt.ask(state) - state.x)) <= opt.max_step + 1e-12
    cliff = lambda x: (quadratic(x)[0] + 1e9 * float(np.sum(np.maximum(np.abs(x) - 0.01, 0.0) ** 2)),
                       quadratic(x)[1] + 2e9 * np.sign(x) * np.maximum(np.abs(x) - 0.01, 0.0))
    asked = []
    for _ in range(25):
        asked.append(opt.ask(state).copy())
        state, _ = opt.tell(state, *cliff(asked[-1]))
        if opt.converged(state):
            break
    assert len({tuple(a) for a in asked}) == len(asked), "a point was evaluated twice"
    # a step out through the bound near which the search stands: the first shortened steps still
    # project onto the bound, the point just rejected
    near = lambda x: (float(1e4 * np.sum((x - 4.92) ** 2)), 2e4 * (x - 4.92))
    state, _ = opt.tell(opt.init(np.full(3, 4.85)), *near(np.full(3, 4.85)))
    asked = []
    while len(asked) < 10 and not (asked and np.allclose(opt.current(state)[0], 4.92, atol=1e-9, rtol=0)):
        asked.append(opt.ask(state).copy())
        state, _ = opt.tell(state, *near(asked[-1]))
    assert len({tuple(a) for a in asked}) == len(asked), "a point was evaluated twice"
    np.testing.assert_allclose(opt.current(state)[0], 4.92, atol=1e-6)


def test_the_tuner_stops_when_it_stalls_on_the_recorded_stall():
    """The Panda press run of issue #35: J reached 41.123 at the 3rd evaluation and the next 27 stayed
    between 41.123 and 41.129, mostly line-search trials. With rtol 1e-4 over a window of 5
    evaluations the tuner stops at the 8th, saying why; a run still improving does not stop."""
    settings = schema.TunerSettings(target=None, gtol=0.0, window=5, rtol=1e-4, patience=0)

    class NoOptimiser:
        lo = hi = None
        converged = staticmethod(lambda state: False)
        current = staticmethod(lambda state: (None, None, None))
    rng = np.random.default_rng(35)
    losses = [70.20, 52.4, 41.123, *rng.uniform(41.123, 41.129, 27)]
    accepted = [True, True, True] + [bool(k % 4 == 0) for k in range(27)]
    history, stopped = [], None
    for k, (loss, ok) in enumerate(zip(losses, accepted)):
        history.append({"evaluation": k + 1, "loss": float(loss), "gains": [], "accepted": ok})
        stopped = tuning._should_stop(history, None, NoOptimiser, settings)
        if stopped:
            break
    assert len(history) == 8 and stopped.startswith("stalled") and "line-search trials included" in stopped
    improving = [{"evaluation": k + 1, "loss": 100.0 * 0.9 ** k, "gains": [], "accepted": True} for k in range(30)]
    assert all(tuning._should_stop(improving[:k], None, NoOptimiser, settings) is None for k in range(1, 31))
