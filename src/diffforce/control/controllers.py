"""Stiffness control (Table 9.2.1) and hybrid position/force control (Table 9.3.1).

A controller is its gains (a NamedTuple whose type selects the law) plus a `Model`: what the
controller believes about the arm, the surface and the contact, set apart from the plant when needed.
"""
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from diffforce.control.signals import Reference
from diffforce.errors import InputError
from diffforce.fields import NON_NEGATIVE, POSITIVE, Field
from diffforce.physics import arms, surfaces
from diffforce.physics.plant import Plant
from diffforce.physics.vec import Vec2, matvec, solve2


class Model(Plant):
    """The controller's model of the world: arm, surface and contact as the controller believes them
    (the plant's true values by default). The laws use its arm's M, V_m q̇, G, its surface and its k_e."""

    __slots__ = ()


class StiffnessGains(NamedTuple):
    """K_p = kp·I [N/m] and K_v = kv·I [N s/m] of Table 9.2.1."""

    kp: Array
    kv: Array

    def fields(self) -> tuple[Field, ...]:
        return (Field("kp", ("kp",), "N/m", "stiffness K_p = kp I (the normal command is u_d = u_e + f_d/kp)", POSITIVE),
                Field("kv", ("kv",), "N s/m", "damping K_v = kv I", NON_NEGATIVE))


class HybridGains(NamedTuple):
    """Table 9.3.1 gains: tangent position loop kTp [1/s²], kTv [1/s]; force loop kNp [1/s²], kNv [1/s]."""

    kTp: Array
    kTv: Array
    kNp: Array
    kNv: Array

    def fields(self) -> tuple[Field, ...]:
        return (Field("kTp", ("kTp",), "1/s²", "tangent position loop, proportional", NON_NEGATIVE),
                Field("kTv", ("kTv",), "1/s", "tangent position loop, derivative", NON_NEGATIVE),
                Field("kNp", ("kNp",), "1/s²", "normal force loop, proportional", NON_NEGATIVE),
                Field("kNv", ("kNv",), "1/s", "normal force loop, derivative", NON_NEGATIVE))


Gains = StiffnessGains | HybridGains


def stiffness_torque(gains: StiffnessGains, model: Model, ref: Reference, t, q, dq, f):
    """Table 9.2.1: τ = Jᵀ(K_p x̃ - K_v ẋ) + G + F, with x̃ = x_d - x.

    The seed's Ex. 9.2-3 eq. (3) prints -K_v d/dt x̃ = +K_v ẋ (negative damping); the table's sign
    is used. u_d = u_e + f_d/kp (Ex. 9.2-3, eq. (4)) with the model's own u_e at v_d.
    """
    del f  # stiffness control needs no force measurement
    x, dx = surfaces.velocity(model.task, q, dq)
    v_d = ref.position(t)
    f_d = ref.force(t)
    u_e = model.surface.normal_coordinate_at(v_d)
    # K_p (x_d - x) with u_d = u_e + f_d/kp, written without dividing by kp inside the time step.
    w = Vec2(gains.kp * (u_e - x[0]) + f_d, gains.kp * (v_d - x[1])) - gains.kv * dx
    tau = surfaces.transpose_apply(model.task, q, w) + arms.gravity(model.arm, q) + arms.friction(model.arm, dq)
    return tau, {"v_d": v_d, "f_d": f_d, "u_d": u_e + f_d / gains.kp}


def hybrid_torque(gains: HybridGains, model: Model, ref: Reference, t, q, dq, f):
    """Table 9.3.1: τ = M J⁻¹(a - J̇q̇) + V_m q̇ + G + F + Jᵀ f with a = (a_N, a_T), M, V_m q̇ and G
    of the model's arm.

    f: measured contact force (f_n, f_t) [N]. The force derivative is manufactured as ḟ_n = k_e u̇
    (eq. (9.3.16)) with the model's k_e.
    """
    x, dx = surfaces.velocity(model.task, q, dq)
    v_d, dv_d, ddv_d = ref.position.derivatives(t)
    f_d, df_d, ddf_d = ref.force.derivatives(t)
    a_T = ddv_d + gains.kTv * (dv_d - dx[1]) + gains.kTp * (v_d - x[1])  # position loop
    k_e = model.contact.k_e
    df_n = k_e * dx[0]  # eq. (9.3.16)
    a_N = (ddf_d + gains.kNv * (df_d - df_n) + gains.kNp * (f_d - f[0])) / k_e  # force loop
    a = Vec2(a_N, a_T)
    task = model.task
    qdd = solve2(surfaces.jacobian(task, q), a - surfaces.jdot_qdot(task, q, dq))
    tau = (
        matvec(arms.mass_matrix(model.arm, q), qdd)
        + arms.coriolis(model.arm, q, dq)
        + arms.gravity(model.arm, q)
        + arms.friction(model.arm, dq)
        + surfaces.transpose_apply(task, q, f)
    )
    return tau, {"v_d": v_d, "f_d": f_d}


class PlanarLaw:
    """A control law of the planar arms: its gains type, its torque and its step-size rule (the
    stiffness [N/m] and damping [N s/m] the closed loop presents against the tool's smallest mass m,
    validation.step_rate). A new law is a subclass plus a line in LAWS."""

    gains: type
    settles = "tracking"  # the settling metric that fits it: "step" (to a set point) or "tracking"

    @staticmethod
    def torque(gains, model: Model, ref: Reference, t, q, dq, f):
        raise NotImplementedError

    @staticmethod
    def rates(gains, m, k_e, b_e, k_e_model) -> tuple:
        raise NotImplementedError

    @staticmethod
    def check_start(gains, model: Model, q0) -> None:
        """An InputError where the law cannot start at q0 (eager; the arm's own checks are validation's)."""


class Stiffness(PlanarLaw):
    gains = StiffnessGains
    settles = "step"
    torque = staticmethod(stiffness_torque)

    @staticmethod
    def rates(g, m, k_e, b_e, k_e_model):
        return k_e + g.kp, b_e + g.kv


class Hybrid(PlanarLaw):
    gains = HybridGains
    torque = staticmethod(hybrid_torque)

    @staticmethod
    def rates(g, m, k_e, b_e, k_e_model):
        # the loops close at the gains times m; the depth's stiffness kNp k_e/k_e_model, its damping
        # kNv (ḟ_n is manufactured with the model's k_e)
        ratio = k_e / k_e_model
        return m * jnp.maximum(g.kTp, ratio * g.kNp) + k_e, m * jnp.maximum(g.kTv, g.kNv) + b_e

    @staticmethod
    def check_start(g, model, q0):
        det = float(np.linalg.det(np.asarray(surfaces.jacobian(model.task, Vec2.of(q0)))))
        if abs(det) < 1e-9:
            raise InputError(f"q0={np.asarray(q0).tolist()!r}: the task Jacobian is singular (det J = {det:.3g}); the "
                             "hybrid controller needs J⁻¹")


LAWS: dict[type, type[PlanarLaw]] = {law.gains: law for law in (Stiffness, Hybrid)}


def law_of(gains) -> type[PlanarLaw]:
    if type(gains) not in LAWS:
        raise NotImplementedError(f"no planar law for gains of type {type(gains).__name__}")
    return LAWS[type(gains)]


def torque(gains: Gains, model: Model, ref: Reference, t, q, dq, f):
    """(τ: joint forces [N], desired values) of the law the gains' type selects."""
    return law_of(gains).torque(gains, model, ref, t, q, dq, f)
