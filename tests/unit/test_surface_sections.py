"""Every solid's drawn section (issue 50, class 2): the trace of a table, a wall, a slanted plane, a
sphere and a cylinder (across or along the drawing's plane) in the vertical plane that `explore`
draws a robot in. Checked against the solids' own depth (every drawn point on the surface, in the
plane) and against the cross-sections' closed forms (a circle's radius √(r² - d²), an ellipse's
semi-axes r and r/|cos α|, a missed solid drawn as nothing)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from diffforce.physics import solids
from diffforce.studies import explore

jax.config.update("jax_enable_x64", True)
ACROSS = np.array([0.6, 0.8, 0.0])  # a horizontal drawing axis that is no world axis
Z = np.array([0.0, 0.0, 1.0])
AROUND = np.array([0.5, 0.4])  # (a, z) of the tool's path


def world(points):
    return points[:, :1] * ACROSS + points[:, 1:] * Z


def on_surface(solid, points):
    drawn = np.asarray(points)
    drawn = drawn[np.all(np.isfinite(drawn), axis=1)]
    assert len(drawn) >= 2
    depth = np.asarray(jax.vmap(solid.depth)(jnp.asarray(world(drawn))))
    np.testing.assert_allclose(depth, 0.0, atol=1e-12)
    return drawn


@pytest.mark.parametrize("solid", [solids.table(0.3), solids.plane([0.9, 1.2, 0.0], -ACROSS),
                                   solids.plane([0.0, 0.0, 0.2], [0.3, -0.2, 0.9])], ids=["table", "wall", "slanted"])
def test_a_plane_is_drawn_as_its_line_about_the_path(solid):
    drawn = on_surface(solid, solid.section(jnp.asarray(ACROSS), jnp.asarray(AROUND), 0.5))
    assert np.ptp(drawn, axis=0).max() == pytest.approx(1.0, rel=1e-9)  # half_width either side of the path


def test_a_sphere_is_drawn_as_the_circle_the_plane_cuts_and_as_nothing_where_it_misses():
    side = np.cross(ACROSS, Z)
    centre = 0.7 * ACROSS + 0.1 * Z + 0.15 * side  # 0.15 m off the drawing's plane
    drawn = on_surface(solids.Sphere(jnp.asarray(centre), jnp.asarray(0.25)),
                       solids.Sphere(jnp.asarray(centre), jnp.asarray(0.25)).section(jnp.asarray(ACROSS), jnp.asarray(AROUND)))
    np.testing.assert_allclose(np.hypot(drawn[:, 0] - 0.7, drawn[:, 1] - 0.1), np.sqrt(0.25**2 - 0.15**2), rtol=1e-12)
    missed = solids.Sphere(jnp.asarray(centre), jnp.asarray(0.1)).section(jnp.asarray(ACROSS), jnp.asarray(AROUND))
    assert np.all(np.isnan(np.asarray(missed)))


def test_a_cylinder_is_drawn_as_its_ellipse_or_as_two_lines_where_its_axis_lies_in_the_plane():
    side = np.cross(ACROSS, Z)
    alpha = 0.4  # the axis leans by alpha from the plane's normal, within the horizontal plane
    axis = np.cos(alpha) * side + np.sin(alpha) * ACROSS
    leaning = solids.Cylinder(jnp.asarray(0.7 * ACROSS + 0.1 * Z), jnp.asarray(axis), jnp.asarray(0.2))
    drawn = on_surface(leaning, leaning.section(jnp.asarray(ACROSS), jnp.asarray(AROUND)))
    assert np.ptp(drawn[:, 1]) == pytest.approx(0.4, rel=1e-9)  # vertical: the diameter
    assert np.ptp(drawn[:, 0]) == pytest.approx(0.4 / np.cos(alpha), rel=1e-9)  # along the plane: stretched
    lying = solids.Cylinder(jnp.asarray(0.7 * ACROSS + 0.1 * Z + 0.05 * side), jnp.asarray(ACROSS), jnp.asarray(0.2))
    drawn = on_surface(lying, lying.section(jnp.asarray(ACROSS), jnp.asarray(AROUND), 0.5))
    np.testing.assert_allclose(sorted(set(np.round(drawn[:, 1], 12))), 0.1 + np.array([-1, 1]) * np.sqrt(0.2**2 - 0.05**2))
    assert drawn[:, 0].min() == pytest.approx(0.0) and drawn[:, 0].max() == pytest.approx(1.0)


@pytest.mark.parametrize("solid", [solids.table(0.3), solids.Sphere(jnp.asarray(0.5 * ACROSS), jnp.asarray(0.3)),
                                   solids.Cylinder(jnp.asarray(0.5 * ACROSS), jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray(0.3))],
                         ids=["table", "sphere", "upright cylinder"])
def test_explore_draws_every_solid_about_the_tools_path(solid):
    class Plant:
        surface = solid

    class Scn:
        plant = Plant
    traj = {"x": jnp.full(5, 0.5 * ACROSS[0]), "y": jnp.full(5, 0.5 * ACROSS[1]), "z": jnp.linspace(0.3, 0.35, 5)}
    line = np.asarray(explore._surface_line(Scn, explore.View(ACROSS), traj))
    assert line.shape[1] == 2 and np.any(np.all(np.isfinite(line), axis=1))
