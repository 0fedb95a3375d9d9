"""Scenarios with real robots (docs/spec.md §12.5): the Franka Emika Panda (7 joints, torque control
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
- `panda_wipe_table`: operational-space hybrid control, the tip on the table tracing a 10 cm-radius
  circle at 0.25 Hz while pressing with 5 N.
- `panda_wipe_impedance`: the same circle and force under the press's Cartesian impedance and PI
  force loop (what the Panda's example controllers ship; the robust tuning task of §12.7).
- `ur5_push_wall`: admittance at 500 Hz around the UR5's joint servo, pushing a wall 4 cm ahead of
  the tip (its normal -x) with 20 N.
"""
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from diffforce.control import operational
from diffforce.control.controllers import Model
from diffforce.control.operational import SpatialReference
from diffforce.control.signals import signal
from diffforce.physics import contact as contact_lib, solids, spatial, urdf
from diffforce.physics.plant import Plant
from diffforce.simulation.scenario import Scenario, steps_for
from diffforce.simulation import catalog

PANDA_READY = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
UR5_READY = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)
TOOL_LENGTH = 0.10  # [m] the probe along the flange's z axis
ARMATURE = 0.1  # [kg m²] reflected rotor inertia per joint (MuJoCo Menagerie's Panda and UR5e use 0.1)
K_E = 2e4  # [N/m] the surfaces' stiffness
CLEARANCE = 0.05  # [m] the table below the tip at the ready pose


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


def _tip(arm, q):
    return spatial.tool_pose(arm, jnp.asarray(q, float))


_TABLE_FRAME = np.eye(3)  # t1 = x, t2 = y, n = z


def _reference(arm, q_ready, frame, position=None, lateral=None, height=None, force=None) -> SpatialReference:
    R, x = _tip(arm, q_ready)
    zero = signal(0.0)
    return SpatialReference(position or zero, lateral or zero, height or zero, force or zero, x,
                            jnp.asarray(frame, float), R, jnp.asarray(q_ready, float))


def _scenario(name, arm, surface, gains, reference, q0, duration, dt, **static) -> Scenario:
    """A robot scenario; its controller sampled at the arm's rate (zero-order hold) unless told."""
    static.setdefault("control", "sampled")
    plant = Plant(arm, surface, contact_lib.environment(K_E))
    gains = as_arrays(gains)
    q0 = jnp.asarray(q0, float)
    return Scenario(plant=plant, gains=gains, model=Model(*plant), reference=reference, q0=q0, dq0=jnp.zeros_like(q0),
                    dt=jnp.asarray(dt, float), steps=steps_for(duration, dt), name=name, **static)


def as_arrays(gains):
    """Gains given as numbers or tuples (the module's defaults: no JAX arrays at import), as arrays."""
    return type(gains)(*(jnp.asarray(g, float) for g in gains))


def _table_below(arm, q_ready, clearance=CLEARANCE):
    _, x = _tip(arm, q_ready)
    return solids.table(float(x[2]) - arm.tip_radius - clearance)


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


# Franka's joint impedance example gains, and a stiffer set for the UR5's heavier links
PANDA_JOINT_PD = operational.JointPDGains(kp=(600.0, 600.0, 600.0, 600.0, 250.0, 150.0, 50.0),
                                          kd=(50.0, 50.0, 50.0, 50.0, 30.0, 25.0, 15.0))
UR5_JOINT_PD = operational.JointPDGains(kp=(1500.0, 1500.0, 1000.0, 200.0, 200.0, 100.0),
                                        kd=(100.0, 100.0, 80.0, 20.0, 20.0, 10.0))
_OFF_READY = 0.2  # [rad] the hold scenarios start this far from the ready pose on joints 1, 2 and 4


def _hold(name, arm, ready, gains, dt, off=_OFF_READY, **static):
    q0 = np.asarray(ready) + off * np.isin(np.arange(len(ready)), (0, 1, 3))
    return _scenario(name, arm, _table_below(arm, ready), gains, _reference(arm, ready, _TABLE_FRAME), q0, 2.0, dt, **static)


def _touch(name, arm, ready, gains, dt, **static):
    table = _table_below(arm, ready)
    ref = _reference(arm, ready, _TABLE_FRAME)
    below = pose_for(arm, ready, ref, table, -0.02)
    return _scenario(name, arm, table, gains, ref._replace(posture=below), ready, 2.0, dt, **static)


def panda_hold(**static) -> Scenario:
    return _hold("panda_hold", panda(), PANDA_READY, PANDA_JOINT_PD, 1e-3, **static)


def ur5_hold(**static) -> Scenario:
    return _hold("ur5_hold", ur5(), UR5_READY, UR5_JOINT_PD, 2e-3, off=-_OFF_READY, **static)  # + would dip into the table


def panda_touch_table(**static) -> Scenario:
    return _touch("panda_touch_table", panda(), PANDA_READY, PANDA_JOINT_PD, 1e-3, **static)


def ur5_touch_table(**static) -> Scenario:
    return _touch("ur5_touch_table", ur5(), UR5_READY, UR5_JOINT_PD, 2e-3, **static)


PANDA_IMPEDANCE = operational.ImpedanceGains(k_t=(800.0, 800.0, 400.0), k_r=(40.0, 40.0, 40.0), zeta_t=1.0, zeta_r=1.0,
                                             k_null=5.0, d_null=2.0, kf_p=0.5, kf_i=10.0)


def panda_press_table(**static) -> Scenario:
    arm = panda()
    table = _table_below(arm, PANDA_READY)
    ref = _reference(arm, PANDA_READY, _TABLE_FRAME, height=signal(CLEARANCE, rise=-CLEARANCE, rate=6.0),
                     force=signal(rise=10.0, rate=6.0))
    return _scenario("panda_press_table", arm, table, PANDA_IMPEDANCE, ref, PANDA_READY, 3.0, 1e-3, **static)


# the press's impedance with the tool shaped to 6 kg on every axis (the ready pose's own Λ: 5.1-12.9
# kg) and 0.25 kg m² in rotation (0.09-0.67): one response along every axis, whatever the pose
PANDA_SHAPED = operational.ShapedImpedanceGains(*PANDA_IMPEDANCE, m_t=(6.0, 6.0, 6.0), m_r=(0.25, 0.25, 0.25))


def panda_press_shaped(**static) -> Scenario:
    return panda_press_table(**static).replace(name="panda_press_shaped", gains=as_arrays(PANDA_SHAPED))


PANDA_HYBRID = operational.OperationalHybridGains(kTp=400.0, kTv=40.0, kRp=400.0, kRv=40.0, kNp=400.0, kNi=0.0, kNv=40.0,
                                                  k_null=5.0, d_null=2.0)
WIPE_RADIUS = 0.10  # [m]
WIPE_HZ = 0.25


def _wipe(name, gains, height=None, **static) -> Scenario:
    arm = panda()
    table = _table_below(arm, PANDA_READY, clearance=0.0)  # the tip starts on the table
    w = 2 * math.pi * WIPE_HZ
    ref = _reference(arm, PANDA_READY, _TABLE_FRAME,
                     position=signal(-WIPE_RADIUS, amplitude=WIPE_RADIUS, omega=w, phase=math.pi / 2),  # r (cos ωt - 1)
                     lateral=signal(0.0, amplitude=WIPE_RADIUS, omega=w), height=height, force=signal(rise=5.0, rate=5.0))
    return _scenario(name, arm, table, gains, ref, PANDA_READY, 8.0, 1e-3, **static)


def panda_wipe_table(**static) -> Scenario:
    return _wipe("panda_wipe_table", PANDA_HYBRID, **static)


WIPE_SET_POINT = -0.02  # [m] h_d of the impedance wipe: inside the model's table


def panda_wipe_impedance(**static) -> Scenario:
    # The force integral does not wind up off the table, so the set point must reach a table lower than the
    # model's: with h_d = 0 and a table 1 cm lower the tip hovers above it for good (measured); the
    # integral takes out the set point's extra push once in contact.
    return _wipe("panda_wipe_impedance", PANDA_IMPEDANCE, height=signal(WIPE_SET_POINT), **static)


UR5_ADMITTANCE = operational.AdmittanceGains(m_a=5.0, d_a=400.0, k_a=0.0, w_i=60.0)
WALL_GAP = 0.04  # [m]


def ur5_push_wall(**static) -> Scenario:
    arm = ur5()
    _, x = _tip(arm, UR5_READY)
    wall = solids.plane(x + jnp.array([WALL_GAP + arm.tip_radius, 0.0, 0.0]), (-1.0, 0.0, 0.0))
    frame = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])  # t1 = y, t2 = z, n = -x
    ref = _reference(arm, UR5_READY, frame, height=signal(0.0), force=signal(rise=20.0, rate=4.0))
    static.setdefault("substeps", 2)
    return _scenario("ur5_push_wall", arm, wall, UR5_ADMITTANCE, ref, UR5_READY, 4.0, 2e-3, **static)


SCENARIOS = {name: (globals()[name], source) for name, source in catalog.ROBOTS.items()}
