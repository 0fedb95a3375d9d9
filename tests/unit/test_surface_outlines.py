"""Every surface type through the robot figure of `reproduce` (issue 50, class 2): the drawn patch
is the surface's tangent plane where the tool's path is, for a table as before and for a sphere or
a cylinder (which have no plane's normal or offset), against their closed-form geometry."""
import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce.cli import reproduce
from diffforce.physics import solids
from diffforce.simulation import robots


@pytest.mark.slow
@pytest.mark.skipif(not robots.available(), reason="needs example-robot-data")
def test_every_surface_gets_its_tangent_patch():
    df.configure()
    scn = df.scenario("panda_press_table", duration=0.01)
    traj = df.simulate(scn)
    centre = np.stack([np.asarray(traj[c]) for c in "xyz"], 1).mean(axis=0)
    below = centre - np.array([0.0, 0.0, 0.3])
    table = reproduce.robot_drawing(scn, traj)["surface"]
    np.testing.assert_allclose(table[:, 2], float(scn.plant.surface.offset), atol=1e-12)  # in the table's plane
    for solid in (solids.Sphere(jnp.asarray(below), jnp.asarray(0.25)),
                  solids.Cylinder(jnp.asarray(below), jnp.asarray([1.0, 0.0, 0.0]), jnp.asarray(0.25))):
        corners = reproduce.robot_drawing(scn.replace(plant=scn.plant._replace(surface=solid)), traj)["surface"]
        touch = corners.mean(axis=0)  # the patch touches the solid straight below the path: (x, y, z - 0.05)
        np.testing.assert_allclose(touch, below + [0.0, 0.0, 0.25], atol=1e-9)
        np.testing.assert_allclose((corners - touch) @ [0.0, 0.0, 1.0], 0.0, atol=1e-12)  # tangent: horizontal there
