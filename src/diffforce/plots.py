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
