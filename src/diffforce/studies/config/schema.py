"""The config schema of `tune` and `sweep`, declared once as typed msgspec structs.

msgspec checks types, ranges, enums, unknown keys, nested tables and lists while it converts the
parsed TOML, and names the key path of what it rejects (`decode` adds the value found there). What
depends on the scenario (parameter names in [set], [batch], [axes]; gain names) is checked after
decoding, by the code that knows the scenario (reader.py, tuning/task.py, tuning/loop.py, sweeps/definition.py).
The loss terms are declared with what they compute, in analysis/terms.py.
"""
from typing import Annotated, Literal, Union

import msgspec
from msgspec import Meta, Struct

from diffforce import decoding
from diffforce.analysis.terms import TERMS, AnyTerm, NonNegative, Positive
from diffforce.simulation.library import SCENARIOS
from diffforce.simulation.parameters import MODEL_RULES
from diffforce.simulation.scenario import CONTROL_TIMINGS, INTEGRATORS

PositiveInt = Annotated[int, Meta(ge=1)]
NonNegativeInt = Annotated[int, Meta(ge=0)]
# A built-in scenario's name or a scenario file's path (FILE.toml, relative to the config: reader.load)
ScenarioName = str
# Names that become file names inside --out: no folder separators, no "..", no hidden files.
FileStem = Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$", max_length=100)]
ImageFile = Annotated[str, Meta(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*\.(png|pdf|svg)$", max_length=100)]
# A list of values, or one of {linear = [lo, hi, n]}, {log = [lo, hi, n]} (grids and batches) and
# {uniform = [lo, hi]}, {loguniform = [lo, hi]} (random samples): the table's key is checked by
# the code that builds the values (reader.values_of, sweeps/definition._axis), which knows which are allowed.
Values = Union[Annotated[list[float], Meta(min_length=1)], dict[str, list[Union[int, float]]]]


class Table(Struct, forbid_unknown_fields=True, kw_only=True):
    """A TOML table: unknown keys are errors."""


class Knots(Table, kw_only=True):
    n: PositiveInt
    step: Positive  # [s]


class KnotsTable(Table, kw_only=True):
    position: Knots | None = None
    force: Knots | None = None


class Base(Table, kw_only=True):
    """What every config sets up: the scenario, its horizon and timing, fixed parameter values."""

    scenario: ScenarioName
    duration: Positive | None = None  # [s]; the scenario's own by default
    dt: Positive | None = None  # [s]
    # the rollout's static options; None: the scenario's own (a scenario file's [controller] and
    # [horizon]; a built-in scenario's defaults: continuous, no delay, 1 substep, rk4, one-sided)
    control: Literal[CONTROL_TIMINGS] | None = None  # type: ignore[valid-type]
    delay: NonNegativeInt | None = None
    substeps: PositiveInt | None = None
    integrator: Literal[INTEGRATORS] | None = None  # type: ignore[valid-type]
    spring: Literal["one_sided", "two_sided"] | None = None
    knots: KnotsTable = msgspec.field(default_factory=KnotsTable)
    set: dict[str, float] = {}
    # what the controller's model does while [batch] or [axes] vary the plant (parameters.vary)
    model: Literal[MODEL_RULES] = "fixed"  # type: ignore[valid-type]

    def __post_init__(self):
        if self.scenario not in SCENARIOS and not self.scenario.endswith(".toml"):
            raise ValueError(f"key scenario = {self.scenario!r}: Invalid enum value {self.scenario!r}; allowed: "
                             f"{', '.join(SCENARIOS)}, or a path to a .toml scenario file")


# ---------------------------------------------------------------------------------------------
# Tuning

TermSpec = AnyTerm  # the loss terms, declared with what they compute (analysis/terms.py)


class Loss(Table, kw_only=True):
    terms: Annotated[list[TermSpec], Meta(min_length=1)]
    aggregate: Literal["mean", "max", "cvar"] = "mean"
    alpha: Annotated[float, Meta(gt=0, le=1)] = 0.5


OPTIMIZERS = ("lbfgs", "adam", "adamw", "sgd", "rmsprop", "adabelief")  # lbfgs: optimize.Lbfgs; the rest optax's
DEFAULT_LEARNING_RATE = 0.05


class TunerSettings(Table, frozen=True, kw_only=True):
    """The tuner's settings: the [tune] keys besides what to tune (`Tune` adds gains and initial).

    As decoded, None stands for a default that depends on the optimiser; `resolved()` fills those
    in, and is what the tuning loop runs with."""

    optimizer: Literal[OPTIMIZERS] = "lbfgs"  # type: ignore[valid-type]
    learning_rate: Positive | None = None  # first-order optimisers only; DEFAULT_LEARNING_RATE by default
    schedule: Literal["constant", "cosine", "exponential"] | None = None  # first-order only; constant by default
    steps: PositiveInt = 300  # evaluations of value and gradient
    bounds: dict[str, tuple[float, float]] = {}  # [lo, hi] per tuned parameter (else loop.DEFAULT_BOUNDS)
    target: float | None = None  # stop once the best loss is at most this
    patience: NonNegativeInt = 0  # stop after this many evaluations without a new best (0: never)
    checkpoint_every: PositiveInt = 10  # evaluations between checkpoints
    optimizer_args: dict[str, Union[bool, int, float]] = {}  # the optimiser's own keyword arguments
    gradient: Literal["auto", "forward", "reverse"] = "auto"  # the mode of the loss's gradient
    gtol: NonNegative = 1e-8  # stop at a projected gradient's largest component at most this
    # relative decrease of the loss over `window` accepted steps below which a run has converged:
    # 1e-4 for lbfgs, 0 (off) for first-order optimisers by default
    rtol: NonNegative | None = None
    window: PositiveInt = 5
    # lbfgs only: where L-BFGS stops making progress, CMA-ES on loss values from its best point
    # (optimize.Hybrid), for at most search_evaluations loss calls in all ("none": stop there)
    search: Literal["cma", "none"] = "cma"
    search_evaluations: NonNegativeInt = 250
    search_sigma: Positive = 0.3  # CMA-ES's first step in the decision variables (log-gains), from a point already refined
    search_seed: int = 0
    check_gradient: bool = True  # the gradient against central differences at the tuned point (gradcheck.py)

    @property
    def first_order(self) -> bool:
        return self.optimizer != "lbfgs"

    def resolved(self) -> "TunerSettings":
        """These settings alone (no gains, no initial values), with every default filled in (lbfgs,
        which ignores learning_rate and schedule, gets them too: a run's digest is made of them all)."""
        own = {f: getattr(self, f) for f in TunerSettings.__struct_fields__}
        return TunerSettings(**own | {
            "learning_rate": DEFAULT_LEARNING_RATE if self.learning_rate is None else self.learning_rate,
            "schedule": self.schedule or "constant",
            "rtol": (0.0 if self.first_order else 1e-4) if self.rtol is None else self.rtol})


class Tune(TunerSettings, frozen=True, kw_only=True):
    """The [tune] table: the parameters to tune, where they start, and the tuner's settings."""

    gains: Annotated[list[str], Meta(min_length=1)]
    initial: dict[str, float] = {}


# [batch]: values per parameter name (Values), or the plants of an identification (FromIdentification).
# msgspec takes one table type per union, so the table is read loosely here and the identification's
# keys decoded by identified_batch; values_of checks the named lists.
BatchValue = Union[list[Union[float, str]], dict[str, list[Union[int, float]]], str, float]


class FromIdentification(Table, kw_only=True):
    """[batch] from = "DIR/result.json": plants at the identified mean ± sigma standard errors."""

    from_: str = msgspec.field(name="from")  # an identification's result.json, relative to the config
    sigma: Positive = 1.0  # standard errors either side (samples: the covariance times sigma²)
    parameters: Annotated[list[str], Meta(min_length=1)] | None = None  # scenario names; default every identified one
    design: Literal["axes", "corners"] = "axes"
    samples: PositiveInt | None = None  # draws from the covariance instead of a design
    seed: int = 0


class _Batch(Table, kw_only=True):
    batch: FromIdentification


def identified_batch(batch: dict) -> FromIdentification | None:
    """The [batch] table (as parsed) as FromIdentification when it has `from`, else None."""
    return decode({"batch": batch}, _Batch).batch if "from" in batch else None


class TuneConfig(Base, kw_only=True):
    task: FileStem = "task"
    batch: dict[str, BatchValue] = {}
    loss: Loss
    tune: Tune


# ---------------------------------------------------------------------------------------------
# Sweeps

class Sample(Table, kw_only=True):
    n: PositiveInt
    seed: int = 0


class Metrics(Table, kw_only=True):
    names: list[str] | None = None  # checked against sweep.METRICS
    target: Literal["final", "reference"] = "final"
    threshold: Positive = 0.02
    tolerance: Positive = 0.01
    stability: bool = False  # add the exact spectral abscissa (continuous) or radius (sampled) per row


class Figure(Table, kw_only=True):
    x: str
    y: str
    metric: str
    facet: str | None = None
    at: dict[str, float] = {}
    log_color: bool | None = None
    title: str | None = None
    file: ImageFile | None = None  # a file name inside --figures (default sweep_<i>_<metric>.png)


class SweepConfig(Base, kw_only=True):
    sweep: FileStem = "sweep"
    axes: Annotated[dict[str, Values], Meta(min_length=1)]
    sample: Sample | None = None
    metrics: Metrics = msgspec.field(default_factory=Metrics)
    chunk: PositiveInt = 4096
    lanes: PositiveInt = 64
    dtype: Literal["float64", "float32"] = "float64"
    figure: list[Figure] = []


def decode(cfg: dict, kind: type):
    """The config as `kind`; ConfigError naming the key path, the value found there and the rule
    (decoding.decode), a loss term's unknown kind with the kinds allowed."""
    allowed = f"allowed: {', '.join(t.__struct_config__.tag for t in TERMS)}"
    return decoding.decode(cfg, kind, hints={".kind": allowed})
