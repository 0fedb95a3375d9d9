"""Tracking losses as composable pieces.

A term maps a sample to an integrand; `time_average` turns terms into a Reducer computing
(1/T) ∫ Σ terms dt as a left Riemann sum over the samples t_0 .. t_{N-1} (the last sample has weight
0), i.e. (1/N) Σ_k. `aggregate` combines the losses of a batch of plants (mean, max, CVaR).
"""
from typing import Callable

import jax.numpy as jnp
from jax import Array
from jax.nn import softplus

from diffforce.analysis.metrics import CHANNELS
from diffforce.errors import InputError
from diffforce.simulation.rollout import Reducer
from diffforce.simulation.samples import Sample, has, value
from diffforce.simulation.system import system_of

Term = Callable[[Sample], Array]
# the channels a tracking term can follow: the metrics' channels and a spatial arm's second tangent
# coordinate ("position" and "lateral" together are the whole path in the surface's plane)
TRACKED = {**CHANNELS, "lateral": ("c2", "c2_d")}
ERRORS = ("ise", "iae", "itae")


def tracking(channel: str, scale: float = 1.0, kind: str = "ise") -> Term:
    """Integrand of the tracking error e = (reference - response)/scale of a channel.

    kind: "ise" (e²), "iae" (|e|) or "itae" (t·|e|).
    """
    if channel not in TRACKED:
        raise InputError(f"channel={channel!r} is not one of {tuple(TRACKED)}")
    if kind not in ERRORS:
        raise InputError(f"kind={kind!r} is not one of {ERRORS}")
    if not scale > 0:
        raise InputError(f"scale={scale!r} is invalid: must be > 0")
    key, ref = TRACKED[channel]

    def term(s: Sample) -> Array:
        if not has(s, key):
            raise InputError(f"channel={channel!r} needs the sample column {key!r}, which this scenario does not "
                             "produce (the lateral channel is a spatial arm's second tangent coordinate)")
        e = (value(s, ref) - value(s, key)) / scale
        return {"ise": e**2, "iae": jnp.abs(e), "itae": s.t * jnp.abs(e)}[kind]

    return term


def effort(weight: float, arm) -> Term:
    """weight·‖τ - G(q)‖², the control effort beyond gravity compensation (G of `arm`, the plant's:
    a planar arm or a spatial one, any number of joints)."""
    def term(s):
        g = system_of(arm).gravity(arm, s.q)
        return weight * sum((t - g[i]) ** 2 for i, t in enumerate(s.tau))
    return term


def torque_limit(limit: float, weight: float = 1.0, softness: float = 0.1) -> Term:
    """Smooth penalty weight·softplus((|τ_i| - limit)/softness)²·softness², ≈ the squared excess
    over the limit [N²], differentiable everywhere (a smooth saturation of the actuators' range)."""
    if not limit > 0:
        raise InputError(f"limit={limit!r} is invalid: must be > 0 N")
    excess = lambda tau: hinge(jnp.abs(tau) - limit, softness)
    return lambda s: weight * sum(excess(t) for t in s.tau)


def saturation(arm, weight: float = 1.0, softness: float = 0.01) -> Term:
    """weight·Σ_i hinge(|τ_cmd,i|/τ_max,i - 1, softness): the squared relative excess of each joint's
    commanded torque over its effort limit (τ_max from the URDF), smooth over `softness` (a fraction
    of the limit). The applied torque is already clipped, so the command is what the term sees."""
    if not system_of(arm).EFFORT_LIMITED:
        raise InputError("the saturation term needs an arm with effort limits (a spatial arm from URDF); "
                         "for a planar arm use torque_limit")
    if not softness > 0:
        raise InputError(f"softness={softness!r} is invalid: must be > 0 (a fraction of the effort limit)")
    finite = jnp.isfinite(arm.effort_limit)
    limit = jnp.where(finite, arm.effort_limit, 1.0)

    def term(s):
        tau = jnp.stack(s.tau_cmd)
        return weight * jnp.sum(jnp.where(finite, hinge(jnp.abs(tau) / limit - 1.0, softness), 0.0))
    return term


def hinge(excess, softness):
    """(softness·softplus(excess/softness))²: ≈ excess² above 0, ≈ 0 below, smooth over `softness`."""
    return (softness * softplus(excess / softness)) ** 2


def time_average(terms: list[Term], duration) -> Reducer:
    """Reducer of (1/T) Σ_k w_k Σ terms(sample_k)."""
    def update(acc, s, w):
        return acc + w * sum(term(s) for term in terms)

    return Reducer(lambda s0: jnp.zeros_like(s0.t), update, lambda acc: acc / duration)


def smooth_peak(channel: str, sharpness: float = 10.0) -> Reducer:
    """Reducer of a smooth maximum of a channel's response over the samples [unit of the channel]:
    (1/β)·log((1/T) Σ_k w_k exp(β y_k)), β = sharpness per unit of y. It lies within
    log(T/width)/β of the true peak for a peak of that width, and its gradient spreads over the
    samples near the peak instead of jumping between them (a plain max would). The running maximum
    keeps the exponentials from overflowing.
    """
    if channel not in CHANNELS:
        raise InputError(f"channel={channel!r} is not one of {tuple(CHANNELS)}")
    if not sharpness > 0:
        raise InputError(f"sharpness={sharpness!r} is invalid: must be > 0")
    key = CHANNELS[channel][0]

    def init(s0):
        m = sharpness * value(s0, key)
        return m, jnp.zeros_like(m), jnp.zeros_like(m)

    def update(acc, s, w):
        m, total, duration = acc
        z = sharpness * value(s, key)
        new = jnp.maximum(m, z)
        return new, total * jnp.exp(m - new) + w * jnp.exp(z - new), duration + w

    return Reducer(init, update, lambda acc: (acc[0] + jnp.log(acc[1] / acc[2])) / sharpness)


def chatter() -> Reducer:
    """Reducer of the chatter (1/T) Σ_k ‖τ_cmd,k - τ_cmd,k-1‖² [N² m²/s]: the power of the commanded
    torque's first difference, a high-pass at the control rate. A smooth command's differences
    are τ̇·dt, so its chatter vanishes as dt·∫‖τ̇‖²/T; white noise of variance σ² per joint gives
    2σ²·n/dt, whatever the horizon."""
    command = lambda s: s.tau if s.tau_cmd is None else s.tau_cmd

    def init(s0):
        return command(s0), jnp.zeros_like(s0.t), jnp.zeros_like(s0.t)

    def update(acc, s, w):
        before, total, duration = acc
        now = command(s)
        return now, total + sum((a - b) ** 2 for a, b in zip(now, before)), duration + w
    return Reducer(init, update, lambda acc: acc[1] / acc[2])


def impact_ratio(sharpness: float = 10.0) -> Reducer:
    """Reducer of the impact peak relative to the set-point: the smooth peak of f_n (smooth_peak)
    over the largest force set-point |f_d| [-]; 1.5: the impact is half again the set-point."""
    peak = smooth_peak("force", sharpness)

    def init(s0):
        return peak.init(s0), jnp.abs(s0.f_d)

    def update(acc, s, w):
        return peak.update(acc[0], s, w), jnp.maximum(acc[1], jnp.abs(s.f_d))
    return Reducer(init, update, lambda acc: peak.finalize(acc[0]) / acc[1])


AGGREGATES = ("mean", "max", "cvar")


def aggregate(losses: Array, how: str = "mean", alpha: float = 0.5) -> Array:
    """Combine per-plant losses: mean, max, or CVaR_alpha (mean of the worst alpha fraction)."""
    if how == "mean":
        return jnp.mean(losses)
    if how == "max":
        return jnp.max(losses)
    if how == "cvar":
        if not 0 < alpha <= 1:
            raise InputError(f"alpha={alpha!r} is invalid: must be in (0, 1]")
        n = losses.shape[0]
        k = max(1, int(round(alpha * n)))
        return jnp.mean(jnp.sort(losses)[n - k:])
    raise InputError(f"aggregate={how!r} is not one of {AGGREGATES}")
