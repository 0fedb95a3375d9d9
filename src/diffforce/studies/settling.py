"""Settling time against environment stiffness, with its exact derivative (docs/spec.md §6, §7).

The plant's k_e varies while the controller keeps its own assumed k_e (k_e_model). The derivative
dt_s/dk_e is forward-mode autodiff of the interpolated last band entry, i.e. the implicit-function
derivative at the last exit; where an oscillation peak enters or leaves the band t_s jumps, and the
output marks the jump instead of trusting the derivative across it.
"""

import jax
import jax.numpy as jnp
import numpy as np

from diffforce.analysis import metrics
from diffforce.simulation.parameters import vary
from diffforce.simulation.scenario import Scenario

# step: settling into the band around y_final; tracking: the error |e| staying below a tolerance
KINDS = ("step", "tracking")


def settling_curve(scn: Scenario, channel: str, k_e, metric: str = "step", threshold=0.02, tolerance=0.01,
                   model: str = "fixed") -> dict:
    """Settling time against the plant's stiffness, with its exact derivative.

    Arguments:
        scn: the scenario; its k_e is varied by the rule of `vary` (model "fixed": the controller
            keeps its k_e_model; "follows": it knows each plant's).
        channel: "position" or "force".
        k_e: (n,) plant stiffnesses [N/m].
        metric: "step" (2 % band around the last sample) or "tracking" (|e| < tolerance).

    Returns {"k_e", "t_s" [s], "dts_dke" [s m/N], "settled", "crossings", "jump_margin"}: (n,) arrays,
    and "_at", the function k_e -> (t_s, metrics) they came from (for finite differences).
    """
    if metric not in KINDS:
        raise ValueError(f"metric={metric!r} is not one of {KINDS}")
    key = "settling_time" if metric == "step" else "error_settling_time"

    def at(ke):
        m = metrics.response_metrics(vary(scn, {"k_e": ke}, model), channel, threshold=threshold, tolerance=tolerance)
        return m[key], m

    def with_derivative(ke):
        t_s, dts, m = jax.jvp(at, (ke,), (jnp.ones_like(ke),), has_aux=True)
        return t_s, dts, m

    t_s, dts, m = jax.jit(jax.vmap(with_derivative))(jnp.asarray(k_e))
    return {"k_e": np.asarray(k_e), "t_s": np.asarray(t_s), "dts_dke": np.asarray(dts),
            "settled": np.isfinite(np.asarray(t_s)), "crossings": np.asarray(m["band_crossings"]),
            "jump_margin": np.asarray(m["jump_margin"]), "_at": at}


def jumps(curve, rel_tol=0.5, abs_tol=1e-4) -> np.ndarray:
    """True between grid points i and i+1 where t_s jumps: settling is gained or lost, or the number
    of band crossings changes (a peak entered or left the band) and the change of t_s disagrees
    with its derivative (trapezoid rule) by more than rel_tol of the change plus abs_tol [s]."""
    c, s, t, d, k = curve["crossings"], curve["settled"], curve["t_s"], curve["dts_dke"], curve["k_e"]
    with np.errstate(invalid="ignore"):
        change = np.diff(t)
        mismatch = np.abs(change - 0.5 * (d[1:] + d[:-1]) * np.diff(k))
        discontinuous = mismatch > rel_tol * np.abs(change) + abs_tol
    return (s[1:] != s[:-1]) | ((c[1:] != c[:-1]) & discontinuous)


def finite_differences(curve, rel_step=1e-4) -> np.ndarray:
    at = jax.jit(jax.vmap(lambda ke: curve["_at"](ke)[0]))
    k = jnp.asarray(curve["k_e"])
    h = rel_step * k
    return np.asarray((at(k + h) - at(k - h)) / (2 * h))


def columns(curve: dict, check_fd: bool = False) -> dict[str, np.ndarray]:
    """The settling table: k_e, t_s and dt_s/dk_e (NaN where the response never settles), whether it
    settled, whether t_s jumps before the next k_e, the band crossings; and, with check_fd, central
    finite differences of t_s beside the derivative."""
    jump_after = np.concatenate([jumps(curve), [False]])
    out = {"k_e": curve["k_e"], "t_s": np.where(curve["settled"], curve["t_s"], np.nan),
           "dts_dke": np.where(curve["settled"], curve["dts_dke"], np.nan),
           "settled": curve["settled"].astype(int), "jump_to_next": jump_after.astype(int),
           "band_crossings": curve["crossings"].astype(int)}
    if check_fd:
        out["dts_dke_fd"] = np.where(curve["settled"], finite_differences(curve), np.nan)
    return out
