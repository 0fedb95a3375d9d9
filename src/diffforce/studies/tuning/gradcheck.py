"""Is the gradient a useful slope here? The exact gradient against central differences of the same
loss, at several step sizes, along chosen directions.

A loss that is smooth at the scale of a step has central differences that converge as the step
shrinks, to the gradient's slope. One that jumps, or that varies faster than the steps resolve
(a tool bouncing on a stiff surface, a switch in the loop), has differences that do not settle, or
settle to another slope: there the exact gradient of each smooth piece says nothing about the
loss a step away, and a line search along it fails. `check` says, for each direction, which steps
are resolved (the difference at that step agrees with the next smaller one) and whether the
gradient agrees with the differences at a resolved step.
"""
from collections.abc import Callable, Sequence

import numpy as np

from diffforce.studies import records

STEPS = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)  # in the decision variables (log-gains: relative changes)
RTOL = 0.01  # agreement of two slopes, relative to the larger


class DirectionCheck(records.Record, frozen=True):
    """One direction's slopes: the gradient's (g·u) and the central differences
    (J(x + h u) − J(x − h u)) / 2h at each step h; `resolved`: the steps whose difference agrees
    with the next smaller step's; `agrees_at`: the largest resolved step at which the gradient's
    slope agrees with the difference (None: at none)."""

    direction: str  # a gain's name, "random k" or "search direction"
    gradient: float
    differences: list[float]
    resolved: list[float]
    agrees_at: float | None
    steps: list[float]

    @property
    def smooth(self) -> bool:
        return self.agrees_at is not None

    def verdict(self) -> str:
        if self.smooth:
            return f"smooth: the gradient agrees with central differences at h = {self.agrees_at:g}"
        if self.resolved:
            return (f"the differences settle at h = {self.resolved[-1]:g} to {self.differences_at(self.resolved[-1]):+.4g} "
                    f"but the gradient says {self.gradient:+.4g}")
        return (f"not smooth at any step tried (h = {min(self.steps):g} to {max(self.steps):g}): the differences "
                f"{', '.join(f'{d:+.3g}' for d in self.differences)} do not settle; the gradient says {self.gradient:+.4g}")

    def differences_at(self, h: float) -> float:
        return self.differences[self.steps.index(h)]


class GradientCheck(records.Record, frozen=True):
    """The check at one point: the loss there, the gradient's norm, the rule, every direction."""

    loss: float
    gradient_norm: float
    rtol: float
    steps: list[float]
    directions: list[DirectionCheck]
    loss_calls: int

    @property
    def rough(self) -> list[DirectionCheck]:
        return [d for d in self.directions if not d.smooth]

    def summary(self) -> str:
        if not self.rough:
            return f"the gradient agrees with central differences to {self.rtol:.0%} along every direction checked"
        return "; ".join(f"{d.direction}: {d.verdict()}" for d in self.rough)


def _agree(a: float, b: float, rtol: float, atol: float) -> bool:
    return abs(a - b) <= rtol * max(abs(a), abs(b)) + atol


def directions_of(names: Sequence[str], random: int = 0, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """(label, unit vector) along each decision variable, then `random` unit directions."""
    n = len(names)
    out = [(name, np.eye(n)[i]) for i, name in enumerate(names)]
    rng = np.random.default_rng(seed)
    for k in range(random):
        u = rng.standard_normal(n)
        out.append((f"random {k + 1}", u / np.linalg.norm(u)))
    return out


def check(value: Callable[[np.ndarray], float], x, gradient, directions: list[tuple[str, np.ndarray]],
          steps: Sequence[float] = STEPS, rtol: float = RTOL, f0: float | None = None) -> GradientCheck:
    """The gradient at x against central differences of `value` (2 calls per step and direction).

    A direction whose slope is below 1e-6 of the gradient's norm, by both, agrees whatever its
    digits (`atol`); differences of a resolved step differ from the next smaller by at most rtol.
    f0: the loss at x where known (one call fewer)."""
    x, gradient = np.asarray(x, float), np.asarray(gradient, float)
    steps = sorted((float(h) for h in steps), reverse=True)
    norm = float(np.linalg.norm(gradient))
    atol = 1e-6 * norm
    out, calls = [], int(f0 is None)
    f0 = float(value(x)) if f0 is None else float(f0)
    for label, u in directions:
        slope = float(gradient @ u)
        diffs = []
        for h in steps:
            diffs.append((float(value(x + h * u)) - float(value(x - h * u))) / (2 * h))
            calls += 2
        resolved = [h for h, d, d_next in zip(steps, diffs, diffs[1:]) if np.isfinite(d) and _agree(d, d_next, rtol, atol)]
        agrees = [h for h in resolved if _agree(slope, diffs[steps.index(h)], rtol, atol)]
        out.append(DirectionCheck(direction=label, gradient=slope, differences=diffs, resolved=resolved,
                                  agrees_at=agrees[0] if agrees else None, steps=list(steps)))
    return GradientCheck(loss=f0, gradient_norm=norm, rtol=rtol, steps=list(steps), directions=out, loss_calls=calls)
