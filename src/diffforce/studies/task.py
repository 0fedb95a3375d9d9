"""A tuning task: the tuned parameters, a batch of plants and the loss that scores them.

The loss is a pure function of the decision variables (log-gains; B-spline coefficients of the
references as they are), differentiable by forward or reverse mode; tuning.py drives it.
"""
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from diffforce.analysis import losses, metrics, stability
from diffforce.simulation.parameters import get_param, knot_names, parameter_names, vary, with_params
from diffforce.simulation.rollout import combine, rollout
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.validation import check_plants
from diffforce.studies import config as cfglib, schema
from diffforce.studies.config import ConfigError

INTEGRAL_KINDS = ("ise", "iae", "itae", "effort", "torque_limit")  # time averages, summed in one reducer
METRIC_KINDS = ("settling", "overshoot")  # measured against y_final: the last sample unless a target is given


@dataclass(frozen=True)
class Task:
    """A tuning task: a batch of plants, a loss, and the gains to tune."""

    name: str
    base: Scenario
    batch: dict[str, np.ndarray]  # parameter -> (n_plants,) values, zipped
    terms: tuple[dict, ...]
    aggregate: str
    alpha: float
    gains: tuple[str, ...]  # the tuned parameters: gains, and B-spline coefficients of references
    initial: np.ndarray  # (n_gains,) initial values
    model: str = "fixed"  # what the controller's model does while the batch varies the plant

    @property
    def log_scaled(self) -> np.ndarray:
        """Which parameters are tuned as logarithms (gains: positive) rather than as themselves
        (B-spline coefficients, which take either sign)."""
        knots = set(knot_names(self.base))
        return np.array([g not in knots for g in self.gains])

    def decode(self, theta):
        """Parameter values from the decision variables (log-gains, coefficients as they are)."""
        return jnp.where(self.log_scaled, jnp.exp(theta), theta)

    def encode(self, values) -> np.ndarray:
        return np.where(self.log_scaled, np.log(np.where(self.log_scaled, values, 1.0)), values)

    @property
    def passes(self) -> int:
        """Rollouts of each plant per loss evaluation (see plant_loss)."""
        rolled = any(t["kind"] != "pole_limit" for t in self.terms)
        return int(rolled) + any(t["kind"] in METRIC_KINDS and t.get("target") is None for t in self.terms)

    @property
    def n_plants(self) -> int:
        return len(next(iter(self.batch.values()))) if self.batch else 1

    def plants(self, values) -> Scenario:
        """The batch of scenarios (leading axis n_plants) for tuned values (n_gains,).

        The batch varies the plant by the rule of every study (`vary`, the config's `model` key).
        """
        tuned = self.tuned(values)
        make = lambda plant: vary(tuned, plant, self.model)
        batch = {k: jnp.asarray(v) for k, v in self.batch.items()}
        return jax.vmap(make)(batch) if batch else jax.tree.map(lambda x: x[None], make({}))

    def tuned(self, values) -> Scenario:
        """The base scenario with the tuned parameters set to values (n_gains,)."""
        return with_params(self.base, **dict(zip(self.gains, values)))

    def trajectories(self, values) -> dict:
        """Trajectories of every plant for tuned values (n_gains,): arrays (n_plants, steps + 1)."""
        return jax.jit(jax.vmap(rollout))(self.plants(jnp.asarray(values)))

    def plant_loss(self, scn: Scenario):
        """Loss of one scenario, in at most two rollouts: a first one for the final values that
        metric terms without a target need (their band is around the last sample), then one that
        reduces every term side by side."""
        finals = metrics.final_values(scn, [t["channel"] for t in self.terms
                                            if t["kind"] in METRIC_KINDS and t.get("target") is None])
        integral = [_integrand(t, scn) for t in self.terms if t["kind"] in INTEGRAL_KINDS]
        reducers = {"integral": losses.time_average(integral, scn.dt * scn.steps)} if integral else {}
        for i, t in enumerate(self.terms):
            target = t.get("target", finals.get(t.get("channel")))
            threshold = t.get("threshold", 0.02)
            if t["kind"] == "peak":
                reducers[f"term{i}"] = losses.smooth_peak(t["channel"], t.get("sharpness", 10.0))
            elif t["kind"] == "settling":
                reducers[f"term{i}"] = metrics.smooth_settling(t["channel"], target, threshold, t.get("sharpness", 20.0))
            elif t["kind"] == "overshoot":
                reducers[f"term{i}"] = metrics.step_metrics(t["channel"], metrics.bands(target, threshold, like=scn.q0))
        reduced = rollout(scn, combine(**reducers)) if reducers else {}
        total = reduced.get("integral", 0.0)
        for i, t in enumerate(self.terms):
            weight = t.get("weight", 1.0)
            if t["kind"] in ("peak", "settling"):
                total = total + weight * reduced[f"term{i}"]
            elif t["kind"] == "overshoot":  # smooth hinge on the overshoot above its limit [%]
                total = total + weight * jax.nn.softplus(reduced[f"term{i}"]["overshoot"] - t["limit"]) ** 2
            elif t["kind"] == "pole_limit":  # stable by construction: the linearisation, not a rollout
                m = stability.margin(scn)
                value = m.get("spectral_abscissa", m.get("spectral_radius"))
                soft = t.get("softness", 0.05)
                total = total + weight * (soft * jax.nn.softplus((value - t["limit"]) / soft)) ** 2
        return total

    def loss(self, theta):
        per_plant = jax.vmap(self.plant_loss)(self.plants(self.decode(theta)))
        return losses.aggregate(per_plant, self.aggregate, self.alpha)


def _integrand(t: dict, scn: Scenario):
    if t["kind"] in losses.ERRORS:
        term, weight = losses.tracking(t["channel"], t.get("scale", 1.0), t["kind"]), t.get("weight", 1.0)
        return term if weight == 1.0 else (lambda s: weight * term(s))
    if t["kind"] == "effort":
        return losses.effort(t["weight"], scn.plant.arm)
    return losses.torque_limit(t["limit"], t.get("weight", 1.0), t.get("softness", 0.1))



def task_from_config(cfg: dict) -> tuple[Task, schema.TuneConfig]:
    """(Task, the decoded config) from a parsed TOML config; ConfigError names a bad key, its value and the rule."""
    c, base = cfglib.decode_study(cfg, schema.TuneConfig)
    cfglib.check_keys(c.batch, parameter_names(base), "[batch]")
    batch = {k: cfglib.values_of(v, f"[batch] {k}") for k, v in c.batch.items()}
    if len({len(v) for v in batch.values()}) > 1:
        raise ConfigError("[batch]: all lists must have the same length (plants are zipped, not crossed)")

    tune = c.tune
    gains = _expand(tune.gains, base)
    cfglib.check_keys(tune.initial, gains, "[tune.initial]")
    initial = np.array([tune.initial.get(g, float(get_param(base, g))) for g in gains])
    knots = set(knot_names(base))
    if any(v <= 0 for g, v in zip(gains, initial) if g not in knots):
        raise ConfigError(f"[tune.initial]: gains must be > 0 (they are tuned as log-gains), got {initial.tolist()}")
    task = Task(c.task, base, batch, tuple(schema.as_dict(t) for t in c.loss.terms), c.loss.aggregate, c.loss.alpha,
                tuple(gains), initial, c.model)
    check_plants(task.tuned(initial), task.batch, task.model, "[batch]")
    return task, c


def _expand(names: list, base: Scenario) -> list[str]:
    """The tuned parameters: gain names and knot names, where "f_d_knot_*" stands for all of them."""
    allowed = [*type(base.gains)._fields, *knot_names(base)]
    out = []
    for g in names:
        if not isinstance(g, str):
            raise ConfigError(f"[tune]: {g!r} in key 'gains' must be a name (string)")
        matches = [a for a in allowed if a.startswith(g[:-1])] if g.endswith("*") else [g] if g in allowed else []
        if not matches:
            raise ConfigError(f"[tune]: gain {g!r} in key 'gains' is not one of {', '.join(allowed)}")
        out += matches
    if not out:
        raise ConfigError("[tune]: key 'gains' must name at least one parameter to tune")
    if len(set(out)) != len(out):
        dup = next(g for g in out if out.count(g) > 1)
        raise ConfigError(f"[tune]: {dup!r} appears more than once in key 'gains'")
    return out
