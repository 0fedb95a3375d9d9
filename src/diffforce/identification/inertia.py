"""Link inertial parameters in the log-Cholesky parametrisation (Rucker & Wensing, "Smooth
parameterization of rigid-body inertia", IEEE RA-L 2022): physically consistent by construction.

A body's pseudo-inertia J = [[Σ, h], [hᵀ, m]] (Σ = ∫ρ r rᵀ about the link frame's origin, h = m c,
m the mass) is positive definite exactly when the body is physical (m > 0, inertia positive definite,
the triangle inequalities strict). Writing J = U Uᵀ with

    U = e^α [[e^d1, s12, s13, t1],
             [0,    e^d2, s23, t2],
             [0,    0,    e^d3, t3],
             [0,    0,    0,    1 ]]

makes every θ = (α, d1, d2, d3, s12, s13, s23, t1, t2, t3) ∈ R¹⁰ a physical body and every physical
body one θ: m = e^{2α}, the centre of mass c = t [m], and Σ follows. α and d are logarithms, s and t
lengths [m].
"""
import jax.numpy as jnp
import numpy as np

NAMES = ("alpha", "d1", "d2", "d3", "s12", "s13", "s23", "t1", "t2", "t3")


def to_body(theta):
    """(mass, com (3,), inertia about the com (3, 3)) of θ (10,) (JAX)."""
    a, d1, d2, d3, s12, s13, s23, t1, t2, t3 = (theta[i] for i in range(10))
    e = jnp.exp
    top = jnp.array([[e(d1), s12, s13], [0.0, e(d2), s23], [0.0, 0.0, e(d3)]])
    t = jnp.stack([t1, t2, t3])
    m = e(2.0 * a)
    # Σ = e^{2α} (T Tᵀ + t tᵀ) for U's blocks T (upper 3×3) and t
    sigma = m * (top @ top.T + jnp.outer(t, t))
    about_origin = jnp.trace(sigma) * jnp.eye(3) - sigma
    inertia = about_origin - m * (jnp.dot(t, t) * jnp.eye(3) - jnp.outer(t, t))
    return m, t, inertia


def from_body(mass: float, com, inertia, floor: float = 1e-9) -> np.ndarray:
    """θ (10,) of a body (NumPy); a body on the boundary of consistency (a point mass, a thin rod)
    is moved inside it by `floor` times its trace."""
    c, I = np.asarray(com, float), np.asarray(inertia, float)
    I = 0.5 * (I + I.T)
    sigma_c = 0.5 * np.trace(I) * np.eye(3) - I  # about the com
    sigma_c = sigma_c + (floor * max(np.trace(sigma_c), 1e-12)) * np.eye(3)
    J = np.zeros((4, 4))
    J[:3, :3] = sigma_c + mass * np.outer(c, c)
    J[:3, 3] = J[3, :3] = mass * c
    J[3, 3] = mass
    P = np.eye(4)[::-1]
    U = P @ np.linalg.cholesky(P @ J @ P) @ P  # upper triangular, J = U Uᵀ
    alpha = np.log(U[3, 3])
    Ub = U / U[3, 3]
    return np.array([alpha, *np.log(np.diag(Ub)[:3]), Ub[0, 1], Ub[0, 2], Ub[1, 2], *Ub[:3, 3]])
