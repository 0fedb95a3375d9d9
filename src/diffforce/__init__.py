"""diffforce: a differentiable simulator of robot force control (Lewis, Dawson & Abdallah, ch. 9)."""
from . import _xla

_xla.configure()  # before anything starts JAX's backend: every rollout loop becomes one kernel

from .contact import Contact, contact_force, environment
from .controllers import HybridGains, Model, StiffnessGains, torque
from .reference import Reference, Signal, signal
from .robot import Arm, arm
from .rollouts import Reducer, accelerations, rollout, simulate
from .scenarios import SCENARIOS, Plant, Scenario, check, get_param, parameter_names, scenario, with_params
from .vec import Vec2
from .surfaces import Ellipse, Plane, ellipse, jacobian, jdot_qdot, plane, wall

__all__ = [
    "Arm", "Contact", "Ellipse", "HybridGains", "Model", "Plane", "Plant", "Reducer", "Reference",
    "SCENARIOS", "Scenario", "Signal", "StiffnessGains", "Vec2", "accelerations", "arm", "check", "environment",
    "contact_force", "ellipse", "get_param", "jacobian", "jdot_qdot", "parameter_names", "plane",
    "rollout", "scenario", "signal", "simulate", "torque", "wall", "with_params",
]
