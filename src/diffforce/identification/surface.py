"""The surface's spring from a contact segment: k_e, b_e and the plane's offset (and its friction
coefficient μ where the tool slides), from the logged force, the tool point's motion and the joint
torques.

Two fits. `output_error` (the default, `method = "output_error"`) simulates the arm under the logged
torques through the project's plant and fits the simulated force to the logged one, differentiating
the rollout (below). It starts from `fit`, an equation-error fit of the spring law along the logged
motion: for a plane {x : n·x = offset} with the environment on the -n side of it,
penetration d = offset - n·p - tip_radius and the law f_n = k_e d + b_e ḋ holds on every sample in
contact. That is linear in (k_e, k_e·offset, b_e):

    f_n = k_e·offset - k_e (n·p + r) - b_e n·ṗ

solved by least squares over the samples whose force exceeds `threshold` (in contact), with
standard errors σ² (XᵀX)⁻¹ (σ from the residual), the offset's by the delta method. The force is
the log's f_n, or the wrist force's component along n (fx, fy, fz: the force the surface exerts
on the tool, in world axes).
"""
import jax
import jax.numpy as jnp
import numpy as np

from diffforce.errors import InputError
from diffforce.physics import spatial


def normal_force(force: dict, normal) -> np.ndarray | None:
    if "f_n" in force:
        return force["f_n"]
    if all(k in force for k in ("fx", "fy", "fz")):
        return np.stack([force["fx"], force["fy"], force["fz"]], axis=1) @ np.asarray(normal, float)
    return None


def fit(arm: spatial.SpatialArm, q, dq, f_n, normal=(0.0, 0.0, 1.0), threshold: float | None = None) -> dict:
    """k_e [N/m], b_e [N s/m], offset [m] with standard errors, the RMS force error [N] and the
    number of contact samples."""
    n = np.asarray(normal, float)
    if n.shape != (3,) or not np.linalg.norm(n) > 0:
        raise InputError(f"surface normal={list(np.ravel(normal))!r}: must be 3 numbers, not all 0")
    n = n / np.linalg.norm(n)
    f_n = np.asarray(f_n, float)
    threshold = 0.05 * np.max(np.abs(f_n)) if threshold is None else threshold
    contact = f_n > threshold
    if contact.sum() < 10:
        raise InputError(f"surface: {int(contact.sum())} samples with force above {threshold:g} N: a contact segment "
                         "needs at least 10 (lower surface.threshold, or log a press)")
    point = jax.jit(jax.vmap(lambda x, v: (spatial.tool_pose(arm, x)[1], spatial.tool_jacobian(arm, x)[:3] @ v)))
    p, v = (np.asarray(a) for a in point(jnp.asarray(q[contact]), jnp.asarray(dq[contact])))
    height = p @ n + float(arm.tip_radius)
    rate = v @ n
    X = np.stack([np.ones_like(height), -height, -rate], axis=1)
    y = f_n[contact]
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    a, k_e, b_e = coef
    resid = y - X @ coef
    dof = max(len(y) - 3, 1)
    cov = (resid @ resid / dof) * np.linalg.inv(X.T @ X)
    offset = a / k_e
    grad = np.array([1.0 / k_e, -a / k_e ** 2, 0.0])  # d offset / d (a, k_e, b_e)
    G = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], grad])  # d (k_e, b_e, offset) / d (a, k_e, b_e)
    return dict(k_e=float(k_e), b_e=float(b_e), offset=float(offset), normal=n.tolist(),
                standard_errors=dict(k_e=float(np.sqrt(cov[1, 1])), b_e=float(np.sqrt(cov[2, 2])),
                                     offset=float(np.sqrt(grad @ cov @ grad))),
                covariance=dict(names=["k_e", "b_e", "offset"], matrix=(G @ cov @ G.T).tolist()),
                rms_force=float(np.sqrt(np.mean(resid ** 2))), contact_samples=int(contact.sum()), threshold=float(threshold),
                method="equation error: the spring law fitted along the logged motion")


def _window_force(arm, normal, params, q0, dq0, tau, h, substeps: int, vector: bool = False):
    """f_n (w,) at each sample of one window (with `vector` the force on the tool (w, 3), world
    axes), simulated from (q0, q̇0) under the logged torques τ (w, n) held over each step h (w,): the
    project's plant (the spatial system's field: the arm's forward dynamics with the tip's contact)
    integrated by RK4 in `substeps` steps per sample. params: k_e, b_e, offset and, when 4, μ."""
    from types import SimpleNamespace

    from diffforce.physics import contact as contact_lib
    from diffforce.physics import solids
    from diffforce.physics.plant import Plant
    from diffforce.simulation.integrators import rk4
    from diffforce.simulation.system import system_of
    k_e, b_e, offset, *mu = params
    plant = Plant(arm, solids.HalfSpace(normal, offset), contact_lib.environment(k_e, b_e, mu[0] if mu else None))
    system = SimpleNamespace(plant=plant)
    kind = system_of(arm)  # the spatial system: its contact and its forward dynamics

    def step(state, inputs):
        q, dq = state
        torque, dt = inputs
        contact = kind.measure(system, q, dq)
        f_n = contact.force if vector else contact.normal_force
        field = kind.field(system, torque, None)
        for _ in range(substeps):
            q, dq = rk4(field, 0.0, q, dq, dt / substeps, as_loop=True)
        return (q, dq), f_n
    return jax.lax.scan(step, (q0, dq0), (tau, h))[1]


def sliding_friction(arm: spatial.SpatialArm, q, dq, force, normal, contact, slip_speed: float = 1e-3) -> float:
    """μ by equation error, the output-error fit's start: Σ|f_t| / Σ f_n over the samples in
    contact where the tool slides (tangential speed above 10 slip speeds)."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    velocity = jax.jit(jax.vmap(lambda x, v: spatial.tool_jacobian(arm, x)[:3] @ v))
    v = np.asarray(velocity(jnp.asarray(q[contact]), jnp.asarray(dq[contact])))
    f = np.asarray(force, float)[contact]
    f_n = f @ n
    slides = np.linalg.norm(v - np.outer(v @ n, n), axis=1) > 10 * slip_speed
    if slides.sum() < 10:
        raise InputError(f"surface.mu: the tool slides in {int(slides.sum())} contact samples (tangential speed above "
                         f"{10 * slip_speed:g} m/s); fitting μ needs at least 10 (log a wipe, not a press)")
    f_t = np.linalg.norm(f - np.outer(f_n, n), axis=1)
    return float(np.sum(f_t[slides]) / np.sum(f_n[slides]))


def output_error(arm: spatial.SpatialArm, t, q, dq, tau, f_n, start: dict, normal=(0.0, 0.0, 1.0),
                 offsets=None, window: int = 100, substeps: int = 1, iterations: int = 30, force=None,
                 mu: bool = False) -> dict:
    """k_e, b_e and the plane's offset (with `mu`, the surface's friction coefficient μ too) by
    output error: the force of the arm simulated under the logged torques, against the logged f_n
    (with `mu`, against the logged force vector `force` (k, 3), whose tangential part is what
    measures μ), by Levenberg–Marquardt from the equation-error fit `start`. The contact samples are
    cut into windows of `window` samples, each simulated from its logged first state (multiple
    shooting: an arm driven open loop by measured torques drifts); the residual's Jacobian is the
    rollout's forward-mode derivative. Standard errors σ² (JᵀJ)⁻¹."""
    n = jnp.asarray(normal, float) / np.linalg.norm(normal)
    threshold = start.get("threshold", 0.05 * np.max(np.abs(f_n)))
    contact = np.asarray(f_n) > threshold
    dt = np.diff(np.asarray(t, float), append=np.nan)
    steady = dt < 5 * np.nanmedian(dt)  # no gap (a segment's end) inside a window
    starts, k = [], 0
    while k + window <= len(t):  # disjoint windows in contact
        if contact[k:k + window].all() and steady[k:k + window - 1].all():
            starts.append(k)
            k += window
        else:
            k += 1
    if not starts:
        raise InputError(f"surface: no {window} consecutive samples in contact (force above {threshold:g} N) for the "
                         "output-error fit (log a longer press, or lower surface.window)")
    rows = np.array([np.arange(k, k + window) for k in starts])
    tau = np.asarray(tau, float) - (0.0 if offsets is None else np.asarray(offsets, float))
    q0, dq0 = jnp.asarray(np.asarray(q)[rows[:, 0]]), jnp.asarray(np.asarray(dq)[rows[:, 0]])
    T, H = jnp.asarray(tau[rows]), jnp.asarray(dt[rows])
    keys = ["k_e", "b_e", "offset"]
    p0 = [start["k_e"], max(start.get("b_e", 0.0), 0.0), start["offset"]]
    scale = [abs(p0[0]), max(abs(p0[1]), 1.0), 1e-3]  # a step of 1 in each: comparable changes
    if mu:
        if force is None:
            raise InputError("surface.mu = true needs the wrist force fx, fy, fz in the logs: the tangential force "
                             "is what measures μ (f_n alone does not)")
        F = np.asarray(force, float)[rows]
        keys.append("mu")
        p0.append(sliding_friction(arm, np.asarray(q), np.asarray(dq), force, normal, contact))
        scale.append(max(p0[-1], 0.05))
    else:
        F = np.asarray(f_n, float)[rows]
    p0, scale = np.asarray(p0), np.asarray(scale)

    def simulated(x):
        p = jnp.asarray(x) * scale
        one = lambda a, b, c, d: _window_force(arm, n, tuple(p), a, b, c, d, substeps, vector=mu)
        return jax.vmap(one)(q0, dq0, T, H)
    resid = jax.jit(lambda x: (simulated(x) - F).ravel())
    jac = jax.jit(jax.jacfwd(lambda x: (simulated(x) - F).ravel()))
    x = p0 / scale
    r = np.asarray(resid(x))
    cost, lam = r @ r, 1e-3
    for _ in range(iterations):
        J = np.asarray(jac(x))
        A, g = J.T @ J, J.T @ r
        step = np.linalg.solve(A + lam * np.diag(np.diag(A)), -g)
        r_new = np.asarray(resid(x + step))
        if np.isfinite(r_new).all() and r_new @ r_new < cost:
            done = cost - r_new @ r_new <= 1e-10 * cost
            x, r, cost, lam = x + step, r_new, r_new @ r_new, max(lam / 5, 1e-12)
            if done:
                break
        else:
            lam *= 10
            if lam > 1e10:
                break
    J = np.asarray(jac(x))
    sigma2 = cost / max(len(r) - len(keys), 1)
    cov = sigma2 * np.linalg.inv(J.T @ J) * np.outer(scale, scale)
    values = dict(zip(keys, map(float, x * scale)))
    se = dict(zip(keys, map(float, np.sqrt(np.diag(cov)))))
    return dict(**values, standard_errors=se, covariance=dict(names=keys, matrix=cov.tolist()),
                rms_force=float(np.sqrt(cost / len(r))), windows=len(starts), window_samples=window)
