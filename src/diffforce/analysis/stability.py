"""Stability of the closed loop (docs/spec.md §11): equilibria, linearisations, poles and their derivatives.

The references are held at constant values (their values at the end of the horizon by default),
so a tracking scenario has an equilibrium; outputs say so. One-sided contact is piecewise smooth:
the linearisation is taken on the branch of the equilibrium, in contact.

- continuous control: x = (q, q̇), ẋ = F(x); A = ∂F/∂x at the equilibrium, stable when every
  eigenvalue has a negative real part (spectral abscissa < 0);
- sampled control (zero-order hold, `delay` periods): the one-period map of (q, q̇, the torques in
  the delay line); stable when every eigenvalue lies inside the unit circle (spectral radius < 1).

Equilibria come from a Newton solve of q̈(q, 0) = 0 (not from simulating to steady state), with
`jax.lax.custom_root`, so derivatives of the poles with respect to any parameter see the moving
equilibrium through the implicit function theorem.
"""
import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control.signals import Reference, signal
from diffforce.physics import surfaces
from diffforce.physics.vec import Vec2, solve2
from diffforce.simulation.parameters import vary
from diffforce.simulation.rollout import advance, controlled, inverse_mass, vector_field
from diffforce.simulation.scenario import Scenario

NEWTON_STEPS = 30


def held(scn: Scenario, at=None) -> Scenario:
    """The scenario with both references held constant at their values at time `at` (default: the
    end of the horizon)."""
    t = scn.dt * scn.steps if at is None else jnp.asarray(at, scn.dt.dtype)
    ref = scn.reference
    return scn.replace(reference=Reference(signal(offset=ref.position(t)), signal(offset=ref.force(t))))


def _guess(scn: Scenario) -> Vec2:
    """A start in contact: the model surface's point at v_d, pressed in by f_d/k_e along u."""
    v_d, f_d = scn.reference.position.offset, scn.reference.force.offset
    task = scn.model.task
    target = Vec2(task.normal_coordinate_at(v_d) + f_d / scn.plant.contact.k_e, v_d)
    q = Vec2.of(scn.q0)
    for _ in range(10):  # Newton on h(p(q)) = target from the start (exactly linear for a Cartesian arm on a plane)
        q = q + solve2(surfaces.jacobian(task, q), target - task.h(q))
    return q


def _acceleration(scn: Scenario):
    field = vector_field(scn, None, inverse_mass(scn))
    t = scn.dt * scn.steps
    zero = Vec2(jnp.zeros((), scn.dt.dtype), jnp.zeros((), scn.dt.dtype))
    return lambda q: field(t, Vec2.of(q), zero)[1].array()


def equilibrium(scn: Scenario) -> Array:
    """(2,) joint positions q* [m] where the held closed loop rests (q̈ = 0 at q̇ = 0)."""
    accel = _acceleration(scn)

    def solve(f, q):
        def step(q, _):
            return q - jnp.linalg.solve(jax.jacfwd(f)(q), f(q)), None
        return jax.lax.scan(step, q, length=NEWTON_STEPS)[0]

    tangent_solve = lambda g, y: jnp.linalg.solve(jax.jacfwd(g)(y), y)
    return jax.lax.custom_root(accel, _guess(scn).array(), solve, tangent_solve)


def continuous_matrix(scn: Scenario) -> Array:
    """(4, 4) A = ∂F/∂x of the held, continuously controlled loop at its equilibrium, x = (q, q̇)."""
    q_star = equilibrium(scn)
    field = vector_field(scn, None, inverse_mass(scn))
    t = scn.dt * scn.steps

    def F(x):
        dq, ddq = field(t, Vec2(x[0], x[1]), Vec2(x[2], x[3]))
        return jnp.stack([dq[0], dq[1], ddq[0], ddq[1]])
    return jax.jacfwd(F)(jnp.concatenate([q_star, jnp.zeros(2, q_star.dtype)]))


def sampled_matrix(scn: Scenario) -> Array:
    """(4 + 2d, 4 + 2d) Jacobian of the one-period map of (q, q̇, delay line) at its fixed point."""
    q_star = equilibrium(scn)
    t = scn.dt * scn.steps
    inv_mass = inverse_mass(scn)
    d = scn.delay

    def period(z):
        q, dq = Vec2(z[0], z[1]), Vec2(z[2], z[3])
        tau = controlled(scn, t, q, dq)[0]
        line = [Vec2(z[4 + 2 * i], z[5 + 2 * i]) for i in range(d)]
        applied = line[0] if d else tau
        q, dq = advance(scn, t, q, dq, applied, inv_mass)
        line = [*line[1:], tau] if d else []
        return jnp.stack([q[0], q[1], dq[0], dq[1], *[c for v in line for c in v]])

    zero = jnp.zeros(2, q_star.dtype)
    tau_star = controlled(scn, t, Vec2.of(q_star), Vec2.of(zero))[0].array()
    return jax.jacfwd(period)(jnp.concatenate([q_star, zero, *([tau_star] * d)]))


def poles(scn: Scenario) -> Array:
    """Eigenvalues of the held loop's linearisation: of A (continuous) or of the one-period map (sampled)."""
    scn = held(scn)
    matrix = sampled_matrix(scn) if scn.control == "sampled" else continuous_matrix(scn)
    return jnp.linalg.eigvals(matrix)


class MarginKind(NamedTuple):
    """What a margin measures: its column name, the level where stability changes, its axis label."""

    name: str
    level: float
    label: str


MARGIN_KINDS = {"continuous": MarginKind("spectral_abscissa", 0.0, "max Re s [1/s]"),
                "sampled": MarginKind("spectral_radius", 1.0, "max |z| [-]")}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Margin:
    """The dominant pole's verdict on stability (docs/spec.md §11).

    value: the spectral abscissa max Re λ [1/s] of continuous control (stable below 0), or the
    spectral radius max |λ| of sampled control (stable below 1): `kind` says which. The natural
    frequency [rad/s] and damping ratio of the dominant pole, for sampled control from its
    continuous equivalent s = ln(λ)/dt. Arrays of any shape (one per plant of a curve)."""

    value: Array
    damping_ratio: Array
    natural_frequency: Array
    control: str = dataclasses.field(metadata=dict(static=True))

    @property
    def kind(self) -> MarginKind:
        return MARGIN_KINDS[self.control]

    @property
    def stable(self) -> Array:
        return self.value < self.kind.level

    def columns(self, prefix: str = "", suffix: str = "") -> dict:
        """{name: values} with the margin under its kind's name (spectral_abscissa or _radius)."""
        names = (self.kind.name, "damping_ratio", "natural_frequency")
        return {f"{prefix}{n}{suffix}": np.asarray(v) for n, v in zip(names, (self.value, self.damping_ratio, self.natural_frequency))}


def margin(scn: Scenario, eigenvalues: Array | None = None) -> Margin:
    """The dominant pole and the stability margin of the held loop (`Margin`)."""
    lam = poles(scn) if eigenvalues is None else eigenvalues
    if scn.control == "sampled":
        i = jnp.argmax(jnp.abs(lam))
        s = jnp.log(lam[i]) / scn.dt
        value = jnp.abs(lam[i])
    else:
        i = jnp.argmax(jnp.real(lam))
        s = lam[i]
        value = jnp.real(lam[i])
    wn = jnp.abs(s)
    return Margin(value, -jnp.real(s) / jnp.where(wn > 0, wn, 1.0), wn, scn.control)


# ---------------------------------------------------------------------------------------------
# Poles and margins over a range of plant stiffness

@dataclasses.dataclass(frozen=True)
class StabilityCurve:
    """Poles and margins of a scenario's closed loop against the plant's k_e (`stability_curve`).

    k_e: (n,) plant stiffnesses [N/m]; margin: their `Margin`s ((n,) arrays); derivative: the
    margin's derivatives d/dk_e, as a `Margin` of (n,) arrays; poles: (n, n_states) complex;
    boundaries: the k_e where stability is lost or regained; scenario and model: what was varied, and by
    which rule (`vary`)."""

    scenario: Scenario
    model: str
    k_e: np.ndarray
    margin: Margin
    derivative: Margin
    poles: np.ndarray
    boundaries: list

    def tables(self) -> tuple[dict, dict]:
        """(poles: one row per pole and k_e, margins: one row per k_e) as columns."""
        lam = self.poles
        poles_table = {"k_e": np.repeat(self.k_e, lam.shape[1]), "re": lam.real.ravel(), "im": lam.imag.ravel()}
        return poles_table, {"k_e": self.k_e, **self.margin.columns(), **self.derivative.columns("d_", "_dke")}


def stability_curve(scn: Scenario, k_e, model: str = "fixed") -> StabilityCurve:
    """Poles, margin, dominant pole and the margin's derivatives d/dk_e for each plant k_e [N/m],
    varied by the rule of `vary` (model "fixed": the controller keeps its own k_e)."""
    def at(ke):
        s = vary(scn, {"k_e": ke}, model)
        return margin(s), poles(s)

    def with_derivative(ke):
        (m, lam), (dm, _) = jax.jvp(at, (ke,), (jnp.ones_like(ke),))
        return m, dm, lam

    m, dm, lam = jax.jit(jax.vmap(with_derivative))(jnp.asarray(k_e, float))
    m, dm = jax.tree.map(np.asarray, m), jax.tree.map(np.asarray, dm)
    k_e = np.asarray(k_e, float)
    return StabilityCurve(scn, model, k_e, m, dm, np.asarray(lam), boundaries(k_e, m))


def boundaries(k_e: np.ndarray, m: Margin) -> list[float]:
    """k_e at which stability is lost or regained: where the margin crosses its level (0 for the
    abscissa, 1 for the radius), interpolated linearly in log k_e between grid points."""
    g, k = m.value - m.kind.level, np.log(k_e)
    out = []
    for i in np.flatnonzero(np.sign(g[1:]) != np.sign(g[:-1])):
        out.append(float(np.exp(k[i] - g[i] * (k[i + 1] - k[i]) / (g[i + 1] - g[i]))))
    return out
