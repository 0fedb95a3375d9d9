"""The plant: an arm, a surface and the spring environment; and a surface seen from the joints,
task coordinates x = h(p(q)) of the arm's end effector p(q).

Surfaces live in the plane of the end effector (surfaces.py); `Attached` composes one with an
arm's forward kinematics, so that J = ∂x/∂q and J̇q̇ come from autodiff of the composition
(surfaces.jacobian and friends accept it wherever they accept a surface). For the Cartesian arm
p(q) = q and nothing changes.
"""
from typing import NamedTuple

from jax import Array

from diffforce.physics.arms import Arm
from diffforce.physics.contact import Contact
from diffforce.physics.surfaces import Surface


class Attached(NamedTuple):
    """`surface` as a function of the joint positions of `arm`."""

    surface: Surface
    arm: Arm

    def h(self, q) -> Array:
        """Task coordinates (u, v) [m] of the end effector at joint positions q."""
        return self.surface.h(self.arm.tip(q))

    def depth(self, q) -> Array:
        """Signed normal distance of the end effector to the surface [m]; + inside the environment."""
        return self.surface.depth(self.arm.tip(q))

    def valid(self, q) -> Array:
        """Whether the surface's task coordinates are valid at the end effector."""
        return self.surface.valid(self.arm.tip(q))

    def normal_coordinate_at(self, v) -> Array:
        """u of the surface point whose tangent coordinate is v [m] (a property of the surface alone)."""
        return self.surface.normal_coordinate_at(v)


class Plant(NamedTuple):
    """The true system: arm, surface and spring environment. The controller's model
    (control/controllers.py) has the same shape: what the controller believes of each."""

    arm: Arm
    surface: Surface
    contact: Contact

    @property
    def task(self) -> Attached:
        """The surface seen from the arm's joints: x = h(p(q))."""
        return Attached(self.surface, self.arm)
