"""An independent NumPy model of the seed's system, for SciPy's solve_ivp.

Written from the seed's closed forms (Ex. 9.2-1 eq. (5), Ex. 9.2-2 eqs. (10)-(11), Tables 9.2.1 and
9.3.1), not from diffforce's code: Jacobians are the printed formulas, J̇ comes from a complex-step
derivative of them, nothing uses JAX.
"""
import numpy as np
from scipy.optimize import brentq

G_ACC = 9.81


def plane_J(angle):
    s, c = np.sin(angle), np.cos(angle)
    return np.array([[s, -c], [c, s]])


def ellipse_h(q):
    q1, q2 = q
    delta = np.sqrt(1 + 16 * q2**2 / q1**2)
    return np.array([q1 + 4 * q2**2 / q1, -3 * q2]) / delta  # eq. (10)


def ellipse_J(q):
    q1, q2 = q
    D = (q1**2 / 4 + 4 * q2**2) ** -1.5
    return np.array([  # eq. (11)
        [0.5 * q1 * (q1**2 / 4 + 7 * q2**2) * D, q2 * (8 * q2**2 - q1**2) * D],
        [-6 * q2**3 * D, -3 / 8 * q1**3 * D],
    ])


def ellipse_Jdot(q, dq, step=1e-20):
    """dJ/dt along dq by the complex-step derivative of eq. (11): exact to rounding."""
    return np.imag(ellipse_J(np.asarray(q, complex) + 1j * step * np.asarray(dq))) / step


class System:
    """Plant + controller as in docs/spec.md §1-2; kind is 'plane' (angle, offset) or 'ellipse' (seed axes)."""

    def __init__(self, kind, controller, gains, v_d, f_d, k_e=1000.0, k_e_model=None, angle=np.pi / 4,
                 offset=3 / np.sqrt(2), m1=1.0, m2=1.0, two_sided=False, viscous=0.0, coulomb=0.0,
                 viscous_model=None, coulomb_model=None, b_e=0.0, mu=0.0, slip_speed=1e-3):
        self.kind, self.controller, self.gains = kind, controller, gains
        self.v_d, self.f_d = v_d, f_d  # callables t -> (y, dy, ddy)
        self.k_e, self.k_e_model = k_e, (k_e if k_e_model is None else k_e_model)
        self.angle, self.offset, self.two_sided = angle, offset, two_sided
        self.M = np.array([m1, m1 + m2])
        self.G = np.array([0.0, (m1 + m2) * G_ACC])
        # joint friction F(q̇) = viscous·q̇ + coulomb·tanh(q̇/slip) of the plant and of the controller's model
        self.friction = (viscous, coulomb)
        self.friction_model = (viscous if viscous_model is None else viscous_model,
                               coulomb if coulomb_model is None else coulomb_model)
        self.b_e, self.mu, self.slip = b_e, mu, slip_speed

    def h(self, q):
        return plane_J(self.angle) @ q if self.kind == "plane" else ellipse_h(q)

    def J(self, q):
        return plane_J(self.angle) if self.kind == "plane" else ellipse_J(q)

    def depth(self, q):
        if self.kind == "plane":
            return self.h(q)[0] - self.offset
        phi = q[0] ** 2 / 4 + q[1] ** 2 - 1
        return phi / (2 * np.hypot(q[0] / 4, q[1]))

    def joint_friction(self, dq, model=False):
        viscous, coulomb = self.friction_model if model else self.friction
        return viscous * dq + coulomb * np.tanh(dq / self.slip)

    def force(self, q, dq=None):
        """(f_n, f_t): spring k_e·d plus damping b_e·ḋ, pushing only unless two-sided; f_t = μ f_n
        tanh(v̇/slip) along the tangent velocity (planes only)."""
        d = self.depth(q)
        d_dot = 0.0 if dq is None or self.kind != "plane" else (self.J(q) @ dq)[0]
        push = self.k_e * d + self.b_e * d_dot
        f_n = push if self.two_sided else (max(push, 0.0) if d > 0 else 0.0)
        v_dot = 0.0 if dq is None else (self.J(q) @ dq)[1]
        return np.array([f_n, self.mu * f_n * np.tanh(v_dot / self.slip)])

    def u_e_at(self, v):
        """Normal coordinate of the surface point whose tangent coordinate is v."""
        if self.kind == "plane":
            return self.offset
        point = lambda phi: np.array([2 * np.cos(phi), np.sin(phi)])
        phi = brentq(lambda p: ellipse_h(point(p))[1] - v, -0.6, 0.6, xtol=1e-15)
        return ellipse_h(point(phi))[0]

    def torque(self, t, q, dq, f):
        J = self.J(q)
        x, dx = self.h(q), J @ dq
        v_d, dv_d, ddv_d = self.v_d(t)
        f_d, df_d, ddf_d = self.f_d(t)
        if self.controller == "stiffness":
            kp, kv = self.gains
            x_d = np.array([self.u_e_at(v_d) + f_d / kp, v_d])
            return J.T @ (kp * (x_d - x) - kv * dx) + self.G + self.joint_friction(dq, model=True)
        kTp, kTv, kNp, kNv = self.gains
        a_T = ddv_d + kTv * (dv_d - dx[1]) + kTp * (v_d - x[1])
        a_N = (ddf_d + kNv * (df_d - self.k_e_model * dx[0]) + kNp * (f_d - f[0])) / self.k_e_model
        Jdot = np.zeros((2, 2)) if self.kind == "plane" else ellipse_Jdot(q, dq)
        return (self.M * np.linalg.solve(J, np.array([a_N, a_T]) - Jdot @ dq) + self.G + J.T @ f
                + self.joint_friction(dq, model=True))

    def rhs(self, t, y):
        q, dq = y[:2], y[2:]
        f = self.force(q, dq)
        tau = self.torque(t, q, dq, f)
        return np.concatenate([dq, (tau - self.G - self.joint_friction(dq) - self.J(q).T @ f) / self.M])


def constant(c):
    return lambda t: (c, 0.0, 0.0)


def sine(a):
    return lambda t: (a * np.sin(t), a * np.cos(t), -a * np.sin(t))


def rise(t):
    e = np.exp(-t)
    return 1 - e, e, -e


# ---------------------------------------------------------------------------------------------
# The planar revolute two-link arm of docs/spec.md §10 (point masses at the link ends, vertical
# plane, gravity along -y), written from its closed forms.

def revolute_tip(q, a1=1.0, a2=1.0):
    q1, q12 = q[0], q[0] + q[1]
    return np.array([a1 * np.cos(q1) + a2 * np.cos(q12), a1 * np.sin(q1) + a2 * np.sin(q12)])


def revolute_Jp(q, a1=1.0, a2=1.0):
    s1, c1, s12, c12 = np.sin(q[0]), np.cos(q[0]), np.sin(q[0] + q[1]), np.cos(q[0] + q[1])
    return np.array([[-a1 * s1 - a2 * s12, -a2 * s12], [a1 * c1 + a2 * c12, a2 * c12]])


def revolute_Jp_dot_qdot(q, dq, a1=1.0, a2=1.0):
    w1, w12 = dq[0], dq[0] + dq[1]
    return np.array([-a1 * np.cos(q[0]) * w1**2 - a2 * np.cos(q[0] + q[1]) * w12**2,
                     -a1 * np.sin(q[0]) * w1**2 - a2 * np.sin(q[0] + q[1]) * w12**2])


def revolute_M(q, m1=1.0, m2=1.0, a1=1.0, a2=1.0):
    c2 = np.cos(q[1])
    m12 = m2 * a2**2 + m2 * a1 * a2 * c2
    return np.array([[(m1 + m2) * a1**2 + m2 * a2**2 + 2 * m2 * a1 * a2 * c2, m12], [m12, m2 * a2**2]])


def revolute_Vm_qdot(q, dq, m2=1.0, a1=1.0, a2=1.0):
    s2 = np.sin(q[1])
    return np.array([-m2 * a1 * a2 * (2 * dq[0] * dq[1] + dq[1] ** 2) * s2, m2 * a1 * a2 * dq[0] ** 2 * s2])


def revolute_G(q, m1=1.0, m2=1.0, a1=1.0, a2=1.0, g=G_ACC):
    c1, c12 = np.cos(q[0]), np.cos(q[0] + q[1])
    return np.array([(m1 + m2) * g * a1 * c1 + m2 * g * a2 * c12, m2 * g * a2 * c12])


class RevoluteSystem:
    """The revolute arm against a plane (angle from the x axis, offset u_e) under stiffness or
    hybrid control; plant and model arms given apart as (m1, m2, a1, a2)."""

    def __init__(self, controller, gains, v_d, f_d, angle, offset, k_e=1000.0, k_e_model=None,
                 plant=(1.0, 1.0, 1.0, 1.0), model=None):
        self.controller, self.gains, self.v_d, self.f_d = controller, gains, v_d, f_d
        self.angle, self.offset = angle, offset
        self.k_e, self.k_e_model = k_e, (k_e if k_e_model is None else k_e_model)
        self.plant, self.model = plant, (plant if model is None else model)

    def Jh(self):
        return plane_J(self.angle)

    def h(self, q, arm=None):
        m1, m2, a1, a2 = arm or self.plant
        return self.Jh() @ revolute_tip(q, a1, a2)

    def J(self, q, arm):
        return self.Jh() @ revolute_Jp(q, *arm[2:])

    def force(self, q, dq=None):
        d = self.h(q)[0] - self.offset
        return np.array([self.k_e * d if d > 0 else 0.0, 0.0])

    def torque(self, t, q, dq, f):
        m1, m2, a1, a2 = arm = self.model
        J = self.J(q, arm)
        x, dx = self.h(q, arm), J @ dq
        v_d, dv_d, ddv_d = self.v_d(t)
        f_d, df_d, ddf_d = self.f_d(t)
        G = revolute_G(q, m1, m2, a1, a2)
        if self.controller == "stiffness":
            kp, kv = self.gains
            x_d = np.array([self.offset + f_d / kp, v_d])
            return J.T @ (kp * (x_d - x) - kv * dx) + G
        kTp, kTv, kNp, kNv = self.gains
        a_T = ddv_d + kTv * (dv_d - dx[1]) + kTp * (v_d - x[1])
        a_N = (ddf_d + kNv * (df_d - self.k_e_model * dx[0]) + kNp * (f_d - f[0])) / self.k_e_model
        Jdot_qdot = self.Jh() @ revolute_Jp_dot_qdot(q, dq, a1, a2)
        qdd = np.linalg.solve(J, np.array([a_N, a_T]) - Jdot_qdot)
        return revolute_M(q, m1, m2, a1, a2) @ qdd + revolute_Vm_qdot(q, dq, m2, a1, a2) + G + J.T @ f

    def rhs(self, t, y):
        q, dq = y[:2], y[2:]
        m1, m2, a1, a2 = arm = self.plant
        f = self.force(q, dq)
        tau = self.torque(t, q, dq, f)
        rest = revolute_Vm_qdot(q, dq, m2, a1, a2) + revolute_G(q, m1, m2, a1, a2) + self.J(q, arm).T @ f
        return np.concatenate([dq, np.linalg.solve(revolute_M(q, m1, m2, a1, a2), tau - rest)])
