"""A B-spline force reference (a tuned approach shape) on the slanted plane: its coefficients, knot
step and scenario, shared by tests/unit/control/test_reference_knots.py and
tests/reference/scipy/test_reference_knots_scipy.py."""
import numpy as np

import diffforce as df
from diffforce.simulation.parameters import with_knots

COEFFS = np.array([0.5, -1.0, 2.0, 0.3, -0.7, 1.1])
STEP = 0.15  # [s]


def shaped_scenario(spring="one_sided"):
    scn = with_knots(df.scenario("stiffness_slanted", spring=spring).replace(steps=1500), "force", len(COEFFS), STEP)
    return df.with_params(scn, **{f"f_d_knot_{i}": c for i, c in enumerate(COEFFS)})
