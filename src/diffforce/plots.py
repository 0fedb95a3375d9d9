"""Figures, drawn from results (trajectories, tuning results, curves, sweep tables): nothing here
simulates. Responses against time follow the layout of the seed's Figs. 9.2.7 and 9.3.2."""
import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diffforce import _io  # noqa: E402


def stamp(fig, dtype: str = "float64") -> None:
    """Record the software and precision that made the figure (docs/spec.md §8)."""
    fig.text(0.995, 0.005, f"diffforce · JAX {jax.__version__} · {dtype}", ha="right", va="bottom", fontsize=6, color="0.5")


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


def save(fig, path, dtype: str = "float64") -> None:
    for ax in fig.axes:
        if ax.get_legend_handles_labels()[0] and ax.get_legend() is None:  # a legend placed by hand stays
            ax.legend(fontsize=8, loc="best")
    stamp(fig, dtype)
    if not any(ax.name == "3d" for ax in fig.axes):  # a figure with a 3-D panel sets its spacing by hand
        fig.tight_layout()
    _io.save_figure(fig, path, dpi=120)
    plt.close(fig)


def plot_response(traj, title: str, path, drawing: dict | None = None) -> None:
    """Tangent position and normal force against time, desired values dashed; with `drawing`, the
    arm and the surface at a few instants beside them (plot_arm)."""
    if drawing is None:
        fig, axes = response_axes(title)
    else:
        fig = plt.figure(figsize=(11.5, 5.5))
        grid = fig.add_gridspec(2, 2, width_ratios=(1.35, 1))
        ax_v = fig.add_subplot(grid[0, 0])
        ax_f = fig.add_subplot(grid[1, 0], sharex=ax_v)
        axes = (ax_v, ax_f)
        fig.suptitle(title, fontsize=11)
        ax_v.set_ylabel("tangent position v [m]")
        ax_f.set_ylabel("normal force $f_n$ [N]")
        ax_f.set_xlabel("time t [s]")
        for ax in axes:
            ax.grid(alpha=0.3)
        plot_arm(fig.add_subplot(grid[:, 1]), drawing)
    plot_traces(axes, traj, "", {"color": "C0", "lw": 1.6})
    save(fig, path)


def plot_arm(ax, drawing: dict) -> None:
    """The arm at a few instants: drawing["links"] (frames, joints + 1, 2) positions of the base,
    the joints and the end effector [m] at drawing["times"] [s]; drawing["surface"] (k, 2) points of
    the surface [m], the environment on the side drawing["inside"] (a point [m]) lies on."""
    surface = np.asarray(drawing["surface"])
    ax.plot(surface[:, 0], surface[:, 1], color="0.35", lw=2.5, label="surface", solid_capstyle="butt")
    _environment_label(ax, surface, np.asarray(drawing["inside"]))
    links, times = np.asarray(drawing["links"]), np.asarray(drawing["times"])
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, len(times)))
    for pts, t, c in zip(links, times, colors):
        ax.plot(pts[:, 0], pts[:, 1], "-o", color=c, lw=2, ms=4, label=f"t = {t:g} s")
        ax.plot(*pts[-1], "s", color=c, ms=6)
    ax.plot(0, 0, "k^", ms=10, label="base")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m] (gravity along −y)")
    ax.set_title("arm and surface", fontsize=10)
    ax.grid(alpha=0.3)


def _environment_label(ax, surface: np.ndarray, inside: np.ndarray) -> None:
    """"environment (spring k_e)" along the surface, just off it on the side of the point `inside`:
    written parallel to the surface, it never crosses it; the axes are widened to hold it."""
    fine = np.concatenate([a + np.linspace(0.0, 1.0, 50, endpoint=False)[:, None] * (b - a)
                           for a, b in zip(surface[:-1], surface[1:])] + [surface[-1:]])
    surface = fine  # its point nearest `inside`, also between the points given
    i = int(np.argmin(np.linalg.norm(surface - inside, axis=1)))
    a, b = surface[max(i - 1, 0)], surface[min(i + 1, len(surface) - 1)]
    tangent = (b - a) / np.linalg.norm(b - a)
    normal = np.array([-tangent[1], tangent[0]])
    normal *= np.sign(normal @ (inside - surface[i])) or 1.0
    angle = np.degrees(np.arctan2(tangent[1], tangent[0]))
    angle = (angle + 90.0) % 180.0 - 90.0  # never upside down
    up = np.array([-np.sin(np.radians(angle)), np.cos(np.radians(angle))])  # the text's own up, once rotated
    ax.text(*(surface[i] + 0.05 * normal), "environment (spring $k_e$)", color="0.35", fontsize=8, style="italic",
            rotation=angle, rotation_mode="anchor", ha="center", va="bottom" if normal @ up > 0 else "top")
    ax.plot(*(surface[i] + 0.3 * normal), alpha=0.0)  # room for it inside the axes


def plot_robot_response(traj, title: str, path, drawing: dict) -> None:
    """A spatial arm's rollout: the arm in 3-D at a few instants with the surface (drawing: "links"
    (frames, joints + 2, 3) base, joint origins and tool point [m], "times" [s], "surface" (k, k, 3)
    a grid of points on the surface's patch drawn, "path" (k, 3) the tool point's path); beside it the joint
    positions, the normal force and the tool's height and tangent error."""
    fig = plt.figure(figsize=(13.5, 7.5))
    grid = fig.add_gridspec(3, 2, width_ratios=(1.1, 1), hspace=0.35, wspace=0.28, left=0.02, right=0.93, top=0.91,
                            bottom=0.08)
    fig.suptitle(title, fontsize=11)
    t = np.asarray(traj["t"])
    n = sum(1 for k in traj if k.startswith("q") and k[1:].isdigit())
    ax_q = fig.add_subplot(grid[0, 1])
    for i in range(n):
        ax_q.plot(t, np.asarray(traj[f"q{i + 1}"]), lw=1.2, label=f"$q_{i + 1}$")
    ax_q.set_ylabel("joint position [rad]")
    ax_q.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)  # beside, never on a curve
    ax_f = fig.add_subplot(grid[1, 1], sharex=ax_q)
    ax_f.plot(t, np.asarray(traj["f_n"]), "C0", lw=1.5, label="$f_n$")
    if np.any(np.asarray(traj["f_d"]) != 0):
        ax_f.plot(t, np.asarray(traj["f_d"]), "C0--", lw=1, label="$f_d$")
    ax_f.set_ylabel("normal force [N]")
    ax_h = fig.add_subplot(grid[2, 1], sharex=ax_q)
    ax_h.plot(t, 1e3 * np.asarray(traj["h"]), "C2", lw=1.5, label="tip height above the surface h")
    ax_h.plot(t, 1e3 * np.asarray(traj["e_t"]), "C3", lw=1.2, label="tangent error $e_t$")
    ax_h.set_ylabel("height h, tangent error $e_t$ [mm]")
    ax_h.set_xlabel("time t [s]")
    ax_h.legend(fontsize=8, loc="best")
    for ax in (ax_q, ax_f, ax_h):
        ax.grid(alpha=0.3)
    saturated = [i + 1 for i in range(n) if np.any(np.asarray(traj[f"sat{i + 1}"]) > 0)]
    if saturated:
        seconds = ", ".join(f"{i}: {np.sum(np.asarray(traj[f'sat{i}'])) * (t[1] - t[0]):.3g} s" for i in saturated)
        ax_q.set_title(f"effort limit reached (joint: time) {seconds}", fontsize=8, color="C3")

    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    patch = np.asarray(drawing["surface"])
    ax3.plot_surface(patch[..., 0], patch[..., 1], patch[..., 2], color="0.6", alpha=0.3, edgecolor="0.45", lw=0.3,
                     rstride=4, cstride=4, shade=False)
    corners = patch.reshape(-1, 3)
    path_ = np.asarray(drawing["path"])
    ax3.plot(path_[:, 0], path_[:, 1], path_[:, 2], color="C3", lw=1, label="tool path")
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, len(drawing["times"])))
    for pts, when, c in zip(np.asarray(drawing["links"]), drawing["times"], colors):
        ax3.plot(pts[:, 0], pts[:, 1], pts[:, 2], "-o", color=c, lw=2, ms=3, label=f"t = {round(when, 3):g} s")
    ax3.scatter([0], [0], [0], marker="^", color="k", s=40, label="base")
    everything = np.concatenate([np.asarray(drawing["links"]).reshape(-1, 3), corners])
    centre, radius = everything.mean(axis=0), 0.55 * np.max(np.ptp(everything, axis=0))
    ax3.set_xlim(centre[0] - radius, centre[0] + radius)
    ax3.set_ylim(centre[1] - radius, centre[1] + radius)
    ax3.set_zlim(max(centre[2] - radius, everything[:, 2].min() - 0.05), centre[2] + radius)
    ax3.set_box_aspect((1, 1, 1))
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.set_title("arm (joint origins and tool point) at instants of distinct poses,\nand the surface (grey)", fontsize=10)
    ax3.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=3)
    save(fig, path)


def plot_loss_history(history, task: str, path) -> None:
    """Loss at every evaluation (log scale): L-BFGS's accepted points joined, its line-search trials
    that were not accepted, CMA-ES's loss values (the default tuner's searches) and rejected
    (non-finite) evaluations marked."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    accepted = [h for h in history if h.get("accepted", True) and not h.get("rejected")]
    ax.semilogy([h["evaluation"] for h in accepted], [h["loss"] for h in accepted], "C0.-", lw=1.5, ms=4,
                label="accepted point")
    trials = [h for h in history if not h.get("accepted", True) and not h.get("rejected") and h.get("kind") != "search"]
    if trials:
        ax.semilogy([h["evaluation"] for h in trials], [h["loss"] for h in trials], "o", mfc="none", color="0.45", ms=4,
                    label="line-search trial, not accepted")
    search = [h for h in history if h.get("kind") == "search" and not h.get("rejected")]
    if search:
        ax.semilogy([h["evaluation"] for h in search], [h["loss"] for h in search], ".", color="C1", ms=3, alpha=0.6,
                    label="CMA-ES sample (loss value only)")
    rejected = [h for h in history if h.get("rejected")]
    if rejected:
        ymin = min(h["loss"] for h in accepted)
        ax.semilogy([h["evaluation"] for h in rejected], [ymin] * len(rejected), "rx", label="rejected (non-finite)")
    best = min(accepted + search, key=lambda h: h["loss"])
    ax.axhline(best["loss"], color="0.5", ls=":", lw=1, label=f"best J = {best['loss']:.4g}")
    ax.set_xlabel("evaluation (of value and gradient, or of the loss alone in a CMA-ES phase)")
    ax.set_ylabel("loss J [-]")
    ax.set_title(f"Tuning {task}: loss at every evaluation", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    save(fig, path)


def plot_tuning_responses(task, initial_gains, final_gains, before, after, path) -> None:
    """Responses before and after tuning (`Task.trajectories` of the initial and final values), one
    panel pair per plant of the batch (three per row): the tangent position, or for a path in the
    surface's plane (a spatial arm's lateral reference moves) the tool's path seen from above, and
    the normal force."""
    n = task.n_plants
    cols, rows = min(n, 3), -(-n // 3)
    from_above = "c2_d" in before and float(np.ptp(np.asarray(before["c2_d"]))) > 0
    fig, axes = plt.subplots(2 * rows, cols, figsize=(4.2 * cols, 2.9 * 2 * rows) if not from_above
                             else (4.2 * cols, 3.6 * 2 * rows), sharex=not from_above, squeeze=False)
    log = task.log_scaled
    from diffforce.simulation.parameters import table
    units = {name: field.unit for name, field in table(task.base).items()}
    value = lambda name, v, digits: f"{name} = {v:.{digits}g}" + (f" {units[name]}" if units.get(name) else "")

    def fmt(g):
        g = np.asarray(g)
        text = ", ".join(value(k, v, 3) for k, v, is_gain in zip(task.gains, g, log) if is_gain)
        return text + (f" and {int((~log).sum())} reference knots" if (~log).any() else "")

    # wrapped to the figure's width (about 30 characters per panel column): ten gains do not fit one line
    import textwrap
    width = max(60, 34 * cols)
    lines = [*textwrap.wrap(f"Tuning {task.name}: before ({fmt(initial_gains)})", width),
             *textwrap.wrap(f"after ({fmt(final_gains)})", width)]
    fig.suptitle("\n".join(lines), fontsize=10)
    shaped = bool((~log).any())
    for i in range(n):
        label = ", ".join(value(k, float(v[i]), 4) for k, v in task.batch.items()) or task.base.name
        ax_v, ax_f = axes[2 * (i // 3), i % 3], axes[2 * (i // 3) + 1, i % 3]
        t = np.asarray(before["t"][i])
        for traj, style, name in ((before, dict(color="C3", lw=1.2), "before"), (after, dict(color="C0", lw=1.6), "after")):
            if from_above:
                ax_v.plot(1e3 * np.asarray(traj["c1"][i]), 1e3 * np.asarray(traj["c2"][i]), label=name, **style)
            else:
                ax_v.plot(t, np.asarray(traj["v"][i]), label=name, **style)
            ax_f.plot(t, np.asarray(traj["f_n"][i]), label=name, **style)
        if from_above:
            ax_v.plot(1e3 * np.asarray(before["c1_d"][i]), 1e3 * np.asarray(before["c2_d"][i]), "k--", lw=1, label="desired")
            ax_v.set_aspect("equal", adjustable="datalim")
            ax_v.set_xlabel("$c_1$ [mm]", fontsize=8)
        else:
            ax_v.plot(t, np.asarray(before["v_d"][i]), "k--", lw=1, label="desired")
        ax_f.plot(t, np.asarray(before["f_d"][i]), "k--", lw=1, label="desired" + (" before" if shaped else ""))
        if shaped:
            ax_f.plot(t, np.asarray(after["f_d"][i]), ":", color="C2", lw=1.4, label="desired after (shaped)")
        ax_v.set_title(label, fontsize=9)
        for ax in (ax_v, ax_f):
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    for r in range(rows):
        axes[2 * r, 0].set_ylabel("tool path from above, $c_2$ [mm]" if from_above else "tangent position v [m]")
        axes[2 * r + 1, 0].set_ylabel("normal force $f_n$ [N]")
    for j in range(n, rows * cols):  # empty cells of the last row
        axes[2 * (j // 3), j % 3].set_visible(False)
        axes[2 * (j // 3) + 1, j % 3].set_visible(False)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=8)
    save(fig, path)


JUMP_POINTS = 5  # the fewest k_e samples on which a jump of t_s is told from its slope between them


def shaded_jumps(curve) -> np.ndarray:
    """The intervals [k_i, k_i+1] the settling figure shades as a jump: where settling is gained or
    lost, and, on curves of at least JUMP_POINTS samples, where SettlingCurve.jumps finds one (on
    fewer, every interval spans so much of k_e that the slope cannot tell a jump from a bend)."""
    lost = curve.settled[1:] != curve.settled[:-1]
    return lost | curve.jumps() if len(curve.k_e) >= JUMP_POINTS else lost


def plot_settling(curve, path) -> None:
    """A SettlingCurve: t_s against k_e (log axis) with its derivative as the sensitivity dt_s/d ln k_e; the
    intervals where t_s jumps shaded (shaded_jumps)."""
    k, ts, ok, jump_after = curve.k_e, curve.t_s, curve.settled, shaded_jumps(curve)
    scenario, channel, metric, k_e_model = curve.scenario.name, curve.channel, curve.metric, curve.assumed_k_e
    fig, (ax, ax_d) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    what = "settling time (2 % band)" if metric == "step" else "tracking-error settling time"
    model = "controller knows each plant's k_e" if k_e_model is None else f"controller assumes k_e = {k_e_model:g} N/m"
    fig.suptitle(f"{scenario}: {channel} {what} against plant stiffness\n({model})", fontsize=10)
    ax.semilogx(k[ok], ts[ok], "C0.-", ms=3, lw=1, label="$t_s$")
    if (~ok).any():
        ax.semilogx(k[~ok], np.full((~ok).sum(), np.nanmax(np.where(ok, ts, np.nan)) if ok.any() else 0), "rx", label="never settles")
    ax_d.semilogx(k[ok], (k * curve.dts_dke)[ok], "C1.-", ms=3, lw=1, label=r"exact $k_e\,dt_s/dk_e$ (implicit function theorem)")
    for i in np.flatnonzero(jump_after):
        for a in (ax, ax_d):
            a.axvspan(k[i], k[i + 1], color="C3", alpha=0.25, lw=0,
                      label="t_s jumps in between (peak enters/leaves band)" if i == np.flatnonzero(jump_after)[0] else None)
    if len(k) < JUMP_POINTS:
        ax.set_title(f"{len(k)} values of k_e: too few to tell where t_s jumps (none shaded)", fontsize=8)
    ax.set_ylabel("$t_s$ [s]")
    ax_d.set_ylabel(r"$dt_s/d\ln k_e$ [s]")
    ax_d.set_xlabel("plant environment stiffness $k_e$ [N/m]")
    for a in (ax, ax_d):
        a.grid(alpha=0.3, which="both")
    save(fig, path)


# ---------------------------------------------------------------------------------------------
# Sweeps: heatmaps of a metric over two axes, small multiples over a third.

PARAMETER_LABELS = {
    "kp": "$k_p$ [N/m]", "kv": "$k_v$ [N s/m]", "kTp": "$k_{Tp}$ [1/s²]", "kTv": "$k_{Tv}$ [1/s]",
    "kNp": "$k_{Np}$ [1/s²]", "kNv": "$k_{Nv}$ [1/s]", "k_e": "plant $k_e$ [N/m]", "k_e_model": "model $k_e$ [N/m]",
    "angle_deg": "plane angle [°]", "offset": "plane offset [m]", "a": "semi-axis a [m]", "b": "semi-axis b [m]",
    "m1": "$m_1$ [kg]", "m2": "$m_2$ [kg]", "b_e": "contact damping [N s/m]", "mu": "friction coefficient",
}
_METRIC_UNITS = {"settling_time": "s", "error_settling_time": "s", "rise_time": "s", "peak_time": "s", "overshoot": "%",
                 "jump_margin": "of the band", "band_crossings": "count"}
_CHANNEL_UNITS = {"position": "m", "force": "N"}


def metric_label(column: str) -> str:
    channel, metric = column.split("_", 1)
    unit = _METRIC_UNITS.get(metric)
    if unit is None:
        base = _CHANNEL_UNITS[channel]
        unit = {"ise": f"{base}² s", "iae": f"{base} s", "itae": f"{base} s²"}.get(metric, base)
    return f"{channel} {metric.replace('_', ' ')} [{unit}]"


def _is_log_spaced(v: np.ndarray) -> bool:
    return len(v) > 2 and np.all(v > 0) and np.allclose(np.diff(np.log(v)), np.log(v[1] / v[0]), rtol=1e-6)


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    w = np.log(v) if log else v.astype(float)
    if len(w) == 1:
        w = np.array([w[0] - 0.5, w[0] + 0.5])
        return np.exp(w) if log else w
    mid = (w[1:] + w[:-1]) / 2
    e = np.concatenate([[2 * w[0] - mid[0]], mid, [2 * w[-1] - mid[-1]]])
    return np.exp(e) if log else e


SCATTER_POINTS = 50_000  # points drawn per panel of a random sweep


def plot_sweep(table: dict, sweep, figure: dict, path) -> None:
    """One figure of a sweep (a schema.Figure): heatmaps (grid) or scatter plots (random samples) of
    figure.metric over figure.x × figure.y, one panel per value of figure.facet; cells that diverged are
    hatched red. For settling times, responses still outside the band after 95 % of the horizon
    are grey: with the band around the last sample they settle by definition at the very end."""
    from matplotlib.colors import LogNorm, Normalize
    from matplotlib.patches import Patch

    x, y, metric, facet = figure.x, figure.y, figure.metric, figure.facet
    sampled, boundary_drawn = "", False
    keep = np.ones(len(table["row"]), bool)
    axes = {a.name: a for a in sweep.axes}
    for name, value in figure.at.items():  # the nearest value the sweep has
        have = np.unique(table[name])
        keep &= table[name] == have[np.argmin(np.abs(have - value))]
    facet_values = np.unique(table[facet][keep]) if facet else [None]
    horizon = sweep.base.steps * float(sweep.base.dt)
    late = 0.95 * horizon if metric.endswith("settling_time") else np.inf
    shown = np.where(table[metric] > late, np.inf, table[metric])
    if metric.endswith("_time"):  # times below one sample period show as "at once" (0: never left the band)
        shown = np.maximum(shown, float(sweep.base.dt))
    finite = shown[keep][np.isfinite(shown[keep])]
    log_color = figure.log_color
    if log_color is None:  # a log scale where the values span more than a factor 20
        log_color = bool(finite.size and finite.min() > 0 and finite.max() > 20 * finite.min())
    if finite.size == 0:
        norm = Normalize(0, 1)
    elif log_color:
        norm = LogNorm(max(finite.min(), 1e-12), finite.max(), clip=True)
    else:
        norm = Normalize(finite.min(), finite.max())

    n = len(facet_values)
    cols = 2 if n == 4 else min(n, 3)
    rows = -(-n // cols)
    width = 3.6 * cols + 1.8
    fig, grid = plt.subplots(rows, cols, figsize=(width, 3.4 * rows + 1.0), squeeze=False, sharex=True, sharey=True)
    mappable = None
    for k, fv in enumerate(facet_values):
        ax = grid.flat[k]
        sel = keep & (table[facet] == fv) if facet else keep
        xv, yv, zv, stable = table[x][sel], table[y][sel], shown[sel], table["stable"][sel] == 1
        risky = table["dt_ok"][sel] == 0
        near = stable & (table["singular"][sel] == 1) if "singular" in table else np.zeros(len(xv), bool)
        if sweep.samples is None:
            xs, ys = np.unique(xv), np.unique(yv)
            xlog, ylog = _is_log_spaced(axes[x].values), _is_log_spaced(axes[y].values)
            shape = (len(ys), len(xs))
            index = (np.searchsorted(ys, yv), np.searchsorted(xs, xv))
            z = np.full(shape, np.nan)
            z[index] = zv
            bad = np.zeros(shape, bool)
            bad[index] = ~stable
            never = np.zeros(shape, bool)
            never[index] = stable & np.isinf(zv)
            over = np.zeros(shape)
            over[index] = risky
            withheld = np.zeros(shape, bool)
            withheld[index] = near
            xe, ye = _edges(xs, xlog), _edges(ys, ylog)
            mappable = ax.pcolormesh(xe, ye, np.ma.masked_invalid(z), norm=norm, cmap="viridis", shading="flat")
            ax.pcolormesh(xe, ye, np.ma.masked_where(~never, never.astype(float)), cmap="Greys", vmin=0, vmax=2.5, shading="flat")
            ax.pcolor(xe, ye, np.ma.masked_where(~bad, bad.astype(float)), cmap="Reds", vmin=0, vmax=1.2,
                      hatch="xx", edgecolor="darkred", lw=0, shading="flat")
            ax.pcolor(xe, ye, np.ma.masked_where(~withheld, withheld.astype(float)), cmap="Blues", vmin=0, vmax=4,
                      hatch="//", edgecolor="steelblue", lw=0, shading="flat")
            if sweep.stability:  # the linearisation's stability boundary
                margin, level = sweep.margin_kind.name, sweep.margin_kind.level
                grid_m = np.full(shape, np.nan)
                grid_m[index] = table[margin][sel]
                if np.nanmin(grid_m) < level < np.nanmax(grid_m):
                    ax.contour(xs, ys, grid_m, levels=[level], colors="magenta", linewidths=1.4)
                    boundary_drawn = True
            if over.any():
                ax.contourf(xs, ys, over, levels=[0.5, 1.5], colors="none", hatches=[".."])
                ax.contour(xs, ys, over, levels=[0.5], colors="k", linewidths=0.8, linestyles="--")
            ax.set_xscale("log" if xlog else "linear")
            ax.set_yscale("log" if ylog else "linear")
        else:
            if len(xv) > SCATTER_POINTS:  # a readable sample; every diverged row stays
                pick = np.random.default_rng(0).random(len(xv)) < SCATTER_POINTS / len(xv)
                pick |= ~stable
                sampled = f" ({int(pick.sum()):,} of {len(xv):,} rows drawn)"
                pick |= near
                xv, yv, zv, stable, risky, near = (a[pick] for a in (xv, yv, zv, stable, risky, near))
            ok = stable & np.isfinite(zv)
            mappable = ax.scatter(xv[ok], yv[ok], c=zv[ok], norm=norm, cmap="viridis", s=6)
            ax.scatter(xv[stable & np.isinf(zv)], yv[stable & np.isinf(zv)], c="0.6", s=6)
            ax.scatter(xv[~stable], yv[~stable], c="red", marker="x", s=10)
            ax.scatter(xv[near], yv[near], c="steelblue", marker="s", s=8)
            ax.scatter(xv[risky & stable], yv[risky & stable], facecolors="none", edgecolors="k", s=12, lw=0.5)
            for name, setter in ((x, ax.set_xscale), (y, ax.set_yscale)):
                if axes[name].log:
                    setter("log")
        if facet:
            ax.set_title(f"{PARAMETER_LABELS.get(facet, facet).split(' [')[0]} = {fv:g}", fontsize=9)
        if k % cols == 0:
            ax.set_ylabel(PARAMETER_LABELS.get(y, y))
        if k // cols == rows - 1:
            ax.set_xlabel(PARAMETER_LABELS.get(x, x))
    for ax in grid.flat[n:]:
        ax.set_visible(False)
    fixed = ", ".join(f"{k} = {v:g}" for k, v in figure.at.items())
    title = figure.title or f"{sweep.base.name}: {metric_label(metric)}"
    fig.suptitle(title + (f" ({fixed})" if fixed else "") + sampled, fontsize=11)
    fig.tight_layout(rect=(0, 0.06, 1 - 1.6 / width, 1))  # room for the colour bar and its label
    cax = fig.add_axes((1 - 1.45 / width, 0.15, 0.12 / width, 0.7))
    fig.colorbar(mappable, cax=cax, label=metric_label(metric))
    handles = []
    if np.isfinite(late):
        handles.append(Patch(facecolor="0.75", label=f"not settled by {0.95 * horizon:g} s (95 % of the horizon)"))
    n_bad = int(np.sum(table["stable"][keep] == 0))
    handles.append(Patch(facecolor="mistyrose", edgecolor="darkred", hatch="xx",
                         label=f"diverged ({n_bad} rows)" if n_bad else "diverged (no row here)"))
    n_near = int(np.sum((table["singular"][keep] == 1) & (table["stable"][keep] == 1))) if "singular" in table else 0
    if n_near:  # the sweep withholds their metrics (studies/sweeps/definition.py)
        handles.append(Patch(facecolor="lightsteelblue", edgecolor="steelblue", hatch="//",
                             label=f"near a singular configuration: metrics withheld ({n_near} rows)"))
    if np.any(table["dt_ok"][keep] == 0):
        handles.append(Patch(facecolor="white", edgecolor="k", ls="--", hatch="..", label="dt beyond the step-size rule (dt_ok = 0)"))
    if boundary_drawn:
        from matplotlib.lines import Line2D
        handles.append(Line2D([], [], color="magenta", lw=1.4, label="linear stability boundary (in contact)"))
    fig.legend(handles=handles, loc="lower left", ncol=3, fontsize=7.5, frameon=False, bbox_to_anchor=(0.0, 0.015))
    stamp(fig, sweep.dtype)
    _io.save_figure(fig, path, dpi=130)
    plt.close(fig)


def _held_note(scn) -> str:
    what = "continuous control" if scn.control == "continuous" else f"sampled at {1 / float(scn.dt):g} Hz, delay {scn.delay}"
    return f"{scn.name}, {what}; references held at their final values, linearised in contact"


def s_plane(z: np.ndarray, dt: float) -> np.ndarray:
    """Sampled poles z as the continuous s = ln z / T they stand for (principal branch, |Im s| <= pi/T):
    poles near z = 1, where a slow sampled loop has them all, spread out; NaN for z = 0 (a pure delay)."""
    z = np.asarray(z, complex)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(z) > 1e-300, np.log(np.where(z == 0, 1.0, z)) / dt, np.nan)


def _s_axes(ax, s: np.ndarray) -> None:
    """The s-plane's boundary, and symmetric-log axes where the poles span decades (Re s from the slow
    modes near 0 to a fast one's -1/T scale), linear within 1 1/s of the axes."""
    ax.axvline(0.0, color="C3", lw=1, ls="--", label="Re s = 0 (stability boundary)")
    finite = s[np.isfinite(s)]
    for values, setter in ((finite.real, ax.set_xscale), (finite.imag, ax.set_yscale)):
        if values.size and np.max(np.abs(values)) > 50.0:
            setter("symlog", linthresh=1.0)
    ax.set_xlabel("Re s [1/s]")
    ax.set_ylabel("Im s [1/s]")
    ax.grid(alpha=0.3, which="both")


def plot_poles(curve, path) -> None:
    """Poles of a StabilityCurve coloured by plant k_e: in the s-plane for continuous control; for
    sampled control in the z-plane and beside it in the s-plane (s = ln z / T), where poles that all
    sit near z = 1 can be read."""
    from matplotlib.colors import LogNorm
    lam, k, scn = curve.poles, curve.k_e, curve.scenario
    colour = dict(c=np.repeat(k, lam.shape[1]), cmap="viridis", s=10, norm=LogNorm(k.min(), max(k.max(), k.min() * 1.0001)))
    sampled = scn.control == "sampled"
    fig, axes = plt.subplots(1, 2 if sampled else 1, figsize=(12.5, 5.4) if sampled else (6.8, 5.2), squeeze=False,
                             layout="constrained")
    if sampled:
        ax = axes[0, 0]
        sc = ax.scatter(lam.real.ravel(), lam.imag.ravel(), **colour)
        ax.add_patch(plt.Circle((0, 0), 1.0, fill=False, color="C3", lw=1, ls="--", label="|z| = 1 (stability boundary)"))
        ax.set_xlabel("Re z [-]")
        ax.set_ylabel("Im z [-]")
        ax.set_aspect("equal")
        ax.set_title("z-plane", fontsize=9)
        ax.grid(alpha=0.3)
        dt = float(scn.dt)
        s = s_plane(lam, dt).ravel()
        ax_s = axes[0, 1]
        ax_s.scatter(s.real, s.imag, **colour)
        at_zero = int(np.sum(~np.isfinite(s)))
        ax_s.set_title(f"s-plane: s = ln z / T, T = {1e3 * dt:g} ms" + (f" ({at_zero} poles at z = 0, a pure delay, not drawn)"
                                                                       if at_zero else ""), fontsize=9)
        _s_axes(ax_s, s)
    else:
        ax_s = axes[0, 0]
        sc = ax_s.scatter(lam.real.ravel(), lam.imag.ravel(), **colour)
        _s_axes(ax_s, lam.ravel())
    fig.colorbar(sc, ax=axes[0].tolist(), label="plant stiffness $k_e$ [N/m]")
    fig.suptitle(f"Closed-loop poles against plant stiffness\n{_held_note(scn)}", fontsize=9)
    for ax in axes[0]:
        ax.legend(fontsize=8, loc="upper left")
    stamp(fig)
    _io.save_figure(fig, path, dpi=120)  # a constrained layout, not save's tight one: the colour bar spans the panels
    plt.close(fig)


def plot_margin(curve, path) -> None:
    """Stability margin (spectral abscissa or radius) and dominant damping ratio of a StabilityCurve against plant k_e."""
    k, kind, scn = curve.k_e, curve.margin.kind, curve.scenario
    fig, (ax, ax_z) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax.semilogx(k, curve.margin.value, "C0.-", ms=3, lw=1, label=kind.name.replace("_", " ") + " of the dominant pole")
    ax.axhline(kind.level, color="C3", lw=1, ls="--", label="stability boundary")
    for b in curve.boundaries:
        what = "lost" if b.lost else "regained"
        for a in (ax, ax_z):
            a.axvline(b.value, color="C3", lw=0.8, ls=":", label=f"stability {what} at k_e = {b.value:.5g} N/m" if a is ax else None)
    ax.set_ylabel(kind.label)
    ax.legend(fontsize=8)
    ax_z.semilogx(k, curve.margin.damping_ratio, "C1.-", ms=3, lw=1, label="damping ratio ζ of the dominant pole")
    ax_z.set_ylabel("ζ [-]")
    ax_z.set_xlabel("plant stiffness $k_e$ [N/m]")
    ax_z.legend(fontsize=8)
    for a in (ax, ax_z):
        a.grid(alpha=0.3, which="both")
    fig.suptitle(f"Stability margin against plant stiffness\n{_held_note(scn)}", fontsize=9)
    save(fig, path)


def plot_stiffness_limits(scn, limits, k_e, path) -> None:
    """The largest plant stiffness the sampled loop touches stably against its delay (periods)."""
    fig, ax = plt.subplots(figsize=(6.5, 4))
    found = [(r.delay, r.k_e) for r in limits if r.k_e is not None and np.isfinite(r.k_e)]
    beyond = [r.delay for r in limits if r.k_e is None]
    at_least = [(r.delay, r.at_least) for r in limits if r.at_least is not None]
    if found:
        ax.semilogy(*zip(*found), "C0o-", label="largest stable $k_e$ (boundary solved exactly)")
    if at_least:
        ax.semilogy(*zip(*at_least), "C1^", mfc="none", ls="none",
                    label="stable at least up to here; no fixed point found at the next value searched")
    if beyond:
        ax.semilogy(beyond, [k_e[-1]] * len(beyond), "C2^", ls="none", label=f"stable over the whole search (to {k_e[-1]:g} N/m)")
    ax.axhline(float(scn.plant.contact.k_e), color="C7", lw=0.8, ls="--", label=f"the scenario's k_e = {float(scn.plant.contact.k_e):g} N/m")
    ax.set_xlabel(f"delay [periods of {1e3 * float(scn.dt):g} ms]")
    ax.set_ylabel("largest stable plant stiffness $k_e$ [N/m]")
    ax.set_xticks([r.delay for r in limits])
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    steps = max((r.substeps for r in limits), default=1)
    ax.set_title(f"{scn.name} ({type(scn.gains).__name__}): the stiffest surface touched stably\n"
                 "against the controller's delay (references held at their final values;\n"
                 f"the plant integrated in {steps} {scn.integrator} step{'s' * (steps > 1)} per period)", fontsize=9)
    save(fig, path)
