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
Names are imported when first used (PEP 562), so `import diffforce` and the command line's --help
do not start JAX.
"""
import importlib

from diffforce import _xla

_xla.configure()  # before anything starts JAX's backend: every rollout loop becomes one kernel

# name -> (module, attribute in it; None: the module itself)
_EXPORTS = {
    **{name: ("diffforce.analysis." + name, None) for name in ("losses", "metrics", "stability", "terms")},
    **{name: ("diffforce.physics." + name, None) for name in ("arms", "solids", "spatial", "urdf")},
    "operational": ("diffforce.control.operational", None),
    **dict.fromkeys(("Margin", "StabilityCurve"), ("diffforce.analysis.stability",)),
    **dict.fromkeys(("HybridGains", "Model", "StiffnessGains"), ("diffforce.control.controllers",)),
    **dict.fromkeys(("Reference", "Signal", "signal"), ("diffforce.control.signals",)),
    **dict.fromkeys(("Arm", "CartesianArm", "RevoluteArm", "arm", "revolute_arm"), ("diffforce.physics.arms",)),
    "InputError": ("diffforce.errors",),
    **dict.fromkeys(("Contact", "environment"), ("diffforce.physics.contact",)),
    **dict.fromkeys(("Ellipse", "Plane", "ellipse", "plane", "wall"), ("diffforce.physics.surfaces",)),
    "configure": ("diffforce.runtime",),
    **dict.fromkeys(("SCENARIOS", "scenario"), ("diffforce.simulation.library",)),
    **dict.fromkeys(("get_param", "parameter_names", "vary", "with_knots", "with_params"), ("diffforce.simulation.parameters",)),
    "parameter_table": ("diffforce.simulation.parameters", "table"),
    **dict.fromkeys(("Reducer", "combine", "rollout", "simulate"), ("diffforce.simulation.rollout",)),
    **dict.fromkeys(("Plant", "Scenario"), ("diffforce.simulation.scenario",)),
    **dict.fromkeys(("check", "valid"), ("diffforce.simulation.validation",)),
    "Explorer": ("diffforce.studies.explore",),
    **dict.fromkeys(("SettlingCurve", "settling_curve"), ("diffforce.studies.settling",)),
    "SweepResult": ("diffforce.studies.sweeps.run",),
    "sweep": ("diffforce.studies.sweeps.run", "run"),
    **dict.fromkeys(("TuneResult", "tune"), ("diffforce.studies.tuning.loop",)),
    "Task": ("diffforce.studies.tuning.task",),
    "identify": ("diffforce.identification.command",),
}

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
    "settling_curve", "stability", "sweep", "terms", "tune", "identify",
    # errors and process settings
    "InputError", "configure",
]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'diffforce' has no attribute {name!r}")
    module, *attribute = _EXPORTS[name]
    attribute = attribute[0] if attribute else name
    value = importlib.import_module(module)
    if attribute is not None:
        value = getattr(value, attribute)
    globals()[name] = value  # once: later lookups do not come here
    return value


def __dir__():
    return sorted({*globals(), *__all__})
