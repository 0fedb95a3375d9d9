"""The named scenarios (docs/spec.md §3): the seed's, on its Cartesian arm, and the same tasks for the
revolute two-link arm (§10); and a named scenario with the usual changes."""
import math

import jax.numpy as jnp

from diffforce.control.controllers import HybridGains, Model, StiffnessGains
from diffforce.control.signals import Reference, signal
from diffforce.errors import InputError
from diffforce.physics import arms, surfaces
from diffforce.physics import contact as contact_lib
from diffforce.simulation import catalog, robots, scenario_file
from diffforce.simulation.scenario import Plant, Scenario, steps_for


def _slanted_start(u, v):
    return jnp.array([(u + v) / math.sqrt(2), (v - u) / math.sqrt(2)])


def _make(name, surface, gains, position, force, q0, duration=10.0, dt=1e-3, arm=None, **static):
    plant = Plant(arms.arm() if arm is None else arm, surface, contact_lib.environment(1000.0))
    model = Model(*plant)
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


# ---------------------------------------------------------------------------------------------
# The revolute two-link arm of docs/spec.md §10 (1 kg, 1 m links, base at the origin, reach 2 m),
# against surfaces placed well inside its workspace; starts and desired paths keep |sin q2| >= 0.5.

def _revolute_start(point):
    """Joint angles (elbow with q2 > 0) that put the end effector at point = (x, y) [m]."""
    return arms.inverse_kinematics(arms.revolute_arm(), point)


def _revolute_plane():
    return surfaces.plane(45.0, 1 / math.sqrt(2))  # the 45° line through (1, 0)


def revolute_stiffness_slanted(**static) -> Scenario:
    u_e = 1 / math.sqrt(2)
    return _make("revolute_stiffness_slanted", _revolute_plane(), StiffnessGains(10.0, 10.0), signal(offset=1.1),
                 signal(offset=2.0), _revolute_start(_slanted_start(u_e, 0.7)), arm=arms.revolute_arm(), **static)


def revolute_hybrid_slanted(**static) -> Scenario:
    u_e = 1 / math.sqrt(2)
    return _make("revolute_hybrid_slanted", _revolute_plane(), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(offset=1.0, amplitude=0.5, omega=1.0), signal(rise=1.0, rate=1.0),
                 _revolute_start(_slanted_start(u_e, 1.0)), arm=arms.revolute_arm(), **static)


def revolute_hybrid_wall(**static) -> Scenario:
    return _make("revolute_hybrid_wall", surfaces.wall(1.2), HybridGains(10.0, 10.0, 10.0, 10.0),
                 signal(offset=0.3, amplitude=1.0, omega=1.0), signal(rise=1.0, rate=1.0),
                 _revolute_start(jnp.array([1.2, 0.3])), arm=arms.revolute_arm(), **static)


def revolute_stiffness_ellipse(**static) -> Scenario:
    surface = surfaces.ellipse(1.5, 0.75)  # the seed's ellipse scaled by 3/4
    v_target = surface.h(surface.point(jnp.deg2rad(20.0)))[1]  # the point at phi_d = 20°
    return _make("revolute_stiffness_ellipse", surface, StiffnessGains(10.0, 10.0), signal(offset=v_target),
                 signal(offset=2.0), _revolute_start(jnp.array([1.5, 0.0])), arm=arms.revolute_arm(), **static)


SCENARIOS = {name: (globals()[name], source) for name, source in catalog.PLANAR.items()}
SCENARIOS |= robots.SCENARIOS  # the Panda and the UR5 from URDF (docs/spec.md §12.5)


def scenario(name: str, duration: float | None = None, dt: float | None = None, **static) -> Scenario:
    """The named scenario of docs/spec.md §3, or a scenario file: a name ending in .toml is a path
    (docs/scenarios.md).

    duration [s] and dt [s] change the horizon and the period (duration a whole multiple of dt;
    default 10 s and 1 ms); static options (integrator, control, delay, substeps, spring) as keywords.
    """
    if scenario_file.is_file_name(name):
        scn = scenario_file.load(name, **static)
    elif name not in SCENARIOS:
        raise InputError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}, or a path to a .toml scenario file")
    else:
        scn = SCENARIOS[name][0](**static)
    if dt is not None or duration is not None:
        dt = float(scn.dt) if dt is None else dt
        duration = scn.duration if duration is None else duration
        scn = scn.replace(dt=jnp.asarray(dt, float), steps=steps_for(duration, dt))
    return scn

