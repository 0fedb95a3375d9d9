"""A zero-phase smoothing differentiator for logged signals on a possibly irregular time grid.

At each sample t_i a polynomial of degree `degree` in (t - t_i) is fitted by least squares to the
2w + 1 samples centred on it (Savitzky–Golay, generalised to uneven steps: the fit uses the actual
time stamps, so jitter does not bias it). Its coefficients are the smoothed value and derivatives at
t_i itself. The window is centred, so the filter has no delay (zero phase) and nothing needs
compensating; a polynomial of degree p passes through it exactly, so the bias on a smooth signal is
O(h^(p+1)) for a window of half-width h. The first and last w samples of a segment, where no centred
window fits, are dropped.
"""
import numpy as np

from diffforce.errors import InputError


def half_width(t: np.ndarray, window: float, degree: int = 2) -> int:
    """w samples each side for a window of `window` seconds at the segment's median step; an
    InputError where the window holds too few samples for a polynomial of `degree` (a time column in
    milliseconds, a window shorter than a few samples), naming the window and the step."""
    step = float(np.median(np.diff(t)))
    w = max(1, int(round(0.5 * window / step)))
    if 2 * w + 1 <= degree:
        raise InputError(f"smoothing window={window:g} s holds {2 * w + 1} samples at the log's median time step of "
                         f"{step:.3g} s, too few for a polynomial of degree {degree}: widen the window, or check that "
                         "column t is in seconds")
    return w


def local_polynomial(t: np.ndarray, x: np.ndarray, w: int, degree: int, derivatives: int):
    """Smoothed derivatives 0..derivatives of x (k,) or (k, m) at the samples w..k-w-1: a list of
    arrays (k - 2w, ...) [x's units per second^order]."""
    if degree < derivatives or 2 * w + 1 <= degree:
        raise InputError(f"smoothing degree={degree} with {2 * w + 1} samples per window: needs degree >= "
                         f"{derivatives} and more samples than the degree (widen the window)")
    k = len(t)
    centre = np.arange(w, k - w)
    index = centre[:, None] + np.arange(-w, w + 1)[None, :]  # (c, 2w+1)
    scale = t[centre + w] - t[centre - w]  # conditions the Vandermonde matrix
    tau = (t[index] - t[centre][:, None]) / scale[:, None]
    V = tau[..., None] ** np.arange(degree + 1)  # (c, W, p+1)
    # least squares per window: coefficients = (VᵀV)⁻¹ Vᵀ x, only the rows needed
    gram = np.einsum("cwi,cwj->cij", V, V)
    rows = np.linalg.solve(gram, np.swapaxes(V, 1, 2))[:, :derivatives + 1]  # (c, d+1, W)
    xs = x[index]  # (c, W, ...)
    out = []
    factorial = 1.0
    for order in range(derivatives + 1):
        factorial *= max(order, 1)
        coeff = np.einsum("cw,cw...->c...", rows[:, order], xs)
        out.append(coeff * factorial / scale.reshape(-1, *([1] * (x.ndim - 1))) ** order)
    return out


def samples(segments, window: float = 0.04, degree: int = 2, smooth_velocity: bool = True) -> dict:
    """The regression's samples of segments (logs.Segment): t, q, dq, ddq, tau (k, n) and the
    forces, each segment's ends trimmed. q̈ is the local fit's slope of the logged q̇ (degree
    `degree`), q̇ its value where smooth_velocity (else as logged); without logged velocities both
    come from q (a fit of degree + 1). Segments shorter than a window are skipped."""
    out = {key: [] for key in ("t", "q", "dq", "ddq", "tau")}
    forces, files = {}, []
    for seg in segments:
        if len(seg.t) < 3:
            continue
        w = half_width(seg.t, window, degree + (seg.dq is None))
        if len(seg.t) < 2 * w + 1 + degree:
            continue
        if seg.dq is None:
            _, dq, ddq = local_polynomial(seg.t, seg.q, w, degree + 1, 2)
        else:
            dq_s, ddq = local_polynomial(seg.t, seg.dq, w, degree, 1)
            dq = dq_s if smooth_velocity else seg.dq[w:len(seg.t) - w]
        keep = slice(w, len(seg.t) - w)
        for key, value in (("t", seg.t[keep]), ("q", seg.q[keep]), ("dq", dq), ("ddq", ddq), ("tau", seg.tau[keep])):
            out[key].append(value)
        for name, value in seg.force.items():
            forces.setdefault(name, []).append(value[keep])
        files.append((seg.file, len(seg.t[keep])))
    if not out["t"]:
        return None
    result = {key: np.concatenate(value) for key, value in out.items()}
    result["force"] = {k: np.concatenate(v) for k, v in forces.items() if len(v) == len(out["t"])}
    result["segments"] = files
    return result
