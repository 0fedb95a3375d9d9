"""diffforce: a differentiable simulator of robot force control (Lewis, Dawson & Abdallah, ch. 9).

The data flow, and where each step lives:

    physics/     the arm (any planar arm from its Lagrangian; spatial arms from URDF with
                 Featherstone's algorithms), the surfaces and the spring environment (the plant)
    control/     desired signals, the control laws of Tables 9.2.1 and 9.3.1, and the laws of
                 spatial arms (joint PD, 6-D stiffness, impedance, operational-space hybrid, admittance)
    simulation/  the Scenario (plant + controller + reference), its parameters by name, its
                 validation, and the lax.scan rollout
    analysis/    what a rollout is scored by: metrics, losses, linear stability
    studies/     many rollouts: tuning, sweeps, settling curves, their configs and storage
    plots        figures, drawn from results
    cli/         the `diffforce` command

The public API below serves the three uses: auto-tuning (`tune`, `Task`, `losses`), vmapped
studies (`vary`, `metrics`, `jax.vmap`, `sweep`) and sensitivities (`settling_curve`, `stability`).
Importing diffforce does not switch on float64 or change devices: call `configure()` for that.
"""
from diffforce import _xla

_xla.configure()  # before anything starts JAX's backend: every rollout loop becomes one kernel

from diffforce.analysis import losses, metrics, stability, terms  # noqa: E402
from diffforce.analysis.stability import Margin, StabilityCurve  # noqa: E402
from diffforce.control.controllers import HybridGains, Model, StiffnessGains  # noqa: E402
from diffforce.control.signals import Reference, Signal, signal  # noqa: E402
from diffforce.physics import arms, solids, spatial, urdf  # noqa: E402
from diffforce.control import operational  # noqa: E402
from diffforce.physics.arms import Arm, CartesianArm, RevoluteArm, arm, revolute_arm  # noqa: E402
from diffforce.errors import InputError  # noqa: E402
from diffforce.physics.contact import Contact, environment  # noqa: E402
from diffforce.physics.surfaces import Ellipse, Plane, ellipse, plane, wall  # noqa: E402
from diffforce.runtime import configure  # noqa: E402
from diffforce.simulation.library import SCENARIOS, scenario  # noqa: E402
from diffforce.simulation.parameters import get_param, parameter_names, vary, with_knots, with_params  # noqa: E402
from diffforce.simulation.parameters import table as parameter_table  # noqa: E402
from diffforce.simulation.rollout import Reducer, combine, rollout, simulate  # noqa: E402
from diffforce.simulation.scenario import Plant, Scenario  # noqa: E402
from diffforce.simulation.validation import check, valid  # noqa: E402
from diffforce.studies.explore import Explorer  # noqa: E402
from diffforce.studies.settling import SettlingCurve, settling_curve  # noqa: E402
from diffforce.studies.sweeps.run import SweepResult, run as sweep  # noqa: E402
from diffforce.studies.tuning.loop import TuneResult, tune  # noqa: E402
from diffforce.studies.tuning.task import Task  # noqa: E402

__all__ = [
    # building blocks
    "Arm", "CartesianArm", "Contact", "Ellipse", "HybridGains", "Model", "Plane", "Plant", "Reference", "RevoluteArm",
    "Signal", "StiffnessGains", "arm", "arms", "ellipse", "environment", "plane", "revolute_arm", "signal", "wall",
    # spatial arms from URDF (docs/spec.md §12): their dynamics, 3-D surfaces and tip contact
    "operational", "solids", "spatial", "urdf",
    # scenarios and rollouts
    "SCENARIOS", "Scenario", "Reducer", "check", "combine", "get_param", "parameter_names", "parameter_table", "rollout",
    "scenario", "simulate", "valid", "vary", "with_knots", "with_params",
    # scoring and studies, and their results
    "Explorer", "Margin", "SettlingCurve", "StabilityCurve", "SweepResult", "Task", "TuneResult", "losses", "metrics",
    "settling_curve", "stability", "sweep", "terms", "tune",
    # errors and process settings
    "InputError", "configure",
]
