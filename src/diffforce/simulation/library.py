"""The named scenarios of the seed (docs/spec.md §3), and a named scenario with the usual changes."""
import math

import jax.numpy as jnp

from diffforce.control.controllers import HybridGains, Model, StiffnessGains
from diffforce.control.signals import Reference, signal
from diffforce.physics import arms, contact as contact_lib, surfaces
from diffforce.simulation.scenario import Plant, Scenario, steps_for


def _slanted_start(u, v):
    return jnp.array([(u + v) / math.sqrt(2), (v - u) / math.sqrt(2)])


def _make(name, surface, gains, position, force, q0, duration=10.0, dt=1e-3, **static):
    plant = Plant(arms.arm(), surface, contact_lib.environment(1000.0))
    model = Model(plant.arm, plant.surface, plant.contact.k_e)
    gains = type(gains)(*(jnp.asarray(g, dtype=float) for g in gains))
    return Scenario(
        plant=plant, gains=gains, model=model, reference=Reference(position, force),
        q0=jnp.asarray(q0, dtype=float), dq0=jnp.zeros(2), dt=jnp.asarray(dt, dtype=float),
        steps=steps_for(duration, dt), name=name, **static,
    )


def stiffness_slanted(**static) -> Scenario:
    u_e = 3 / math.sqrt(2)
    return _make("stiffness_slanted", surfaces.plane(45.0, u_e), StiffnessGains(10.0, 10.0),
                 signal(offset=3.0), signal(offset=2.0), _slanted_start(u_e, 5.0), **static)


def hybrid_slanted(**static) -> Scenario:
    u_e = 3 / math.sqrt(2)
    return _make("hybrid_slanted", surfaces.plane(45.0, u_e), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(amplitude=1.0, omega=1.0), signal(rise=1.0, rate=1.0), _slanted_start(u_e, 0.0), **static)


def hybrid_wall(**static) -> Scenario:
    return _make("hybrid_wall", surfaces.wall(3.0), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(amplitude=1.0, omega=1.0), signal(rise=1.0, rate=1.0), [3.0, 0.0], **static)


def stiffness_ellipse(**static) -> Scenario:
    surface = surfaces.ellipse(2.0, 1.0)
    v_target = surface.h(surface.point(jnp.deg2rad(20.0)))[1]  # the point at phi_d = 20°
    return _make("stiffness_ellipse", surface, StiffnessGains(10.0, 10.0),
                 signal(offset=v_target), signal(offset=2.0), [2.0, 0.0], **static)


def hybrid_ellipse(**static) -> Scenario:
    return _make("hybrid_ellipse", surfaces.ellipse(2.0, 1.0), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(amplitude=0.5, omega=1.0), signal(rise=1.0, rate=1.0), [2.0, 0.0], **static)


SCENARIOS = {
    "stiffness_slanted": (stiffness_slanted, "Ex. 9.2-3, Fig. 9.2.7: stiffness control on the 45° plane, v_d = 3 m, f_d = 2 N"),
    "hybrid_slanted": (hybrid_slanted, "Ex. 9.3-1, Fig. 9.3.2: hybrid control on the 45° plane, v_d = sin t, f_d = 1 - e^-t"),
    "hybrid_wall": (hybrid_wall, "Sec. 9.3, Fig. 9.3.1: hybrid control on the wall q1 = 3, v_d = sin t, f_d = 1 - e^-t"),
    "stiffness_ellipse": (stiffness_ellipse, "Ex. 9.2-2 + Table 9.2.1: stiffness control on the ellipse, point at 20°, 2 N"),
    "hybrid_ellipse": (hybrid_ellipse, "Ex. 9.2-2 + Table 9.3.1: hybrid control on the ellipse, v_d = 0.5 sin t, f_d = 1 - e^-t"),
}


def scenario(name: str, duration: float | None = None, dt: float | None = None, **static) -> Scenario:
    """The named scenario of docs/spec.md §3.

    duration [s] and dt [s] change the horizon and the period (duration a whole multiple of dt;
    default 10 s and 1 ms); static options (integrator, control, delay, substeps, spring) as keywords.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    scn = SCENARIOS[name][0](**static)
    if dt is not None or duration is not None:
        dt = float(scn.dt) if dt is None else dt
        duration = scn.duration if duration is None else duration
        scn = scn.replace(dt=jnp.asarray(dt, float), steps=steps_for(duration, dt))
    return scn

