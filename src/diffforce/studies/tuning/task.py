"""A tuning task: the tuned parameters, a batch of plants and the loss that scores them.

The loss is a pure function of the decision variables (log-gains; B-spline coefficients of the
references as they are), differentiable by forward or reverse mode; loop.py drives it.
"""
import dataclasses
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from diffforce.analysis import losses
from diffforce.analysis import terms as terms_lib
from diffforce.errors import ConfigError
from diffforce.simulation.parameters import get_param, knot_names, parameter_names, vary, with_params
from diffforce.simulation.rollout import rollout
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.system import over_lanes
from diffforce.simulation.validation import check_plants
from diffforce.studies import identified as identified_plants
from diffforce.studies.config import reader, schema

MAX_PLANTS = 4096  # plants a tuning [batch] may hold


_trajectories = jax.jit(jax.vmap(rollout))


@dataclass(frozen=True)
class Task:
    """A tuning task: a batch of plants, a loss, and the gains to tune."""

    name: str
    base: Scenario
    batch: dict[str, np.ndarray]  # parameter -> (n_plants,) values, zipped
    terms: tuple[terms_lib.Term, ...]  # the loss's terms (analysis/terms.py)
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
        """Rollouts of each plant per loss evaluation (terms.plant_loss)."""
        return terms_lib.passes(self.terms)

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
        """Trajectories of every plant for tuned values (n_gains,): arrays (n_plants, steps + 1).
        One compiled program for every call (the report's and the figures' alike)."""
        return _trajectories(self.plants(jnp.asarray(values)))

    def transients(self, values) -> dict:
        """The tuned response's transients on every plant (docs/tuning.md): the impact peak over the
        largest force set-point (max f_n / max |f_d|; None without a set-point), and the chatter
        (1/T) Σ_k ‖τ_cmd,k - τ_cmd,k-1‖² of the commanded torque [N² m²/s] (losses.chatter)."""
        traj = {k: np.asarray(v) for k, v in self.trajectories(values).items()}
        n = sum(1 for k in traj if k.startswith("tau") and k[3:].isdigit())
        key = "tau_cmd" if "tau_cmd1" in traj else "tau"
        tau = np.stack([traj[f"{key}{i + 1}"] for i in range(n)], axis=-1)  # (plants, samples, n)
        set_point = np.max(np.abs(traj["f_d"]), axis=1)
        ratio = np.where(set_point > 0, np.max(traj["f_n"], axis=1) / np.where(set_point > 0, set_point, 1.0), np.nan)
        chatter = np.sum(np.diff(tau, axis=1) ** 2, axis=(1, 2)) / self.base.duration
        none = lambda x: [None if not np.isfinite(v) else float(v) for v in x]
        return {"impact_ratio": none(ratio), "chatter": none(chatter), "set_point": none(set_point),
                "units": {"impact_ratio": "", "chatter": "N² m²/s", "set_point": "N"}}

    def plant_loss(self, scn: Scenario):
        """Loss of one scenario (terms.plant_loss)."""
        return terms_lib.plant_loss(self.terms, scn)

    def loss(self, theta):
        plants = self.plants(self.decode(theta))
        per_plant = over_lanes(plants, self.plant_loss, plants)
        return losses.aggregate(per_plant, self.aggregate, self.alpha)

    @property
    def data(self) -> tuple:
        """The task's values, apart from its structure: the base scenario and the batch's plants.
        A compiled loss takes them as arguments (`loss_of`), so another gain, k_e or plant is the
        same program: a warm run compiles nothing."""
        return self.base, {k: jnp.asarray(v) for k, v in self.batch.items()}

    @property
    def structure(self) -> "Task":
        """The task without its values (`data`): what its compiled loss depends on besides them."""
        return dataclasses.replace(self, base=None, batch=tuple(self.batch), initial=None)

    def loss_of(self, theta, data):
        """`loss` with the task's values given as arguments (`data`)."""
        base, batch = data
        return dataclasses.replace(self, base=base, batch=batch).loss(theta)


def task_from_config(cfg: dict) -> tuple[Task, schema.TuneConfig]:
    """(Task, the decoded config) from a parsed TOML config; ConfigError names a bad key, its value and the rule."""
    c, base = reader.decode_study(cfg, schema.TuneConfig)
    identified = schema.identified_batch(cfg.get("batch", {}))
    if identified is not None:
        # the identified mean is the plant and the model, the batch its ± sigma plants ([set] still wins)
        result = identified_plants.read(identified.from_)
        base = with_params(identified_plants.apply(base, result), **c.set)
        batch = identified_plants.batch(base, result, identified)
    else:
        reader.check_keys(c.batch, parameter_names(base), "[batch]")
        batch = {k: reader.values_of(v, f"[batch] {k}") for k, v in c.batch.items()}
    if len({len(v) for v in batch.values()}) > 1:
        raise ConfigError("[batch]: all lists must have the same length (plants are zipped, not crossed)")
    plants = len(next(iter(batch.values()))) if batch else 1
    if plants > MAX_PLANTS:
        raise ConfigError(f"[batch]: {plants:,} plants; at most {MAX_PLANTS:,} (every evaluation rolls out each one, "
                          "and a reverse-mode gradient keeps each one's carry per step)")

    tune = c.tune
    gains = _expand(tune.gains, base)
    reader.check_keys(tune.initial, gains, "[tune.initial]")
    initial = np.array([tune.initial.get(g, float(get_param(base, g))) for g in gains])
    knots = set(knot_names(base))
    if any(v <= 0 for g, v in zip(gains, initial) if g not in knots):
        raise ConfigError(f"[tune.initial]: gains must be > 0 (they are tuned as log-gains), got {initial.tolist()}")
    task = Task(c.task, base, batch, tuple(c.loss.terms), c.loss.aggregate, c.loss.alpha,
                tuple(gains), initial, c.model)
    check_plants(task.tuned(initial), task.batch, task.model, "[batch]")
    return task, c


def _expand(names: list, base: Scenario) -> list[str]:
    """The tuned parameters: gain names and knot names, where "f_d_knot_*" stands for all of them."""
    allowed = [*(f.name for f in base.gains.fields()), *knot_names(base)]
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
