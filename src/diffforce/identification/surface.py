"""The surface's spring from a contact segment: k_e, b_e and the plane's offset, from the logged
force and the tool point's motion (forward kinematics of the logged q, q̇).

An equation-error fit of the spring law along the logged motion (not an output-error fit through a
simulated rollout): for a plane {x : n·x = offset} with the environment on the -n side of it,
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
    return dict(k_e=float(k_e), b_e=float(b_e), offset=float(offset), normal=n.tolist(),
                standard_errors=dict(k_e=float(np.sqrt(cov[1, 1])), b_e=float(np.sqrt(cov[2, 2])),
                                     offset=float(np.sqrt(grad @ cov @ grad))),
                rms_force=float(np.sqrt(np.mean(resid ** 2))), contact_samples=int(contact.sum()),
                method="equation error: the spring law fitted along the logged motion")
