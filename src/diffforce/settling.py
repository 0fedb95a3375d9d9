"""Settling time against environment stiffness, with its exact derivative (SPEC §6, §7).

The plant's k_e varies while the controller keeps its own assumed k_e (k_e_model). The derivative
dt_s/dk_e is forward-mode autodiff of the interpolated last band entry, i.e. the implicit-function
derivative at the last exit; where an oscillation peak enters or leaves the band t_s jumps, and the
output marks the jump instead of trusting the derivative across it.
"""

import jax
import jax.numpy as jnp
import numpy as np

from . import _io, metrics
from .scenarios import Scenario, check_plants, get_param, with_params

METRICS = ("step", "tracking")


def parse_ke(text: str) -> np.ndarray:
    """'lo:hi:n' (n log-spaced values) or a comma list of k_e values [N/m]."""
    try:
        if ":" in text:
            lo, hi, n = text.split(":")
            lo, hi, n = float(lo), float(hi), int(n)
            if not (0 < lo < hi and n >= 2):
                raise ValueError
            return np.geomspace(lo, hi, n)
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ValueError(f"--ke={text!r} must be lo:hi:n with 0 < lo < hi and n >= 2, or a comma list of positive numbers") from None
    if values.size == 0 or np.any(values <= 0) or not np.all(np.isfinite(values)):
        raise ValueError(f"--ke={text!r}: stiffness values must be positive and finite")
    return values


def settling_curve(scn: Scenario, channel: str, k_e: np.ndarray, metric: str = "step", threshold=0.02, tolerance=0.01):
    """t_s(k_e), dt_s/dk_e and the metrics' jump indicators for each plant k_e, model k_e fixed."""
    if metric not in METRICS:
        raise ValueError(f"metric={metric!r} is not one of {METRICS}")
    model_k_e = get_param(scn, "k_e_model")
    key = "settling_time" if metric == "step" else "error_settling_time"

    def at(ke):
        m = metrics.response_metrics(with_params(scn, k_e=ke, k_e_model=model_k_e), channel, threshold=threshold, tolerance=tolerance)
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


def run(scn: Scenario, channel: str, k_e: np.ndarray, out, metric="step", check_fd=False, threshold=0.02, tolerance=0.01):
    check_plants(scn, k_e)  # every plant through the same checks as `simulate`, before any work
    out = _io.output_folder(out)
    curve = settling_curve(scn, channel, k_e, metric, threshold, tolerance)
    jump_after = np.concatenate([jumps(curve), [False]])
    columns = {"k_e": curve["k_e"], "t_s": np.where(curve["settled"], curve["t_s"], np.nan),
               "dts_dke": np.where(curve["settled"], curve["dts_dke"], np.nan),
               "settled": curve["settled"].astype(int), "jump_to_next": jump_after.astype(int),
               "band_crossings": curve["crossings"].astype(int)}
    if check_fd:
        columns["dts_dke_fd"] = np.where(curve["settled"], finite_differences(curve), np.nan)
    _io.write_csv(out / "settling.csv", columns)
    from . import plots
    plots.plot_settling(curve, jump_after, scn.name, channel, metric, float(get_param(scn, "k_e_model")), out / "settling.png")
    return curve, columns
