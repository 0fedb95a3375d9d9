"""The loss terms a tuning task composes (docs/spec.md §5), as typed structs that a config decodes
into directly (studies/config/schema.py), so each term's options and defaults are written once, here.

A term knows what it needs and how it scores:
- `final_channel`: the channel whose last sample its band is around (a first rollout finds it);
- `integrand(scn)`: a term of the time average (1/T) ∫ ... dt, reduced with the others in one sum;
- `reducer(scn, finals)`: a reducer of its own, run side by side with the others in one rollout;
- `score(reduced, scn)`: its share of the loss from what its reducer gave.
Adding a term is one new struct here.
"""
from typing import Annotated, ClassVar, Literal

from msgspec import Meta, Struct

from diffforce.analysis import losses, metrics, stability
from diffforce.simulation.rollout import combine, rollout

Positive = Annotated[float, Meta(gt=0)]
NonNegative = Annotated[float, Meta(ge=0)]
Channel = Literal["position", "force"]
Tracked = Literal["position", "force", "lateral"]  # losses.TRACKED


class Term(Struct, forbid_unknown_fields=True, tag_field="kind", kw_only=True):
    """A weighted loss term; its `kind` is the config's tag."""

    weight: Positive = 1.0
    rolls_out: ClassVar[bool] = True  # whether it needs a rollout at all

    @property
    def kind(self) -> str:
        return type(self).__struct_config__.tag

    @property
    def final_channel(self) -> str | None:
        return None

    def integrand(self, scn):
        return None

    def reducer(self, scn, finals: dict):
        return None

    def score(self, reduced, scn):
        return None


class Tracking(Term, kw_only=True):
    """A tracking error of a channel, (reference - response)/scale, integrated over time."""

    channel: Tracked
    scale: Positive = 1.0

    def integrand(self, scn):
        term = losses.tracking(self.channel, self.scale, self.kind)
        return term if self.weight == 1.0 else (lambda s: self.weight * term(s))


class Ise(Tracking, tag="ise", kw_only=True):
    """∫ e² dt / T."""


class Iae(Tracking, tag="iae", kw_only=True):
    """∫ |e| dt / T."""


class Itae(Tracking, tag="itae", kw_only=True):
    """∫ t |e| dt / T."""


class Effort(Term, tag="effort", kw_only=True):
    """weight·‖τ - G(q)‖², the effort beyond gravity compensation, integrated over time."""

    weight: Positive  # required: the effort's scale against the tracking terms

    def integrand(self, scn):
        return losses.effort(self.weight, scn.plant.arm)


class TorqueLimit(Term, tag="torque_limit", kw_only=True):
    """The squared excess of |τ_i| over `limit` [N], smoothed over `softness` [N], integrated over time."""

    limit: Positive
    softness: Positive = 0.1

    def integrand(self, scn):
        return losses.torque_limit(self.limit, self.weight, self.softness)


class Saturation(Term, tag="saturation", kw_only=True):
    """The squared relative excess of each joint's commanded torque over its URDF effort limit,
    smoothed over `softness` (a fraction of the limit), integrated over time (spatial arms)."""

    softness: Positive = 0.01

    def integrand(self, scn):
        return losses.saturation(scn.plant.arm, self.weight, self.softness)


class Peak(Term, tag="peak", kw_only=True):
    """A smooth maximum of a channel's response (losses.smooth_peak)."""

    channel: Channel
    sharpness: Positive = 10.0  # [1/unit of the channel]

    def reducer(self, scn, finals):
        return losses.smooth_peak(self.channel, self.sharpness)

    def score(self, reduced, scn):
        return self.weight * reduced


class Impact(Term, tag="impact", kw_only=True):
    """The impact peak relative to the force set-point (losses.impact_ratio), penalised above
    `ratio`: weight·hinge(peak/|f_d|max - ratio, softness)."""

    ratio: Positive = 1.5
    sharpness: Positive = 10.0  # [1/N] of the smooth peak
    softness: Positive = 0.05

    def reducer(self, scn, finals):
        return losses.impact_ratio(self.sharpness)

    def score(self, reduced, scn):
        return self.weight * losses.hinge(reduced - self.ratio, self.softness)


class Chatter(Term, tag="chatter", kw_only=True):
    """weight·(1/T) Σ_k ‖τ_cmd,k - τ_cmd,k-1‖² (losses.chatter): the high-frequency power of the
    commanded torque [N² m²/s], what noisy sensing turns into."""

    weight: Positive  # required: its scale against the tracking terms

    def reducer(self, scn, finals):
        return losses.chatter()

    def score(self, reduced, scn):
        return self.weight * reduced


class Banded(Term, kw_only=True):
    """A term measured against a band around `target`, by default around the last sample."""

    channel: Channel
    threshold: Positive = 0.02
    target: float | None = None

    @property
    def final_channel(self) -> str | None:
        return self.channel if self.target is None else None

    def _target(self, finals):
        return finals[self.channel] if self.target is None else self.target


class Settling(Banded, tag="settling", kw_only=True):
    """A smooth surrogate of the settling time into the band (metrics.smooth_settling) [s]."""

    sharpness: Positive = 20.0

    def reducer(self, scn, finals):
        return metrics.smooth_settling(self.channel, self._target(finals), self.threshold, self.sharpness)

    def score(self, reduced, scn):
        return self.weight * reduced


class Overshoot(Banded, tag="overshoot", kw_only=True):
    """A smooth hinge on the overshoot above `limit` [%]."""

    limit: NonNegative

    def reducer(self, scn, finals):
        return metrics.step_metrics(self.channel, metrics.bands(self._target(finals), self.threshold, like=scn.q0))

    def score(self, reduced, scn):
        return self.weight * losses.hinge(reduced["overshoot"] - self.limit, 1.0)


class PoleLimit(Term, tag="pole_limit", kw_only=True):
    """Every plant's dominant pole kept left of `limit` (continuous: max Re s [1/s]) or inside it
    (sampled: max |z|), from the linearisation: stable by construction, without a rollout.
    weight·(softness·softplus((margin - limit)/softness))²."""

    limit: float
    softness: Positive = 0.05
    rolls_out: ClassVar[bool] = False

    def score(self, reduced, scn):
        return self.weight * losses.hinge(stability.margin(scn).value - self.limit, self.softness)


TERMS = (Ise, Iae, Itae, Effort, TorqueLimit, Saturation, Peak, Impact, Chatter, Settling, Overshoot, PoleLimit)
AnyTerm = (Ise | Iae | Itae | Effort | TorqueLimit | Saturation | Peak | Impact | Chatter | Settling | Overshoot
           | PoleLimit)


def plant_loss(terms, scn):
    """The loss of one scenario, in at most two rollouts: a first one for the final values that
    banded terms without a target need, then one that reduces every term side by side."""
    finals = metrics.final_values(scn, [t.final_channel for t in terms if t.final_channel])
    integrands = [i for t in terms if (i := t.integrand(scn)) is not None]
    reducers = {"integral": losses.time_average(integrands, scn.dt * scn.steps)} if integrands else {}
    reducers |= {f"term{i}": r for i, t in enumerate(terms) if (r := t.reducer(scn, finals)) is not None}
    reduced = rollout(scn, combine(**reducers)) if reducers else {}
    total = reduced.get("integral", 0.0)
    for i, t in enumerate(terms):
        share = t.score(reduced.get(f"term{i}"), scn)
        if share is not None:
            total = total + share
    return total


def passes(terms) -> int:
    """Rollouts of each plant per loss evaluation (see plant_loss)."""
    return int(any(t.rolls_out for t in terms)) + any(t.final_channel is not None for t in terms)
