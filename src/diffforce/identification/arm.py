"""The arm's parameters from logged joint motion and torques, by inverse-dynamics regression through
the project's own RNEA (physics/spatial.py), solved by Levenberg–Marquardt.

The model of the logged torque of joint j at a sample is

    τ_j = RNEA(links; q, q̇, q̈)_j + armature_j q̈_j + b_j q̇_j
          + (f_j + s_j exp(-(q̇_j / v_s)²)) tanh(q̇_j / slip_speed) + o_j

with each identified link's inertial parameters in the log-Cholesky parametrisation (inertia.py:
every θ a physical body), viscous b, Coulomb f (smooth sign, the arm's slip speed) and offset o per
joint, optionally the Stribeck excess s of static friction (`friction="stribeck"`; its speed v_s
fixed, or chosen by `fit_stribeck_speed`), the armature and a payload (mass and centre of mass in
the tool mount's frame).
The cost is

    Σ_samples Σ_j ((τ̂_j - τ_j) / σ_j)² + Σ_k ((θ_k - θ_prior,k) / s_k)²

a Gaussian prior toward the URDF with standard deviations s (PRIOR_SCALES): a direction the data do
not excite stays at the prior. σ_j, each joint's noise level, is the RMS residual of a first fit
(started with weights from the prior's RMS error).

How it is computed: the right-hand side is linear in the standard parameters ψ (per link the mass,
first moment m c and inertia about the link frame's origin; the friction, offset and armature
coefficients), so τ̂ = Y(q, q̇, q̈) ψ(θ) exactly. The regressor Y is the derivative of the project's
RNEA with respect to ψ (`jax.jacfwd`, in chunks of samples, compiled once), computed once per data
set; the Jacobian of the residual is then Y ∂ψ/∂θ, and each Levenberg–Marquardt step costs a
matrix product instead of a pass of RNEA and its derivative over every sample. Standard errors: the
covariance (JᵀJ + S⁻²)⁻¹ of the normalised problem (σ from the residual), mapped to the physical
parameters by their Jacobian (the delta method).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from diffforce.errors import InputError
from diffforce.identification import inertia
from diffforce.physics import spatial

# prior standard deviations: log-Cholesky α and d are logarithms (α = ½ ln m: 0.5 is a factor e in
# mass), s and t lengths [m] (t is the centre of mass); friction, offset, armature, payload in SI
PRIOR_SCALES = dict(alpha=0.5, log=0.5, length=0.1, damping=1.0, friction=1.0, stribeck=1.0, offset=1.0,
                    armature=0.1, payload_mass=1.0, payload_com=0.1)
JOINT_TERMS = ("damping", "friction", "stribeck", "offset", "armature")  # ψ's per-joint blocks, in order
FRICTION_MODELS = ("coulomb", "stribeck")
CHUNK = 1024  # samples per regressor chunk: its memory is CHUNK × parameters × RNEA's intermediates


@dataclasses.dataclass(frozen=True)
class Layout:
    """Which parameters are free and where each sits in θ."""
    prior: spatial.SpatialArm
    links: tuple  # indices of the links whose inertials are identified
    stribeck: bool
    armature: bool
    payload: bool
    names: tuple  # one per entry of θ
    theta0: np.ndarray
    scale: np.ndarray  # prior standard deviations

    @property
    def size(self) -> int:
        return len(self.theta0)


def layout(prior: spatial.SpatialArm, links=None, armature: bool = True, payload: bool = False,
           scales: dict | None = None, armature_prior=None, friction: str = "coulomb") -> Layout:
    """The parameter layout for identifying `prior`'s links (all when None; else link names or
    indices), per-joint friction (`friction`: "coulomb", or "stribeck" adding the static excess at
    the prior's stribeck_speed) and offsets, optionally armature and payload."""
    n = prior.dof
    if friction not in FRICTION_MODELS:
        raise InputError(f"friction={friction!r}: must be one of {', '.join(FRICTION_MODELS)}")
    stribeck = friction == "stribeck"
    sc = {**PRIOR_SCALES, **(scales or {})}
    for key, value in sc.items():
        if key not in PRIOR_SCALES or not (isinstance(value, int | float) and value > 0):
            raise InputError(f"prior scale {key}={value!r}: must be one of {', '.join(PRIOR_SCALES)}, each > 0")
    if links is None:
        index = tuple(range(n))
    else:
        index = []
        for link in links:
            if isinstance(link, int) and 0 <= link < n:
                index.append(link)
            elif link in prior.links:
                index.append(prior.links.index(link))
            else:
                raise InputError(f"link {link!r} is not a link moved by the arm's joints; links: {', '.join(prior.links)}")
        index = tuple(sorted(set(index)))
    names, theta, scale = [], [], []
    mass, com, I = (np.asarray(x, float) for x in (prior.mass, prior.com, prior.inertia))
    for k in index:
        if mass[k] <= 0:
            raise InputError(f"link {prior.links[k]!r} has mass {mass[k]} kg in the prior: its inertial cannot be "
                             "identified in the log-Cholesky form (give it a mass > 0, or leave it out of links)")
        theta += list(inertia.from_body(mass[k], com[k], I[k]))
        names += [f"{prior.links[k]}.{p}" for p in inertia.NAMES]
        scale += [sc["alpha"]] + [sc["log"]] * 3 + [sc["length"]] * 6
    joint = [("damping", prior.damping), ("friction", prior.friction)]
    joint += [("stribeck", prior.stribeck)] if stribeck else []
    for key, values in (*joint, ("offset", np.zeros(n))):
        names += [f"{key}_{j + 1}" for j in range(n)]
        theta += list(np.asarray(values, float))
        scale += [sc[key]] * n
    if armature:
        a0 = np.zeros(n) if armature_prior is None else np.broadcast_to(np.asarray(armature_prior, float), (n,))
        names += [f"armature_{j + 1}" for j in range(n)]
        theta += list(a0)
        scale += [sc["armature"]] * n
    if payload:
        names += ["payload_mass", "payload_x", "payload_y", "payload_z"]
        theta += [float(prior.payload_mass), *np.asarray(prior.payload_com, float)]
        scale += [sc["payload_mass"]] + [sc["payload_com"]] * 3
    return Layout(prior, index, stribeck, armature, payload, tuple(names), np.asarray(theta, float),
                  np.asarray(scale, float))


def compiled(f, *args, level: int = 0):
    """f compiled for args' shapes at LLVM optimisation `level`: these programs run a few times on
    small arrays, where XLA's default optimisation costs seconds of compile for nothing."""
    return jax.jit(f).lower(*args).compile(compiler_options={"xla_backend_optimization_level": level})


def _standard(m, c, I):
    """(10,) standard parameters: mass, first moment m c, inertia about the frame's origin (ixx, iyy,
    izz, ixy, ixz, iyz), of a body given by its mass, com and inertia about the com."""
    Io = I + m * (jnp.dot(c, c) * jnp.eye(3) - jnp.outer(c, c))
    return jnp.stack([m, *(m * c), Io[0, 0], Io[1, 1], Io[2, 2], Io[0, 1], Io[0, 2], Io[1, 2]])


def _body(phi):
    """(mass, com, inertia about the com) of standard parameters (10,)."""
    m, h = phi[0], phi[1:4]
    Io = jnp.array([[phi[4], phi[7], phi[8]], [phi[7], phi[5], phi[9]], [phi[8], phi[9], phi[6]]])
    c = h / m
    return m, c, Io - m * (jnp.dot(c, c) * jnp.eye(3) - jnp.outer(c, c))


def psi(lay: Layout, theta):
    """The linear parameters ψ of θ: 10 standard parameters per link (every link: the ones not
    identified at the prior; the payload folded into the last), then per joint the JOINT_TERMS
    (JAX)."""
    prior, n = lay.prior, lay.prior.dof
    links = [_standard(prior.mass[i], prior.com[i], prior.inertia[i]) for i in range(n)]
    for k, link in enumerate(lay.links):
        links[link] = _standard(*inertia.to_body(theta[10 * k:10 * k + 10]))
    joint, k = _joint_terms(lay, theta)
    if lay.payload:
        m_p, c_p = theta[k], theta[k + 1:k + 4]
    else:
        m_p, c_p = prior.payload_mass, prior.payload_com
    at = prior.tool_translation + prior.tool_rotation @ c_p  # in the last link's frame
    links[-1] = links[-1] + _standard(m_p, at, jnp.zeros((3, 3)))
    return jnp.concatenate([*links, *(joint[key] for key in JOINT_TERMS)])


def _joint_terms(lay: Layout, theta) -> tuple[dict, int]:
    """({term: (n,)} of θ, the terms not identified at 0 or the prior's, and where θ goes on)."""
    n, k = lay.prior.dof, 10 * len(lay.links)
    out = {}
    for key in JOINT_TERMS:
        free = key not in ("stribeck", "armature") or (lay.stribeck if key == "stribeck" else lay.armature)
        if free:
            out[key], k = theta[k:k + n], k + n
        else:
            out[key] = jnp.zeros(n) if key == "armature" else jnp.asarray(lay.prior.stribeck)
    return out, k


def torque(prior: spatial.SpatialArm, psi, q, dq, ddq):
    """τ̂ (n,) of linear parameters ψ at one sample: RNEA of the links ψ describes plus the joint
    terms. Linear in ψ (any ψ with masses > 0)."""
    n = prior.dof
    bodies = [_body(psi[10 * i:10 * i + 10]) for i in range(n)]
    arm = prior.replace(mass=jnp.stack([b[0] for b in bodies]), com=jnp.stack([b[1] for b in bodies]),
                        inertia=jnp.stack([b[2] for b in bodies]), payload_mass=jnp.zeros_like(prior.payload_mass))
    damping, friction, stribeck, offset, armature = (psi[10 * n + i * n:10 * n + (i + 1) * n] for i in range(5))
    return (spatial.rnea(arm, q, dq, ddq) + armature * ddq + offset
            + spatial.joint_friction(prior.replace(damping=damping, friction=friction, stribeck=stribeck), dq))


_REGRESSORS = {}


def regressor(prior: spatial.SpatialArm, q, dq, ddq) -> np.ndarray:
    """Y (k, n, 15 n) with τ̂ = Y ψ at each sample: the derivative of `torque` in ψ, at the prior
    (exact anywhere: τ̂ is linear in ψ), over chunks of samples by one compiled function."""
    n = prior.dof
    zero = Layout(prior, (), True, True, False, (), np.zeros(5 * n), np.ones(5 * n))
    psi0 = psi(zero, jnp.zeros(5 * n))
    key = jax.tree_util.tree_structure(prior)  # the joint kinds and names: one compile per arm
    if key not in _REGRESSORS:
        one = jax.jacfwd(lambda arm, p, a, b, c: torque(arm, p, a, b, c), argnums=1)
        shape = jnp.zeros((CHUNK, n))
        _REGRESSORS[key] = compiled(jax.vmap(one, in_axes=(None, None, 0, 0, 0)), prior, psi0, shape, shape, shape, level=1)
    chunk = _REGRESSORS[key]
    k = len(q)
    out = []
    for start in range(0, k, CHUNK):
        part = [np.asarray(x[start:start + CHUNK]) for x in (q, dq, ddq)]
        pad = CHUNK - len(part[0])
        part = [jnp.asarray(np.concatenate([x, np.repeat(x[-1:], pad, 0)])) for x in part]
        out.append(np.asarray(chunk(prior, psi0, *part))[:CHUNK - pad])
    return np.concatenate(out)


def arm_of(lay: Layout, theta):
    """(SpatialArm, offsets (n,)) of θ (JAX), its payload as the prior's when not identified."""
    arm = lay.prior
    if lay.links:
        mass, com, I = list(arm.mass), list(arm.com), list(arm.inertia)
        for k, link in enumerate(lay.links):
            mass[link], com[link], I[link] = inertia.to_body(theta[10 * k:10 * k + 10])
        arm = arm.replace(mass=jnp.stack(mass), com=jnp.stack(com), inertia=jnp.stack(I))
    joint, k = _joint_terms(lay, theta)
    arm = arm.replace(damping=joint["damping"], friction=joint["friction"], stribeck=joint["stribeck"],
                      armature=joint["armature"])
    offset = joint["offset"]
    if lay.payload:
        arm = arm.replace(payload_mass=theta[k], payload_com=theta[k + 1:k + 4])
    return arm, offset


def physical(lay: Layout, theta) -> tuple[list, list]:
    """The physical parameters of θ: (names, values (JAX scalars)): per identified link mass,
    com_x..z and the inertia about the com (ixx, iyy, izz, ixy, ixz, iyz); per joint damping,
    friction, (stribeck,) offset (and armature), and the payload."""
    arm, offset = arm_of(lay, theta)
    names, values = [], []
    for link in lay.links:
        name = lay.prior.links[link]
        I = arm.inertia[link]
        names += [f"{name}.{k}" for k in ("mass", "com_x", "com_y", "com_z", "ixx", "iyy", "izz", "ixy", "ixz", "iyz")]
        values += [arm.mass[link], *arm.com[link], I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    for j in range(lay.prior.dof):
        for key, x in (("damping", arm.damping), ("friction", arm.friction),
                       *((("stribeck", arm.stribeck),) if lay.stribeck else ()), ("offset", offset),
                       *((("armature", arm.armature),) if lay.armature else ())):
            names.append(f"{key}_{j + 1}")
            values.append(x[j])
    if lay.payload:
        names += ["payload_mass", "payload_x", "payload_y", "payload_z"]
        values += [arm.payload_mass, *arm.payload_com]
    return names, values


def physical_function(lay: Layout):
    """(names, f): f(θ) the physical parameters' values (k,), compiled."""
    names = []

    def values(th):
        found, out = physical(lay, th)
        names[:] = found  # the names, while tracing
        return jnp.stack(out)
    f = compiled(values, jnp.asarray(lay.theta0))
    return names, f


class Problem:
    """The least-squares problem of one data set: its regressor, and per joint the Gram matrix YⱼᵀYⱼ."""

    def __init__(self, lay: Layout, q, dq, ddq, tau):
        self.lay = lay
        self.Y = regressor(lay.prior, q, dq, ddq)  # (k, n, p)
        self.dq = np.asarray(dq, float)
        self.tau = np.asarray(tau, float)
        self.gram = np.einsum("kjp,kjr->jpr", self.Y, self.Y)
        theta = jnp.asarray(lay.theta0)
        self.psi = compiled(lambda th: psi(lay, th), theta)
        self.dpsi = compiled(jax.jacfwd(lambda th: psi(lay, th)), theta)

    def set_stribeck_speed(self, speed: float) -> None:
        """The problem at another Stribeck speed: only the Stribeck columns change (joint j's own
        row, exp(-(q̇_j/v_s)²) tanh(q̇_j/slip_speed)), so they are rewritten, not re-derived."""
        prior = self.lay.prior.replace(stribeck_speed=jnp.asarray(float(speed)))
        self.lay = dataclasses.replace(self.lay, prior=prior)
        n = prior.dof
        column = 10 * n + JOINT_TERMS.index("stribeck") * n + np.arange(n)
        shape = np.exp(-np.square(self.dq / speed)) * np.tanh(self.dq / float(prior.slip_speed))
        self.Y[:, np.arange(n), column] = shape
        self.gram = np.einsum("kjp,kjr->jpr", self.Y, self.Y)

    def residual(self, theta) -> np.ndarray:
        """τ̂ - τ (k, n) [N m]."""
        return np.einsum("kjp,p->kj", self.Y, np.asarray(self.psi(jnp.asarray(theta)))) - self.tau

    def predict(self, theta) -> np.ndarray:
        return self.residual(theta) + self.tau

    def rms(self, theta) -> np.ndarray:
        return np.sqrt(np.mean(self.residual(theta) ** 2, axis=0))

    def normal(self, theta, inv_sigma):
        """(JᵀJ, Jᵀr, rᵀr) of the residual normalised by σ, J = Y ∂ψ/∂θ."""
        D = np.asarray(self.dpsi(jnp.asarray(theta)))
        r = self.residual(theta) * inv_sigma
        W = np.einsum("j,jpr->pr", inv_sigma ** 2, self.gram)
        g = np.einsum("kjp,kj->p", self.Y, r * inv_sigma)
        return D.T @ W @ D, D.T @ g, float(np.sum(r ** 2))


def solve(problem: Problem, theta, inv_sigma, iterations: int = 100, tol: float = 1e-10):
    """Levenberg–Marquardt from θ: (θ, iterations used, the cost at θ)."""
    lay = problem.lay
    w = 1.0 / lay.scale ** 2
    cost_of = lambda th: float(np.sum((problem.residual(th) * inv_sigma) ** 2) + np.sum(w * (th - lay.theta0) ** 2))
    theta = np.asarray(theta, float)
    A, g, _ = problem.normal(theta, inv_sigma)
    cost = cost_of(theta)
    lam, used = 1e-4, 0
    for used in range(1, iterations + 1):  # noqa: B007 (the iterations used are read after the loop)
        H = A + np.diag(w)
        grad = g + w * (theta - lay.theta0)
        step = np.linalg.solve(H + lam * np.diag(np.diag(H)), -grad)
        trial = theta + step
        with np.errstate(over="ignore", invalid="ignore"):
            trial_cost = cost_of(trial)
        if np.isfinite(trial_cost) and trial_cost < cost:
            done = cost - trial_cost <= tol * cost
            theta, cost, lam = trial, trial_cost, max(lam / 5.0, 1e-12)
            A, g, _ = problem.normal(theta, inv_sigma)
            if done:
                break
        else:
            lam *= 10.0
            if lam > 1e12:
                break
    return theta, used, cost


STRIBECK_SPEEDS = (2.0, 2.0)  # the search's range: from 2 slip speeds to 2 rad/s (m/s)


def stribeck_speed(problem: Problem, theta, inv_sigma, iterations: int = 100, tol: float = 1e-3) -> dict:
    """The Stribeck speed v_s minimising the profile cost P(v_s) = min_θ cost(θ; v_s) (θ re-solved
    at each v_s, the noise levels held): a grid of 9 speeds, log-spaced, then golden-section search
    in ln v_s around the best to `tol`. Its standard error is the profile likelihood's:
    SE(ln v_s) = (P''/2)^-1/2 (P is -2 ln L up to a constant), P'' by central differences. Leaves
    `problem` at the optimum. Returns value, standard error, the solves used and θ there."""
    lower = np.log(STRIBECK_SPEEDS[0] * float(problem.lay.prior.slip_speed))
    upper = np.log(STRIBECK_SPEEDS[1])
    solves = [0]

    def profile(u):
        problem.set_stribeck_speed(np.exp(u))
        th, used, cost = solve(problem, theta, inv_sigma, iterations)
        solves[0] += used
        return cost, th
    grid = np.linspace(lower, upper, 9)
    costs = [profile(u)[0] for u in grid]
    best = int(np.argmin(costs))
    a, b = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    ratio = (np.sqrt(5.0) - 1.0) / 2.0
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = profile(c)[0], profile(d)[0]
    while b - a > tol:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = profile(c)[0]
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = profile(d)[0]
    u = 0.5 * (a + b)
    h = 0.05
    (f_minus, _), (f_plus, _) = profile(u - h), profile(u + h)
    f0, th = profile(u)
    curvature = (f_plus - 2.0 * f0 + f_minus) / h ** 2
    se = float(np.exp(u) / np.sqrt(curvature / 2.0)) if curvature > 0 else float("inf")
    at_bound = min(u - lower, upper - u) < 2 * tol
    return dict(value=float(np.exp(u)), standard_error=se, solves=solves[0], theta=th, at_bound=bool(at_bound),
                range=[float(np.exp(lower)), float(np.exp(upper))])


# A torque log is not believed beyond this share of its own RMS (nor below 1e-6 N m): a fit exact to
# round-off (noiseless torques, an arm that does not move) would otherwise take a zero residual for
# infinite precision, and report standard errors of 1e-6 kg on a mass 44,000 of them off.
NOISE_FLOOR = 1e-3


def _noise(problem: "Problem", theta) -> np.ndarray:
    """Each joint's noise level [N m]: the fit's RMS residual, at least the floor."""
    floor = np.maximum(NOISE_FLOOR * np.sqrt(np.mean(problem.tau ** 2, axis=0)), 1e-6)
    return np.maximum(problem.rms(theta), floor)


def fit(lay: Layout, q, dq, ddq, tau, iterations: int = 100, fit_stribeck_speed: bool = False) -> dict:
    """Identify: θ, its covariance, the noise levels σ (n,) [N m], the poorly excited directions;
    with `fit_stribeck_speed` (a "stribeck" layout) the Stribeck speed too (`stribeck_speed`), and
    the layout at it (`layout`)."""
    problem = Problem(lay, q, dq, ddq, tau)
    sigma = _noise(problem, lay.theta0)
    theta, first, _ = solve(problem, lay.theta0, 1.0 / sigma, iterations)
    sigma = _noise(problem, theta)  # the noise level of each joint, from the fit
    speed = None
    if fit_stribeck_speed and lay.stribeck:
        speed = stribeck_speed(problem, theta, 1.0 / sigma, iterations)
        theta, lay = speed.pop("theta"), problem.lay
        first += speed["solves"]
    theta, second, _ = solve(problem, theta, 1.0 / sigma, iterations)
    sigma = _noise(problem, theta)
    A = problem.normal(theta, 1.0 / sigma)[0]
    cov = np.linalg.inv(A + np.diag(1.0 / lay.scale ** 2))
    cov = 0.5 * (cov + cov.T)
    # the data's information in units of the prior's: eigenvalues below 1 are directions the prior
    # decides more than the data
    S = np.diag(lay.scale)
    value, vector = np.linalg.eigh(S @ A @ S)
    weak = []
    for k in range(min(5, lay.size)):
        v = vector[:, k]
        top = np.argsort(-np.abs(v))[:3]
        weak.append(dict(information=float(value[k]), parameters={lay.names[i]: round(float(v[i]), 4) for i in top}))
    theta = jnp.asarray(theta)
    names, values = physical_function(lay)
    G = np.asarray(compiled(jax.jacfwd(lambda th: jnp.stack(physical(lay, th)[1])), theta)(theta))
    physical_cov = G @ cov @ G.T
    se = np.sqrt(np.maximum(np.diag(physical_cov), 0.0))
    return dict(theta=np.asarray(theta), cov=cov, sigma=sigma, iterations=first + second, problem=problem, layout=lay,
                stribeck_speed=speed,
                covariance=dict(names=list(names), matrix=(0.5 * (physical_cov + physical_cov.T)).tolist()),
                values=dict(zip(names, map(float, values(theta)))), standard_errors=dict(zip(names, map(float, se))),
                prior_values=dict(zip(names, map(float, values(jnp.asarray(lay.theta0))))),
                poorly_excited=weak, unexcited=int(np.sum(value < 1.0)))
