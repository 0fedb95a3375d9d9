"""Step-response and tracking metrics (docs/spec.md §6) as streaming reducers.

The same reducer runs inside the rollout's scan (no per-step storage) or over a stored trajectory
(`of_trajectory`), so there is one implementation of each definition.

Settling time is the last entry into the band |y - y_final| <= threshold·|y_final - y_0|, linearly
interpolated between samples; it is inf (with settled = False) when the response ends outside the
band, and 0 when it never leaves it. Because the interpolated crossing is an explicit function of
the two samples around it, `jax.grad` / `jax.jacfwd` of it is the implicit-function derivative
dt_s/dθ = -(∂g/∂θ)/(∂g/∂t) of docs/spec.md §6 with g the linear interpolant of |y - y_final| - band.
It jumps where an oscillation peak touches the band edge: `jump_margin` is the distance, as a
fraction of the band, of the nearest such peak (the excursion before the last entry, or the largest
peak after it); the derivative holds only while it stays away from 0.
"""
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from diffforce.errors import InputError
from diffforce.simulation import samples
from diffforce.simulation.rollout import Reducer, combine, rollout
from diffforce.simulation.samples import Sample, value
from diffforce.simulation.scenario import Scenario

# channel -> (sample field of the response, sample field of its reference)
CHANNELS = {"position": ("v", "v_d"), "force": ("f_n", "f_d")}


# A state beyond this many metres (or m/s) is taken as diverged.
DIVERGED = 1e6


class Crossing(NamedTuple):
    """State of the 'last entry into g <= 0' tracker of a signal g(t)."""

    t_prev: Array
    g_prev: Array
    g_prev2: Array
    t_entry: Array  # last interpolated entry into g <= 0; inf while outside; t_0 if never outside
    crossings: Array  # number of sign changes of g
    excursion_max: Array  # max g over the current excursion outside (g > 0)
    excursion_peak: Array  # max g over the excursion that ended at the last entry
    later_peak: Array  # largest local maximum of g inside the band since the last entry


def _crossing_init(t, g) -> Crossing:
    zero = jnp.zeros_like(g)
    return Crossing(t, g, g, jnp.where(g > 0, jnp.inf, zero + t), zero, g, zero + jnp.inf, zero - jnp.inf)


def _crossing_update(c: Crossing, t, g) -> Crossing:
    enters = (c.g_prev > 0) & (g <= 0)
    leaves = (c.g_prev <= 0) & (g > 0)
    # Guarded denominator: the unselected branch must not produce NaN gradients.
    denom = jnp.where(enters, c.g_prev - g, 1.0)
    t_cross = c.t_prev + (t - c.t_prev) * jnp.where(enters, c.g_prev, 0.0) / denom
    t_entry = jnp.where(enters, t_cross, jnp.where(g > 0, jnp.inf, c.t_entry))
    inner_peak = (c.g_prev <= 0) & (c.g_prev > c.g_prev2) & (c.g_prev >= g)
    return Crossing(
        t, g, c.g_prev, t_entry, c.crossings + (enters | leaves),
        jnp.where(leaves, g, jnp.maximum(c.excursion_max, g)),
        jnp.where(enters, c.excursion_max, c.excursion_peak),
        jnp.where(enters, -jnp.inf, jnp.where(inner_peak, jnp.maximum(c.later_peak, c.g_prev), c.later_peak)),
    )


class Bands(NamedTuple):
    """What the step metrics are measured against (arrays, so they may be traced)."""

    target: Array  # y_final [unit of the channel]
    threshold: Array  # settling band as a fraction of |y_final - y_0| (0.02)
    tolerance: Array  # absolute band of the tracking-error settling time


class _Acc(NamedTuple):
    y0: Array
    band_crossing: Crossing
    error_crossing: Crossing
    rise10: Array
    rise90: Array
    progress_prev: Array
    t_prev: Array
    peak: Array
    peak_time: Array
    peak_progress: Array
    ise: Array
    iae: Array
    itae: Array
    y_last: Array
    e_last: Array
    finite: Array
    bounded: Array


def step_metrics(channel: str, bands: "Bands") -> Reducer:
    """Reducer of the step and tracking metrics of one channel ("position" or "force")."""
    if channel not in CHANNELS:
        raise InputError(f"channel={channel!r} is not one of {tuple(CHANNELS)}")
    key, ref_key = CHANNELS[channel]

    def parts(acc_y0, s: Sample):
        y, e = value(s, key), value(s, ref_key) - value(s, key)
        step = bands.target - acc_y0
        band = bands.threshold * jnp.abs(step)
        safe_step = jnp.where(step == 0, 1.0, step)
        return y, e, jnp.abs(y - bands.target) - band, jnp.abs(e) - bands.tolerance, (y - acc_y0) / safe_step

    def init(s0: Sample) -> _Acc:
        y0 = value(s0, key)
        y, e, g_band, g_err, p = parts(y0, s0)
        t, zero = s0.t, jnp.zeros_like(y0)
        never = zero + jnp.inf
        return _Acc(y0, _crossing_init(t, g_band), _crossing_init(t, g_err), never, never, p, t,
                    y, t, p, zero, zero, zero, y, e, jnp.ones((), bool), jnp.ones((), bool))

    def update(acc: _Acc, s: Sample, w) -> _Acc:
        y, e, g_band, g_err, p = parts(acc.y0, s)
        t = s.t

        def first_crossing(level, current):
            hit = jnp.isinf(current) & (acc.progress_prev < level) & (p >= level)
            frac = jnp.where(hit, (level - acc.progress_prev) / jnp.where(hit, p - acc.progress_prev, 1.0), 0.0)
            return jnp.where(hit, acc.t_prev + (t - acc.t_prev) * frac, current)

        higher = p > acc.peak_progress
        # every joint's position and velocity, whatever the arm (a Panda's wrist diverging alone is a
        # divergence); on scalars: a stacked array inside the time step would split XLA's fused loop body
        state = [jnp.abs(x) for x in s.joint_state()]
        finite = functools.reduce(jnp.logical_and, [jnp.isfinite(x) for x in state])
        bounded = functools.reduce(jnp.logical_and, [x < DIVERGED for x in state])
        return _Acc(
            acc.y0, _crossing_update(acc.band_crossing, t, g_band), _crossing_update(acc.error_crossing, t, g_err),
            first_crossing(0.1, acc.rise10), first_crossing(0.9, acc.rise90), p, t,
            jnp.where(higher, y, acc.peak), jnp.where(higher, t, acc.peak_time), jnp.maximum(p, acc.peak_progress),
            acc.ise + w * e**2, acc.iae + w * jnp.abs(e), acc.itae + w * t * jnp.abs(e),
            y, e, acc.finite & finite & jnp.isfinite(y), acc.bounded & bounded,
        )

    def finalize(acc: _Acc) -> dict[str, Array]:
        band = acc.band_crossing
        step = jnp.abs(bands.target - acc.y0)
        safe_band = jnp.where(step == 0, 1.0, bands.threshold * step)
        return {
            "settling_time": band.t_entry,
            "settled": jnp.isfinite(band.t_entry),
            "jump_margin": jnp.minimum(band.excursion_peak, -band.later_peak) / safe_band,
            "band_crossings": band.crossings,
            "error_settling_time": acc.error_crossing.t_entry,
            "rise_time": acc.rise90 - acc.rise10,
            "overshoot": 100.0 * jnp.maximum(acc.peak_progress - 1.0, 0.0),
            "peak": acc.peak,
            "peak_time": acc.peak_time,
            "final": acc.y_last,
            "steady_state_error": acc.e_last,
            "ise": acc.ise,
            "iae": acc.iae,
            "itae": acc.itae,
            "stable": acc.finite & acc.bounded,
        }

    return Reducer(init, update, finalize)


def bands(target, threshold=0.02, tolerance=0.01, like=None) -> Bands:
    """Bands around y_final = target: threshold·|y_final - y_0| (settling) and tolerance (tracking
    error), as arrays of like's dtype."""
    dtype = None if like is None else jnp.result_type(like)
    return Bands(*(jnp.asarray(v, dtype) for v in (target, threshold, tolerance)))


def of_trajectory(traj, reducer: Reducer):
    """Run a reducer over a stored trajectory (a Sample, or its named columns as `df.simulate`
    returns them; leading axis: samples), with left-Riemann weights."""
    if isinstance(traj, dict):
        traj = samples.from_columns(traj)
    first = jax.tree.map(lambda x: x[0], traj)
    dt = traj.t[1:] - traj.t[:-1]
    weights = jnp.concatenate([dt, jnp.zeros_like(dt[:1])])

    def body(acc, xs):
        sample, w = xs
        return reducer.update(acc, sample, w), None

    acc, _ = jax.lax.scan(body, reducer.init(first), (traj, weights))
    return reducer.finalize(acc)


def trajectory_metrics(traj, channel: str, target=None, threshold=0.02, tolerance=0.01):
    """Metrics of a stored trajectory; y_final is the last sample unless target is given."""
    key = CHANNELS[channel][0]
    y = traj[key] if isinstance(traj, dict) else value(traj, key)
    target = y[-1] if target is None else target
    return of_trajectory(traj, step_metrics(channel, bands(target, threshold, tolerance, y)))


def final_value(channel: str) -> Reducer:
    """Reducer returning the channel's last sample."""
    key = CHANNELS[channel][0]
    return Reducer(lambda s0: value(s0, key), lambda acc, s, w: value(s, key), lambda acc: acc)


def least(key: str) -> Reducer:
    """Reducer returning the smallest value of a sample key over the rollout (e.g. manipulability),
    NaN samples (after a divergence) left out."""
    return Reducer(lambda s0: value(s0, key), lambda acc, s, w: jnp.fmin(acc, value(s, key)), lambda acc: acc)


def saturation_time(joints: int) -> Reducer:
    """Reducer returning the time [s] during which any joint's command was beyond its effort limit
    (the samples' sat_i flags of a spatial arm)."""
    return Reducer(lambda s0: jnp.zeros_like(s0.t),
                   lambda acc, s, w: acc + w * jnp.max(jnp.stack([value(s, f"sat{i + 1}") for i in range(joints)])),
                   lambda acc: acc)


def final_values(scn: Scenario, channels) -> dict[str, Array]:
    """{channel: y(T)}, the last sample of each channel, from one rollout: what a band "around the
    last sample" (docs/spec.md §6) needs before the rollout that measures against it, so such
    metrics cost two passes. Empty channels cost nothing."""
    channels = tuple(dict.fromkeys(channels))
    return rollout(scn, combine(**{c: final_value(c) for c in channels})) if channels else {}


def response_metrics(scn: Scenario, channel: str, target=None, threshold=0.02, tolerance=0.01):
    """Metrics computed inside the scan; pure and jittable.

    With target None, y_final is the last sample (`final_values`), and its dependence on the
    parameters is kept, so derivatives account for the moving band.
    """
    if target is None:
        target = final_values(scn, (channel,))[channel]
    return rollout(scn, step_metrics(channel, bands(target, threshold, tolerance, scn.q0)))


def smooth_settling(channel: str, target, threshold=0.02, sharpness=20.0) -> Reducer:
    """Reducer of the smooth surrogate of the settling time for optimisation: ∫ σ(sharpness·g(t)/band) dt.

    g = |y - y_final| - band. The integral is the (smoothed) total time spent outside the band: it
    equals the settling time for a response that leaves the band once, and is a lower bound
    otherwise (time back inside the band between excursions is not counted). Its gradient never
    jumps, unlike that of the exact metric, which it approaches as sharpness grows.
    """
    key = CHANNELS[channel][0]

    def init(s0):
        return value(s0, key), jnp.zeros_like(value(s0, key))

    def update(acc, s, w):
        y0, total = acc
        band = threshold * jnp.abs(target - y0)
        g = jnp.abs(value(s, key) - target) - band
        # No step (y_final = y_0, e.g. the arm never reached the surface): no band to settle into,
        # so nothing is counted; the guarded denominator keeps the gradient finite.
        inside = jax.nn.sigmoid(sharpness * g / jnp.where(band > 0, band, 1.0))
        return y0, total + w * jnp.where(band > 0, inside, 0.0)

    return Reducer(init, update, lambda acc: acc[1])


def smooth_settling_time(scn: Scenario, channel: str, target=None, threshold=0.02, sharpness=20.0):
    """The smooth settling surrogate (`smooth_settling`) of a scenario; y_final from a first
    rollout when target is None."""
    if target is None:
        target = final_values(scn, (channel,))[channel]
    return rollout(scn, smooth_settling(channel, target, threshold, sharpness))
