"""`system.over_lanes`: a batch of a robot's scenarios is taken one lane at a time on CPU (a loop,
each lane's while loops stopping on their own), a planar arm's is vmapped; either way each lane's
answer is the one it has alone."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planar_urdf import as_spatial, planar_urdf

import diffforce as df
from diffforce.physics import urdf
from diffforce.simulation.system import over_lanes


def _loops_over(jaxpr, lanes: int) -> bool:
    """Whether the program's outermost equations hold a scan over the lanes (lax.map's)."""
    return any(e.primitive.name == "scan" and e.params["length"] == lanes for e in jaxpr.jaxpr.eqns)


@pytest.mark.parametrize("kind", ["planar", "robot"])
def test_a_robots_lanes_run_in_a_loop_on_cpu_and_each_lane_is_the_lane_alone(kind):
    planar = df.scenario("stiffness_slanted", duration=0.05)
    scn = planar if kind == "planar" else as_spatial(planar, urdf.load(planar_urdf("cartesian"), gravity=(0.0, -9.81, 0.0)), [1, 0])
    k_e = jnp.asarray([1e3, 1e4, 1e5])
    batch = jax.vmap(lambda v: df.vary(scn, {"k_e": v}))(k_e)
    # the last normal force, and a while loop whose trip count depends on the lane (Newton's kind)
    halvings = lambda s: jax.lax.while_loop(lambda c: c[0] > 1.0, lambda c: (c[0] / 2, c[1] + 1), (s.plant.contact.k_e, 0))[1]
    f = lambda s: (df.rollout(s)["f_n"][-1], halvings(s))
    program = jax.make_jaxpr(lambda b: over_lanes(b, f, b))(batch)
    assert _loops_over(program, k_e.size) == (kind == "robot" and jax.default_backend() == "cpu")
    force, trips = jax.jit(lambda b: over_lanes(b, f, b))(batch)
    for i, v in enumerate(k_e):
        alone = jax.jit(f)(df.vary(scn, {"k_e": v}))
        np.testing.assert_allclose(force[i], alone[0], rtol=1e-12)
        assert int(trips[i]) == int(alone[1]) == int(np.ceil(np.log2(float(v))))
