"""Where the gradient fails: the gradient check, CMA-ES phases that replay from a checkpoint, the
default tuner's hand-over, and the force integral's contact gate that keeps the robot loss free of jumps."""
import json

import jax.numpy as jnp
import numpy as np
import pytest
from tuning_configs import small_cfg

from diffforce.control import operational
from diffforce.control.signals import signal
from diffforce.studies.tuning import gradcheck, optimize
from diffforce.studies.tuning import loop as tuning


def _check(f, grad, x, **kw):
    x = np.asarray(x, float)
    return gradcheck.check(f, x, grad(x), gradcheck.directions_of(["a", "b"], random=2, seed=3), **kw)


def test_a_smooth_loss_agrees_along_every_direction():
    f = lambda x: float(np.sin(3 * x[0]) * np.exp(x[1]) + x[1] ** 2)
    grad = lambda x: np.array([3 * np.cos(3 * x[0]) * np.exp(x[1]), np.sin(3 * x[0]) * np.exp(x[1]) + 2 * x[1]])
    result = _check(f, grad, [0.3, -0.2])
    assert not result.rough and all(d.agrees_at == 1e-2 or d.agrees_at == 1e-3 for d in result.directions)
    assert result.loss_calls == 1 + 4 * 2 * len(gradcheck.STEPS)
    assert "agrees" in result.summary()


def test_a_jump_below_the_steps_is_named_with_its_direction():
    # a step of 1e-3 in J at a = 0.3 + 2e-6: the differences grow as the step shrinks, as on the robot press
    f = lambda x: float(x[0] ** 2 + x[1] + 1e-3 * (x[0] > 0.3 + 2e-6))
    grad = lambda x: np.array([2 * x[0], 1.0])
    result = _check(f, grad, [0.3, 0.0])
    rough = {d.direction for d in result.rough}
    assert "a" in rough and "b" not in rough
    a = next(d for d in result.directions if d.direction == "a")
    assert max(a.differences) > 50 * abs(a.gradient) and "not smooth" in a.verdict()


def test_a_wrong_gradient_is_told_from_a_rough_loss():
    f = lambda x: float(x[0] ** 2 + 3 * x[1])
    result = _check(f, lambda x: np.array([2 * x[0], 2.0]), [0.5, 0.0])  # b's slope is 3, not 2
    b = next(d for d in result.directions if d.direction == "b")
    assert not b.smooth and b.resolved and "but the gradient says" in b.verdict()


def _sphere(x):
    return float(np.sum((x - np.array([1.0, -2.0, 0.5])) ** 2))


def test_cma_phase_replays_from_its_json_mid_generation():
    lo, hi = np.full(3, -5.0), np.full(3, 5.0)
    whole, cma = [], optimize.Cma(lo, hi, 0.5)
    state = cma.start(np.zeros(3), 60, seed=7)
    while not cma.done(state):
        x = cma.ask(state)
        whole.append(x)
        state = cma.tell(state, _sphere(x))
    # again, a checkpoint taken at the 13th point (mid-generation) read back into a fresh Cma
    cma2, got = optimize.Cma(lo, hi, 0.5), []
    state = cma2.start(np.zeros(3), 60, seed=7)
    for _ in range(13):
        got.append(cma2.ask(state))
        state = cma2.tell(state, _sphere(got[-1]))
    saved = json.loads(json.dumps(optimize.to_json(state)))
    np.random.seed(0), np.random.rand(5)  # nobody else's draws change the search
    cma3 = optimize.Cma(lo, hi, 0.5)
    state = optimize.records.decode(saved, optimize.CmaState, optimize.decode_array)
    while not cma3.done(state):
        got.append(cma3.ask(state))
        state = cma3.tell(state, _sphere(got[-1]))
    assert len(got) == len(whole) <= 60 and all(np.array_equal(a, b) for a, b in zip(got, whole))
    x, f = cma3.best(state)
    assert f < 0.5 and np.all((lo <= x) & (x <= hi))


def test_a_non_finite_loss_ranks_last_in_its_generation():
    ranked = optimize._ranked(np.array([3.0, np.nan, 1.0, np.inf]))
    assert ranked[0] == 3.0 and ranked[2] == 1.0 and ranked[1] > 3.0 and ranked[3] > 3.0


@pytest.fixture
def failing_gradient(monkeypatch):
    """The slope check reports the gradient as failing, so the tuner hands over where L-BFGS stalls."""
    monkeypatch.setattr(tuning, "_slope_check", lambda *a: (False, "forced by the test"))


def _search_cfg(tmp_path, evaluations=24, steps=40):
    cfg = small_cfg(tmp_path, "lbfgs", steps=steps)
    cfg["tune"].update(search_evaluations=evaluations, rtol=1e-2, window=2)
    return cfg


@pytest.mark.slow
def test_where_lbfgs_stalls_cma_es_takes_over_within_its_budget(tmp_path, failing_gradient):
    cfg = _search_cfg(tmp_path)
    result = tuning.tune(cfg, tmp_path / "run", progress=False, stability=False)
    search = [h for h in result.history if h.get("kind") == "search"]
    assert search and len(search) <= 24 and result.counts["loss"] == len(search)
    vg = result.counts["value_and_grad_forward"] + result.counts["value_and_grad_reverse"]
    assert vg + len(search) == result.evaluations
    assert "CMA-ES" in result.stopped and "forced by the test" in result.stopped
    assert result.final.loss == min(h["loss"] for h in result.history)
    assert result.loss_equivalents == pytest.approx(len(search) + result.cost_ratio * vg)
    saved = json.loads((tmp_path / "run" / "result.json").read_text())
    assert saved["search"]["evaluations"] == 24 and saved["loss_equivalents"] == pytest.approx(result.loss_equivalents)


@pytest.mark.slow
def test_a_run_killed_inside_a_cma_es_phase_resumes_to_the_same_result(tmp_path, monkeypatch, failing_gradient):
    cfg = _search_cfg(tmp_path)
    whole = tuning.tune(cfg, tmp_path / "whole", progress=False, stability=False)
    first = next(h["evaluation"] for h in whole.history if h.get("kind") == "search")
    real_tell, calls = optimize.Hybrid.tell, []
    for kill_at in (first + 2, first + 11):  # mid-generation, and past a generation's end
        calls.clear()

        def dying_tell(self, state, value, grad):
            calls.append(1)
            if len(calls) == kill_at:
                raise KeyboardInterrupt
            return real_tell(self, state, value, grad)

        monkeypatch.setattr(optimize.Hybrid, "tell", dying_tell)
        with pytest.raises(KeyboardInterrupt):
            tuning.tune(cfg, tmp_path / f"killed{kill_at}", progress=False, stability=False)
        monkeypatch.setattr(optimize.Hybrid, "tell", real_tell)
        resumed = tuning.tune(cfg, tmp_path / f"killed{kill_at}", resume=True, progress=False, stability=False)
        assert [h["loss"] for h in resumed.history] == [h["loss"] for h in whole.history], kill_at
        assert resumed.final == whole.final and resumed.counts["loss"] == whole.counts["loss"], kill_at


@pytest.mark.slow
def test_steps_bound_the_whole_run_a_search_counted_at_the_systems_gradient_cost(tmp_path, failing_gradient):
    """--steps N: N value-and-gradient evaluations in all, a CMA-ES phase's loss calls counted at
    the planar system's GRADIENT_COST (5 losses per evaluation): 2 evaluations left leave 10 calls."""
    roomy = tuning.tune(_search_cfg(tmp_path), None, progress=False, stability=False)
    handed = next(h["evaluation"] for h in roomy.history if h.get("kind") == "search") - 1  # the evaluations before
    tight = tuning.tune(_search_cfg(tmp_path, steps=handed + 2), None, progress=False, stability=False)
    calls = sum(1 for h in tight.history if h.get("kind") == "search")
    assert 0 < calls <= 2 * 5 < sum(1 for h in roomy.history if h.get("kind") == "search")
    assert "10 loss calls left" in tight.stopped
    none = tuning.tune(_search_cfg(tmp_path, steps=handed), None, progress=False, stability=False)
    assert not any(h.get("kind") == "search" for h in none.history)  # no evaluation left: no search


@pytest.mark.slow
def test_a_smooth_stall_stops_as_before_and_says_the_gradient_agrees(tmp_path):
    cfg = _search_cfg(tmp_path)
    result = tuning.tune(cfg, None, progress=False, stability=False)
    assert not any(h.get("kind") == "search" for h in result.history)
    assert "agrees with central differences" in result.stopped or result.stopped in ("steps", "gradient")


def _update(f_n, state, gate, f_d=10.0, dt=1e-3):
    g = operational.ImpedanceGains(*(jnp.zeros(3) for _ in range(2)), *(jnp.zeros(()) for _ in range(6)),
                                   f_gate=jnp.asarray(gate))

    class Ref:  # the update reads the reference's force only
        force = staticmethod(signal(offset=f_d))
    contact = operational.TipContact(jnp.zeros(3), jnp.asarray(f_n), jnp.zeros(()), jnp.zeros(3))
    return float(operational._integral_update(g, None, Ref, 0.0, None, None, contact, jnp.asarray(state), dt))


@pytest.mark.parametrize("state", [0.0, 0.05, -0.02])
def test_the_integral_gate(state):
    f_d, dt = 10.0, 1e-3
    on = lambda f_n: state + (f_d - f_n) * dt  # integrating
    off = lambda f_n: min(on(f_n), max(state, 0.0))  # only back towards zero from below
    # f_gate = 0: the switch of before, exactly
    assert _update(0.0, state, 0.0) == off(0.0) and _update(1e-9, state, 0.0) == on(1e-9) and _update(3.0, state, 0.0) == on(3.0)
    # f_gate > 0: continuous in f_n, linear over [0, f_gate], the switch's values at its ends
    assert _update(0.0, state, 0.5) == off(0.0) and _update(0.5, state, 0.5) == on(0.5) and _update(2.0, state, 0.5) == on(2.0)
    assert _update(0.2, state, 0.5) == pytest.approx(off(0.2) + 0.4 * (on(0.2) - off(0.2)), abs=1e-15)
    assert abs(_update(1e-9, state, 0.5) - off(0.0)) < 1e-10  # no jump at the first sample in contact
