"""The stability of tuned gains beyond the plants they were tuned on (docs/spec.md §11).

A loss is scored on its training plants only: gains that meet it can still lose stability just
beyond them. For a tuned result this reports the linearised closed loop's margin on each training
plant, and, for each parameter the batch varies (k_e where it varies none), the interval around
the training values over which the loop stays stable on every plant, with its ends solved exactly
(stability.boundaries).
"""
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from diffforce.analysis import stability
from diffforce.fields import NON_NEGATIVE, POSITIVE
from diffforce.simulation.parameters import get_param, table
from diffforce.studies import records

SEARCH = 100.0  # positive parameters are searched from training min / SEARCH to max · SEARCH
POINTS = 41  # grid points of the search, before each boundary is solved exactly
NEAR = 1.25  # a stable end within this factor of the training range is a warning


def _grid(scn, parameter: str, lo: float, hi: float) -> tuple[np.ndarray, bool]:
    if table(scn)[parameter].rule is POSITIVE and lo > 0:
        return np.geomspace(lo / SEARCH, hi * SEARCH, POINTS), True
    span = max(hi - lo, abs(hi), abs(lo), 1.0)
    low = max(lo - span, 0.0) if table(scn)[parameter].rule is NON_NEGATIVE else lo - span
    return np.linspace(low, hi + span, POINTS), False


STABLE, UNSTABLE, UNKNOWN = "stable", "unstable inside the training range", "unknown"


class StableRange(records.Record, frozen=True):
    """Where one varied parameter keeps the tuned loop stable on every training plant."""

    unit: str  # of the parameter
    training: tuple[float, float]  # the smallest and largest training value
    status: Literal[STABLE, UNSTABLE, UNKNOWN]  # type: ignore[valid-type]
    stable_from: float | None  # the interval's ends: None where it reaches beyond `searched`, or unless STABLE
    stable_to: float | None
    searched: tuple[float, float]  # the values searched
    log: bool  # searched on a log scale (a positive parameter)


class MarginsReport(records.Record, frozen=True):
    """The tuned gains' stability (`report`): result.json's and gains.yaml's `stability`."""

    margin: Literal["spectral_abscissa", "spectral_radius"]  # what it measures (stability.MarginKind)
    stable_below: float  # the level below which it is stable
    units: dict[str, str]  # of the margin, damping_ratio, natural_frequency and each varied parameter
    # per training plant: its varied parameters by name, the margin under its own name, damping_ratio,
    # natural_frequency and stable (True, False, or None: no fixed point found, the margin NaN / null).
    # Rows, not records: their keys are the batch's parameters and the margin's name.
    plants: list[dict[str, float | bool | None]]
    ranges: dict[str, StableRange]  # per varied parameter (k_e where the batch varies none)


def read(data) -> MarginsReport:
    """A report as decoded from result.json (its "stability"), strictly; or the report itself."""
    return data if isinstance(data, MarginsReport) else records.decode(data, MarginsReport)


# parameters the linearised loop does not see, so no stable range is searched in them: noise enters
# additively, every quantisation passes derivatives straight through (physics/sensors.py), and
# control jitter draws a new lateness each period (the linearised loop is the period map without it)
UNSEEN = frozenset({"seed", "force_noise", "velocity_noise", "velocity_quantum", "position_quantum", "torque_quantum",
                    "torque_noise", "control_jitter"})


def _padded(task, plants):
    """The plants repeated to the searches' size: the margins of the plants and of the searches are
    one compiled program (half a minute for a robot)."""
    n = task.n_plants
    return jax.tree.map(lambda x: x[np.minimum(np.arange(max(n, POINTS)), n - 1)], plants)


def prepare(task, values) -> None:
    """Compile the report's margins program for the task's plants (at any gains: the program does not
    depend on their values), e.g. in a thread while the tuning loss compiles."""
    stability.prepare_margins(_padded(task, task.plants(jnp.asarray(values))))


def plant_margins(task, values, plants=None) -> tuple[list[dict], "stability.MarginKind"]:
    """(one row per training plant: its varied parameters, the margin under its own name,
    damping_ratio, natural_frequency and stable (True, False, None: no fixed point found); the
    margin's kind): the report's `plants`, alone."""
    plants = task.plants(jnp.asarray(values)) if plants is None else plants
    n = task.n_plants
    m = jax.tree.map(lambda x: x[:n], stability.margins_of(_padded(task, plants)))
    kind = m.kind
    rows = []
    for i in range(n):
        row = {k: float(v[i]) for k, v in task.batch.items()}
        value = float(m.value[i])
        row |= {kind.name: value, "damping_ratio": float(m.damping_ratio[i]),
                "natural_frequency": float(m.natural_frequency[i]),
                "stable": None if np.isnan(value) else bool(value < kind.level)}
        rows.append(row)
    return rows, kind


def report(task, values) -> MarginsReport:
    """The margin of each training plant and the stable interval of each varied parameter: the keys
    of result.json, gains.yaml and the command's lines alike.

    A plant's "stable" is True, False, or None where the linearisation found no fixed point (its
    margin is then NaN, written as null): not found is never reported as unstable. A range's
    status is STABLE (with stable_from and stable_to, None where the interval reaches beyond
    searched), UNSTABLE (unstable on some plant inside the training range) or UNKNOWN (no margin
    found at some value inside it); the ends are None unless the status is STABLE."""
    plants = task.plants(jnp.asarray(values))
    n = task.n_plants
    rows, kind = plant_margins(task, values, plants)
    ranges = {}
    tuned = task.tuned(jnp.asarray(values))
    searches = []  # every plant along every parameter: their boundaries are solved together
    for parameter in [p for p in task.batch if p not in UNSEEN] or ["k_e"]:
        train = np.asarray(task.batch.get(parameter, [float(get_param(tuned, parameter))]), float)
        grid, log = _grid(tuned, parameter, float(train.min()), float(train.max()))
        for i in range(n):
            plant = jax.tree.map(lambda x: x[i], plants)
            mi, rests = stability.measure_at(plant, jnp.asarray(grid), parameter, task.model)
            searches.append(stability.Search(plant, task.model, parameter, grid, jax.tree.map(np.asarray, mi), log, rests))
    found = stability.boundaries_of(searches)
    for k, parameter in enumerate(dict.fromkeys(s.parameter for s in searches)):
        train = np.asarray(task.batch.get(parameter, [float(get_param(tuned, parameter))]), float)
        lo, hi = float(train.min()), float(train.max())
        low, high, status = -np.inf, np.inf, STABLE
        for search, bounds in list(zip(searches, found))[k * n:(k + 1) * n]:
            grid = search.values
            curve = stability.StabilityCurve(search.scenario, task.model, parameter, grid, search.margin, None, None, bounds)
            a, b = curve.stable_interval(lo, hi)
            if a is not None and np.isnan(a):
                status = UNSTABLE
                continue
            if curve.unknown_inside(lo, hi) and status == STABLE:
                status = UNKNOWN
            low = max(low, grid[0] if a is None else a)
            high = min(high, grid[-1] if b is None else b)
        ok = status == STABLE
        ranges[parameter] = StableRange(unit=table(tuned)[parameter].unit, training=(lo, hi), status=status,
                                        stable_from=float(low) if ok and low > grid[0] else None,
                                        stable_to=float(high) if ok and high < grid[-1] else None,
                                        searched=(float(grid[0]), float(grid[-1])), log=bool(search.log))
    units = {kind.name: kind.unit, "damping_ratio": "1", "natural_frequency": "rad/s",
             **{k: table(tuned)[k].unit for k in task.batch}}
    return MarginsReport(margin=kind.name, stable_below=float(kind.level), units=units, plants=rows, ranges=ranges)


def open_end(r: StableRange, end: str) -> str | float:
    """A range's stable_from or stable_to as a reader needs it: the value, or where the search ended."""
    value, (s0, s1) = (r.stable_from if end == "from" else r.stable_to), r.searched
    if value is not None:
        return value
    return f"below the searched range ({s0:.4g} {r.unit})" if end == "from" else f"beyond the searched range ({s1:.4g} {r.unit})"


def document(rep: MarginsReport) -> dict:
    """The report as gains.yaml gives it: its own keys, each open end said in words."""
    doc = records.builtins(rep)
    for k, r in rep.ranges.items():
        doc["ranges"][k] |= {"stable_from": open_end(r, "from"), "stable_to": open_end(r, "to")}
    return doc


def warnings_of(rep: MarginsReport | dict) -> list[str]:
    """What a user must know before deploying the gains: an unstable training plant, one whose
    stability is unknown, or a stable interval that ends close to the training range (a report,
    or one decoded from result.json)."""
    rep, out = read(rep), []
    for row in rep.plants:
        if row["stable"] is None:
            out.append(f"the linearised loop has no fixed point found on a training plant ({_plant(row, rep)}): its "
                       "stability is unknown, not shown")
        elif not row["stable"]:
            out.append(f"the tuned controller is unstable on a training plant ({_plant(row, rep)}: "
                       f"{rep.margin} = {row[rep.margin]:.6g})")
    for p, r in rep.ranges.items():
        (lo, hi) = r.training
        if r.status == UNSTABLE:
            out.append(f"the tuned controller loses stability inside the training range of {p}")
            continue
        if r.status == UNKNOWN:
            out.append(f"the stability over the training range of {p} is unknown: no fixed point found at some {p} in it")
            continue
        a, b = r.stable_from, r.stable_to
        # near: within NEAR of the range as a ratio (positive parameters), else within NEAR - 1 of its width
        width = (NEAR - 1) * (hi - lo)
        if b is not None and (b < NEAR * hi if r.log else b - hi < width):
            beyond = f"only {100 * (b / hi - 1):.3g} %" if r.log else f"only {b - hi:.3g}"
            out.append(f"the tuned controller loses stability at {p} = {b:.6g}, {beyond} beyond the largest training value {hi:g}")
        if a is not None and (a > lo / NEAR if r.log else lo - a < width):
            out.append(f"the tuned controller loses stability at {p} = {a:.6g}, just below the smallest training value {lo:g}")
    return out


def _plant(row, rep) -> str:
    keys = [k for k in row if k not in (rep.margin, "damping_ratio", "natural_frequency", "stable")]
    return ", ".join(f"{k}={row[k]:g}" for k in keys) or "the base plant"


def summary(rep: MarginsReport | dict) -> str:
    """The report in a few lines, as `diffforce tune` prints it (a report, or one decoded from result.json)."""
    rep = read(rep)
    found = [r for r in rep.plants if r["stable"] is not None]
    name = rep.margin
    if found:
        worst = min(found, key=lambda r: r["damping_ratio"])
        lines = [f"stability of the tuned gains: {name} from {min(r[name] for r in found):.6g} to "
                 f"{max(r[name] for r in found):.6g} over the plants (stable below {rep.stable_below:g}); least damped: "
                 f"{_plant(worst, rep)}, damping ratio {worst['damping_ratio']:.3g}"]
    else:
        lines = ["stability of the tuned gains: unknown (no fixed point of the linearised loop found on any plant)"]
    if len(found) < len(rep.plants):
        lines.append(f"  no fixed point found on {len(rep.plants) - len(found)} of {len(rep.plants)} plants: "
                     "their stability is unknown")
    for p, r in rep.ranges.items():
        lo, hi = r.training
        if r.status != STABLE:
            lines.append(f"  {p}: {r.status} (training {lo:g}..{hi:g})")
            continue
        low, high = (v if isinstance(v, str) else f"{v:.6g} {r.unit}" for v in (open_end(r, "from"), open_end(r, "to")))
        lines.append(f"  stable on every plant for {p} from {low} to {high} (training {lo:g}..{hi:g} {r.unit})")
    return "\n".join(lines)
