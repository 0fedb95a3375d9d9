"""The robots of example-robot-data the spatial tests load (file, end link), and random states of an
arm within its joint limits: shared by tests/unit/physics/test_spatial.py and
tests/reference/pinocchio/test_spatial_pinocchio.py."""
import math

import numpy as np

ROBOTS = {  # example-robot-data file, end link
    "panda": ("panda_description/urdf/panda.urdf", "panda_link8"),  # the flange; the hand hangs from it
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "tool0"),
    "kinova": ("kinova_description/robots/kinova.urdf", "j2s6s200_end_effector"),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", "tool0"),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", "tool0"),
}


def random_states(arm, n=20, seed=0):
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(arm.lower), arm.lower, -math.pi)
    hi = np.where(np.isfinite(arm.upper), arm.upper, math.pi)
    for _ in range(n):
        yield (rng.uniform(lo, hi), rng.normal(size=arm.dof), rng.normal(size=arm.dof), 10 * rng.normal(size=arm.dof))
