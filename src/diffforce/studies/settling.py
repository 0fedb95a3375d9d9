"""Settling time against environment stiffness, with its exact derivative (docs/spec.md §6, §7).

The plant's k_e varies while the controller keeps its own assumed k_e (k_e_model). The derivative
dt_s/dk_e is forward-mode autodiff of the interpolated last band entry, i.e. the implicit-function
derivative at the last exit; where an oscillation peak enters or leaves the band t_s jumps, and the
output marks the jump instead of trusting the derivative across it.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from diffforce.analysis import metrics
from diffforce.errors import InputError
from diffforce.simulation.parameters import MODEL_RULES, get_param, vary
from diffforce.simulation.scenario import Scenario
from diffforce.simulation.validation import check_plants

# step: settling into the band around y_final; tracking: the error |e| staying below a tolerance
KINDS = ("step", "tracking")


@dataclasses.dataclass(frozen=True)
class SettlingCurve:
    """Settling time against the plant's stiffness (`settling_curve`).

    k_e: (n,) plant stiffnesses [N/m]; t_s [s] and its exact derivative dts_dke [s m/N] (NaN-free
    only where settled); settled, crossings (band crossings), jump_margin: (n,) arrays. What was
    measured: scenario (its k_e varied by the rule `model` of `vary`), channel, metric, threshold,
    tolerance."""

    scenario: Scenario
    channel: str
    metric: str
    threshold: float
    tolerance: float
    model: str
    k_e: np.ndarray
    t_s: np.ndarray
    dts_dke: np.ndarray
    settled: np.ndarray
    crossings: np.ndarray
    jump_margin: np.ndarray

    @property
    def assumed_k_e(self) -> float | None:
        """What the controller assumes while the plant's k_e varies; None where it follows each plant."""
        return float(get_param(self.scenario, "k_e_model")) if self.model == "fixed" else None

    def at(self, ke):
        """(t_s, metrics) at plant stiffness ke, as the curve measured it; jittable."""
        m = metrics.response_metrics(vary(self.scenario, {"k_e": ke}, self.model), self.channel,
                                     threshold=self.threshold, tolerance=self.tolerance)
        return m["settling_time" if self.metric == "step" else "error_settling_time"], m

    def jumps(self, rel_tol=0.5, abs_tol=1e-4) -> np.ndarray:
        """True between grid points i and i+1 where t_s jumps: settling is gained or lost, or the
        number of band crossings changes (a peak entered or left the band) and the change of t_s
        disagrees with its derivative (trapezoid rule) by more than rel_tol of the change plus
        abs_tol [s]."""
        c, s, t, d, k = self.crossings, self.settled, self.t_s, self.dts_dke, self.k_e
        with np.errstate(invalid="ignore"):
            change = np.diff(t)
            mismatch = np.abs(change - 0.5 * (d[1:] + d[:-1]) * np.diff(k))
            discontinuous = mismatch > rel_tol * np.abs(change) + abs_tol
        return (s[1:] != s[:-1]) | ((c[1:] != c[:-1]) & discontinuous)

    def finite_differences(self, rel_step=1e-4) -> np.ndarray:
        """Central finite differences of t_s against k_e, for checking dts_dke."""
        at = jax.jit(jax.vmap(lambda ke: self.at(ke)[0]))
        k = jnp.asarray(self.k_e)
        h = rel_step * k
        return np.asarray((at(k + h) - at(k - h)) / (2 * h))

    def columns(self, check_fd: bool = False) -> dict[str, np.ndarray]:
        """The settling table: k_e, t_s and dt_s/dk_e (NaN where the response never settles),
        whether it settled, whether t_s jumps before the next k_e, the band crossings; and, with
        check_fd, central finite differences of t_s beside the derivative."""
        jump_after = np.concatenate([self.jumps(), [False]])
        out = {"k_e": self.k_e, "t_s": np.where(self.settled, self.t_s, np.nan),
               "dts_dke": np.where(self.settled, self.dts_dke, np.nan),
               "settled": self.settled.astype(int), "jump_to_next": jump_after.astype(int),
               "band_crossings": self.crossings.astype(int)}
        if check_fd:
            out["dts_dke_fd"] = np.where(self.settled, self.finite_differences(), np.nan)
        return out


def settling_curve(scn: Scenario, channel: str, k_e, metric: str = "step", threshold=0.02, tolerance=0.01,
                   model: str = "fixed", where: str = "plant") -> SettlingCurve:
    """Settling time against the plant's stiffness, with its exact derivative.

    Arguments:
        scn: the scenario; its k_e is varied by the rule of `vary` (model "fixed": the controller
            keeps its k_e_model; "follows": it knows each plant's).
        channel: "position" or "force".
        k_e: (n,) plant stiffnesses [N/m].
        metric: "step" (2 % band around the last sample) or "tracking" (|e| < tolerance).

    Every plant is checked first, as `check` would (an InputError names the first bad one, after
    `where`: what the plants were given as).
    """
    if metric not in KINDS:
        raise InputError(f"metric={metric!r} is not one of {KINDS}")
    if channel not in metrics.CHANNELS:
        raise InputError(f"channel={channel!r} is not one of {tuple(metrics.CHANNELS)}")
    if model not in MODEL_RULES:
        raise InputError(f"model={model!r} is not one of {MODEL_RULES}")
    for name, value in (("threshold", threshold), ("tolerance", tolerance)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < np.inf:
            raise InputError(f"{name}={value!r} is invalid: must be a positive finite number")
    try:
        k_e = np.asarray(k_e, float)
    except (TypeError, ValueError):
        raise InputError(f"k_e={k_e!r} is invalid: must be a list of plant stiffnesses [N/m]") from None
    if k_e.ndim != 1 or k_e.size == 0:
        raise InputError(f"k_e of shape {k_e.shape} is invalid: must be a non-empty list of plant stiffnesses [N/m]")
    check_plants(scn, {"k_e": k_e}, model, where)  # every plant, as `simulate` checks it
    curve = SettlingCurve(scn, channel, metric, threshold, tolerance, model, *[np.zeros(0)] * 6)

    def with_derivative(ke):
        t_s, dts, m = jax.jvp(curve.at, (ke,), (jnp.ones_like(ke),), has_aux=True)
        return t_s, dts, m

    t_s, dts, m = jax.jit(jax.vmap(with_derivative))(jnp.asarray(k_e))
    t_s = np.asarray(t_s)
    return dataclasses.replace(curve, k_e=np.asarray(k_e), t_s=t_s, dts_dke=np.asarray(dts), settled=np.isfinite(t_s),
                               crossings=np.asarray(m["band_crossings"]), jump_margin=np.asarray(m["jump_margin"]))
