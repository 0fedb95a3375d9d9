"""Scenarios with real robots (docs/spec.md §12.5), shipped as scenario files (src/diffforce/scenarios/,
docs/scenarios.md): the Franka Emika Panda (7 joints, torque control
at 1 kHz) and the Universal Robots UR5 (6 joints, a position interface at 500 Hz), from the URDFs
of example-robot-data, each with a 0.10 m probe on its flange, above a table or beside a wall.

- `panda_hold`, `ur5_hold`: joint PD with gravity compensation, from a pose 0.2 rad off the ready
  pose (Panda +0.2, UR5 −0.2 rad on joints 1, 2, 4) back to it (free motion).
- `panda_touch_table`, `ur5_touch_table`: the same law, its set point the pose that puts the tip
  2 cm below the table: the arm comes down and rests on the table (contact without force control).
- `panda_press_table`: Cartesian impedance with a PI force loop, from 5 cm above the table to a
  10 N press.
- `panda_press_shaped`: the same press and gains with inertia shaping: the tool answers as 6 kg
  and 0.25 kg m² on every task axis (it feeds the measured contact force back).
- `panda_press_stiff`: the press on a stiff table, k_e = 5·10⁵ N/m (wood or steel under a probe:
  10⁵–10⁶), its force loop integral only (the press's proportional gain rings on it).
- `panda_wipe_table`: operational-space hybrid control, the tip on the table tracing a 10 cm-radius
  circle at 0.25 Hz while pressing with 5 N.
- `panda_wipe_friction`: the same wipe on a table with Coulomb friction μ = 0.3: the tangent loop
  pushes against μ f_n while the tip slides.
- `panda_wipe_impedance`: the same circle and force under the press's Cartesian impedance and PI
  force loop (what the Panda's example controllers ship; the robust tuning task of §12.7).
- `ur5_push_wall`: admittance at 500 Hz around the UR5's joint servo, pushing a wall 4 cm ahead of
  the tip (its normal -x) with 20 N.
"""
import functools
import math

import jax
import jax.numpy as jnp

from diffforce.control import operational
from diffforce.control.operational import SpatialReference
from diffforce.physics import contact as contact_lib
from diffforce.physics import spatial, urdf
from diffforce.physics.plant import Plant
from diffforce.simulation import catalog
from diffforce.simulation.scenario import Scenario

PANDA_READY = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
UR5_READY = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
TOOL_LENGTH = 0.10  # [m] the probe along the flange's z axis
ARMATURE = 0.1  # [kg m²] reflected rotor inertia per joint (MuJoCo Menagerie's Panda and UR5e use 0.1)
K_E = 2e4  # [N/m] the surfaces' stiffness


def available() -> bool:
    """Whether the robot descriptions (the extra `robots`: example-robot-data) are installed."""
    from importlib.metadata import PackageNotFoundError, distribution
    try:
        distribution("example-robot-data")
    except PackageNotFoundError:
        return False
    return True


@functools.cache
def panda() -> spatial.SpatialArm:
    """The Panda from example-robot-data, chain to the flange panda_link8; the hand and the fingers
    (locked closed) lumped into link 7."""
    return urdf.load(urdf.robot_description("panda_description/urdf/panda.urdf"), end_link="panda_link8",
                     tool_length=TOOL_LENGTH, armature=ARMATURE)


@functools.cache
def ur5() -> spatial.SpatialArm:
    """The UR5 from example-robot-data, chain to the flange tool0."""
    return urdf.load(urdf.robot_description("ur_description/urdf/ur5_robot.urdf"), end_link="tool0",
                     tool_length=TOOL_LENGTH, armature=ARMATURE)


def as_arrays(gains):
    """Gains given as numbers or tuples (the module's defaults: no JAX arrays at import), as arrays."""
    return type(gains)(*(jnp.asarray(g, float) for g in gains))


def pose_for(arm, q_start, reference: SpatialReference, surface, height: float, iterations: int = 100) -> jnp.ndarray:
    """Joint positions that put the tip `height` above the surface over the reference's origin, with
    the reference's orientation: damped least-squares IK from q_start."""
    model = Plant(arm, surface, contact_lib.environment(K_E))
    target = operational.task_point(model, reference, 0.0, 0.0, height)
    step = jax.jit(lambda q: operational._ik_step(model, reference, q, target))
    q = jnp.asarray(q_start, float)
    for _ in range(iterations):
        q = step(q)
    return q


# Franka's joint impedance example gains, and a stiffer set for the UR5's heavier links (as the
# shipped files have them; tests and studies reuse them)
PANDA_JOINT_PD = operational.JointPDGains(kp=(600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0),
                                          kd=(50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0))
UR5_JOINT_PD = operational.JointPDGains(kp=(1500.0, 1500.0, 1000.0, 200.0, 200.0, 100.0),
                                        kd=(100.0, 100.0, 80.0, 20.0, 20.0, 10.0))
PANDA_IMPEDANCE = operational.ImpedanceGains(k_t=(800.0, 800.0, 400.0), k_r=(40.0, 40.0, 40.0), zeta_t=1.0, zeta_r=1.0,
                                             k_null=5.0, d_null=2.0, kf_p=0.5, kf_i=10.0)


def shipped(name: str, **static) -> Scenario:
    """A built-in robot scenario: its file in src/diffforce/scenarios/, read as any scenario file."""
    from diffforce.simulation import scenario_file
    return scenario_file.load(scenario_file.shipped(name), **static)


def _builder(name: str):
    def build(**static) -> Scenario:
        return shipped(name, **static)
    build.__name__ = build.__qualname__ = name
    return build


SCENARIOS = {name: (_builder(name), source) for name, source in catalog.ROBOTS.items()}
