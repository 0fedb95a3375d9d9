"""The stability of tuned gains beyond the plants they were tuned on (docs/spec.md §11).

A loss is scored on its training plants only: gains that meet it can still lose stability just
beyond them. For a tuned result this reports the linearised closed loop's margin on each training
plant, and, for each parameter the batch varies (k_e where it varies none), the interval around
the training values over which the loop stays stable on every plant, with its ends solved exactly
(stability.boundaries).
"""
import jax
import jax.numpy as jnp
import numpy as np

from diffforce.analysis import stability
from diffforce.simulation.parameters import get_param, table
from diffforce.fields import NON_NEGATIVE, POSITIVE

SEARCH = 100.0  # positive parameters are searched from training min / SEARCH to max · SEARCH
POINTS = 41  # grid points of the search, before each boundary is solved exactly
NEAR = 1.25  # a stable end within this factor of the training range is a warning


def _grid(scn, parameter: str, lo: float, hi: float) -> tuple[np.ndarray, bool]:
    if table(scn)[parameter].rule is POSITIVE and lo > 0:
        return np.geomspace(lo / SEARCH, hi * SEARCH, POINTS), True
    span = max(hi - lo, abs(hi), abs(lo), 1.0)
    low = max(lo - span, 0.0) if table(scn)[parameter].rule is NON_NEGATIVE else lo - span
    return np.linspace(low, hi + span, POINTS), False


def report(task, values) -> dict:
    """{"margin", "level", "plants": per plant its parameters and margin, "ranges": per varied
    parameter its training range, the stable interval (None: beyond the search) and the search}."""
    plants = task.plants(jnp.asarray(values))
    n = task.n_plants
    # measured padded to the searches' size: the same compiled program as theirs (minutes for a robot)
    padded = jax.tree.map(lambda x: x[np.minimum(np.arange(max(n, POINTS)), n - 1)], plants)
    m = jax.tree.map(lambda x: x[:n], stability.margins_of(padded))
    kind = m.kind
    rows = []
    for i in range(n):
        row = {k: float(v[i]) for k, v in task.batch.items()}
        row |= {kind.name: float(m.value[i]), "damping_ratio": float(m.damping_ratio[i]),
                "natural_frequency": float(m.natural_frequency[i]), "stable": bool(m.value[i] < kind.level)}
        rows.append(row)
    ranges = {}
    tuned = task.tuned(jnp.asarray(values))
    for parameter in list(task.batch) or ["k_e"]:
        train = np.asarray(task.batch.get(parameter, [float(get_param(tuned, parameter))]), float)
        lo, hi = float(train.min()), float(train.max())
        grid, log = _grid(tuned, parameter, lo, hi)
        low, high, broken = -np.inf, np.inf, False
        for i in range(n):
            plant = jax.tree.map(lambda x: x[i], plants)
            mi = jax.tree.map(np.asarray, stability.margins_at(plant, jnp.asarray(grid), parameter, task.model))
            curve = stability.StabilityCurve(plant, task.model, parameter, grid, mi, None, None,
                                             stability.boundaries(plant, task.model, parameter, grid, mi, log))
            a, b = curve.stable_interval(lo, hi)
            if a is not None and np.isnan(a):
                broken = True
                continue
            low = max(low, grid[0] if a is None else a)
            high = min(high, grid[-1] if b is None else b)
        searched = [float(grid[0]), float(grid[-1])]
        if broken:  # unstable somewhere inside the training range
            stable = [float("nan"), float("nan")]
        else:
            stable = [None if low <= grid[0] else float(low), None if high >= grid[-1] else float(high)]
        ranges[parameter] = {"training": [lo, hi], "stable": stable, "searched": searched, "log": log}
    return {"margin": kind.name, "level": kind.level, "plants": rows, "ranges": ranges}


def warnings_of(rep: dict) -> list[str]:
    """What a user must know before deploying the gains: an unstable training plant, or a stable
    interval that ends close to the training range."""
    out = []
    for row in rep["plants"]:
        if not row["stable"]:
            out.append(f"the tuned controller is unstable on a training plant ({_plant(row, rep)}: "
                       f"{rep['margin']} = {row[rep['margin']]:.6g})")
    for p, r in rep["ranges"].items():
        (lo, hi), (a, b) = r["training"], r["stable"]
        if a is not None and np.isnan(a):
            out.append(f"the tuned controller loses stability inside the training range of {p}")
            continue
        # near: within NEAR of the range as a ratio (positive parameters), else within NEAR - 1 of its width
        width = (NEAR - 1) * (hi - lo)
        if b is not None and (b < NEAR * hi if r.get("log", True) else b - hi < width):
            beyond = f"only {100 * (b / hi - 1):.3g} %" if r.get("log", True) else f"only {b - hi:.3g}"
            out.append(f"the tuned controller loses stability at {p} = {b:.6g}, {beyond} beyond the largest training value {hi:g}")
        if a is not None and (a > lo / NEAR if r.get("log", True) else lo - a < width):
            out.append(f"the tuned controller loses stability at {p} = {a:.6g}, just below the smallest training value {lo:g}")
    return out


def _plant(row, rep) -> str:
    keys = [k for k in row if k not in (rep["margin"], "damping_ratio", "natural_frequency", "stable")]
    return ", ".join(f"{k}={row[k]:g}" for k in keys) or "the base plant"


def summary(rep: dict) -> str:
    """The report in a few lines, as `diffforce tune` prints it."""
    worst = min(rep["plants"], key=lambda r: r["damping_ratio"])
    lines = [f"stability of the tuned gains: {rep['margin']} from {min(r[rep['margin']] for r in rep['plants']):.6g} to "
             f"{max(r[rep['margin']] for r in rep['plants']):.6g} over the plants (stable below {rep['level']:g}); least damped: "
             f"{_plant(worst, rep)}, damping ratio {worst['damping_ratio']:.3g}"]
    for p, r in rep["ranges"].items():
        (lo, hi), (a, b), (s0, s1) = r["training"], r["stable"], r["searched"]
        if a is not None and np.isnan(a):
            lines.append(f"  {p}: unstable inside the training range {lo:g}..{hi:g}")
            continue
        low = f"below {s0:.4g}" if a is None else f"{a:.6g}"
        high = f"beyond {s1:.4g}" if b is None else f"{b:.6g}"
        lines.append(f"  stable on every plant for {p} from {low} to {high} (training {lo:g}..{hi:g})")
    return "\n".join(lines)
