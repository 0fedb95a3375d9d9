"""Figures: responses against time in the layout of the seed's Figs. 9.2.7 and 9.3.2."""
import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def stamp(fig) -> None:
    """Record the software that made the figure (SPEC §8: the JAX version with every figure)."""
    fig.text(0.995, 0.005, f"diffforce · JAX {jax.__version__} · float64", ha="right", va="bottom", fontsize=6, color="0.5")


def response_axes(title: str):
    fig, (ax_v, ax_f) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    fig.suptitle(title, fontsize=11)
    ax_v.set_ylabel("tangent position v [m]")
    ax_f.set_ylabel("normal force $f_n$ [N]")
    ax_f.set_xlabel("time t [s]")
    for ax in (ax_v, ax_f):
        ax.grid(alpha=0.3)
    return fig, (ax_v, ax_f)


def plot_traces(axes, traj, label: str, style: dict | None = None, desired: bool = True) -> None:
    ax_v, ax_f = axes
    t = np.asarray(traj["t"])
    style = style or {}
    ax_v.plot(t, np.asarray(traj["v"]), label=f"v {label}".strip(), **style)
    ax_f.plot(t, np.asarray(traj["f_n"]), label=f"$f_n$ {label}".strip(), **style)
    if desired:
        ax_v.plot(t, np.asarray(traj["v_d"]), "k--", lw=1, label="desired $v_d$")
        ax_f.plot(t, np.asarray(traj["f_d"]), "k--", lw=1, label="desired $f_d$")


def save(fig, path) -> None:
    for ax in fig.axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
    stamp(fig)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_response(traj, title: str, path) -> None:
    """Tangent position and normal force against time, desired values dashed."""
    fig, axes = response_axes(title)
    plot_traces(axes, traj, "", {"color": "C0", "lw": 1.6})
    save(fig, path)


def plot_loss_history(history, task: str, path) -> None:
    """Loss against iteration (log scale); rejected steps marked."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    steps = [h["step"] for h in history]
    ax.semilogy(steps, [h["loss"] for h in history], "C0-", lw=1.5, label="loss J")
    rejected = [h for h in history if h.get("rejected")]
    if rejected:
        ax.semilogy([h["step"] for h in rejected], [h["loss"] for h in rejected], "rx", label="rejected step (non-finite)")
    best = min(history, key=lambda h: h["loss"])
    ax.axhline(best["loss"], color="0.5", ls=":", lw=1, label=f"best J = {best['loss']:.4g}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss J [-]")
    ax.set_title(f"Tuning {task}: loss against iteration")
    ax.grid(alpha=0.3, which="both")
    save(fig, path)


def plot_tuning_responses(task, initial_gains, final_gains, path) -> None:
    """Responses before and after tuning, one column per plant of the batch."""
    from .rollouts import rollout
    before, after = (jax.jit(jax.vmap(rollout))(task.plants(g)) for g in (initial_gains, final_gains))
    n = task.n_plants
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 5.5), sharex=True, squeeze=False)
    fmt = lambda g: ", ".join(f"{k}={v:.3g}" for k, v in zip(task.gains, np.asarray(g)))
    fig.suptitle(f"Tuning {task.name}: before ({fmt(initial_gains)})\nafter ({fmt(final_gains)})", fontsize=10)
    for i in range(n):
        label = ", ".join(f"{k}={float(v[i]):g}" for k, v in task.batch.items()) or task.base.name
        ax_v, ax_f = axes[0, i], axes[1, i]
        t = np.asarray(before["t"][i])
        for traj, style, name in ((before, dict(color="C3", lw=1.2), "before"), (after, dict(color="C0", lw=1.6), "after")):
            ax_v.plot(t, np.asarray(traj["v"][i]), label=name, **style)
            ax_f.plot(t, np.asarray(traj["f_n"][i]), label=name, **style)
        ax_v.plot(t, np.asarray(before["v_d"][i]), "k--", lw=1, label="desired")
        ax_f.plot(t, np.asarray(before["f_d"][i]), "k--", lw=1, label="desired")
        ax_v.set_title(label, fontsize=9)
        ax_f.set_xlabel("time t [s]")
        for ax in (ax_v, ax_f):
            ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("tangent position v [m]")
    axes[1, 0].set_ylabel("normal force $f_n$ [N]")
    save(fig, path)


def plot_settling(curve, jump_after, scenario: str, channel: str, metric: str, k_e_model: float, path) -> None:
    """t_s against k_e (log axis) with its derivative as the sensitivity dt_s/d ln k_e; jumps marked."""
    k, ts, ok = curve["k_e"], curve["t_s"], curve["settled"]
    fig, (ax, ax_d) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    what = "settling time (2 % band)" if metric == "step" else "tracking-error settling time"
    fig.suptitle(f"{scenario}: {channel} {what} against plant stiffness\n(controller assumes k_e = {k_e_model:g} N/m)", fontsize=10)
    ax.semilogx(k[ok], ts[ok], "C0.-", ms=3, lw=1, label="$t_s$")
    if (~ok).any():
        ax.semilogx(k[~ok], np.full((~ok).sum(), np.nanmax(np.where(ok, ts, np.nan)) if ok.any() else 0), "rx", label="never settles")
    ax_d.semilogx(k[ok], (k * curve["dts_dke"])[ok], "C1.-", ms=3, lw=1, label=r"exact $k_e\,dt_s/dk_e$ (implicit function theorem)")
    for i in np.flatnonzero(jump_after):
        for a in (ax, ax_d):
            a.axvspan(k[i], k[i + 1], color="C3", alpha=0.25, lw=0, label="jump (peak enters/leaves band)" if i == np.flatnonzero(jump_after)[0] else None)
    ax.set_ylabel("$t_s$ [s]")
    ax_d.set_ylabel(r"$dt_s/d\ln k_e$ [s]")
    ax_d.set_xlabel("plant environment stiffness $k_e$ [N/m]")
    for a in (ax, ax_d):
        a.grid(alpha=0.3, which="both")
    save(fig, path)
