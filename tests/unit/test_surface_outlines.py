"""Every surface type through the robot figure of `reproduce` (issue 50, class 2): the drawn patch
lies on the surface where the tool's path is, for a table as before and for a sphere or a cylinder
(which have no plane's normal or offset), against their closed-form geometry."""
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
    table = reproduce.robot_drawing(scn, traj)["surface"].reshape(-1, 3)
    np.testing.assert_allclose(table[:, 2], float(scn.plant.surface.offset), atol=1e-12)  # in the table's plane
    centre = jnp.asarray(below)
    for solid, distance in ((solids.Sphere(centre, jnp.asarray(0.25)), lambda p: np.linalg.norm(p - below, axis=1)),
                            (solids.Cylinder(centre, jnp.asarray([1.0, 0.0, 0.0]), jnp.asarray(0.25)),
                             lambda p: np.linalg.norm((p - below)[:, 1:], axis=1))):
        patch = reproduce.robot_drawing(scn.replace(plant=scn.plant._replace(surface=solid)), traj)["surface"]
        points = patch.reshape(-1, 3)
        np.testing.assert_allclose(distance(points), 0.25, rtol=1e-12)  # on the solid: its radius from centre or axis
        middle = patch[patch.shape[0] // 2, patch.shape[1] // 2]
        np.testing.assert_allclose(middle, below + [0.0, 0.0, 0.25], atol=1e-9)  # centred straight below the path
        assert np.ptp(points[:, 2]) > 0.05  # curved, not a flat plate
