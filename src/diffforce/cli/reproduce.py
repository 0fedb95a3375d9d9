"""`diffforce reproduce`: the seed's figures and a summary table of every named scenario."""
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from diffforce import _io, plots
from diffforce.physics import surfaces
from diffforce.physics.vec import Vec2
from diffforce.analysis import metrics
from diffforce.simulation.library import SCENARIOS, scenario
from diffforce.simulation.rollout import simulate

FIGURES = {  # scenario -> (file name, title)
    "stiffness_slanted": ("fig_9_2_7.png", "Stiffness control on the slanted plane (seed Fig. 9.2.7)"),
    "hybrid_slanted": ("fig_9_3_2.png", "Hybrid position/force control on the slanted plane (seed Fig. 9.3.2)"),
    "hybrid_wall": ("fig_hybrid_wall.png", "Hybrid position/force control on the wall q1 = 3 m (seed Sec. 9.3)"),
    "stiffness_ellipse": ("fig_stiffness_ellipse.png", "Stiffness control on the ellipse, target at 20° (seed Ex. 9.2-2)"),
    "hybrid_ellipse": ("fig_hybrid_ellipse.png", "Hybrid control on the ellipse (seed Ex. 9.2-2 + Table 9.3.1)"),
    "revolute_stiffness_slanted": ("fig_revolute_stiffness_slanted.png", "Revolute two-link arm: stiffness control on the 45° line"),
    "revolute_hybrid_slanted": ("fig_revolute_hybrid_slanted.png", "Revolute two-link arm: hybrid control on the 45° line"),
    "revolute_hybrid_wall": ("fig_revolute_hybrid_wall.png", "Revolute two-link arm: hybrid control on the wall x = 1.2 m"),
    "revolute_stiffness_ellipse": ("fig_revolute_stiffness_ellipse.png", "Revolute two-link arm: stiffness control inside the ellipse"),
}
FRAMES = (0.0, 1.5, 3.0, 4.5, 10.0)  # instants at which the revolute arm is drawn [s]


def drawing(scn, traj) -> dict:
    """What plots.plot_arm draws: the arm at FRAMES, and the surface around the end effector's path."""
    k = np.searchsorted(np.asarray(traj["t"]), FRAMES)
    q = np.stack([np.asarray(traj["q1"])[k], np.asarray(traj["q2"])[k]], axis=1)
    points = jax.vmap(lambda qi: jnp.stack([jnp.zeros(2), *[jnp.stack(p) for p in scn.plant.arm.points(Vec2.of(qi))]]))
    surface = scn.plant.surface
    if isinstance(surface, surfaces.Plane):
        v = np.asarray(traj["v"])
        s = np.linspace(v.min() - 0.4, v.max() + 0.4, 2)
        n = np.array([surface.tangent[1], -surface.tangent[0]])
        line = float(surface.offset) * n + s[:, None] * np.asarray(surface.tangent)
        inside = float(surface.offset) * n + 0.25 * n + s.mean() * np.asarray(surface.tangent)
    else:
        phi = jnp.deg2rad(jnp.linspace(-40.0, 40.0, 81))
        line = np.stack(surface.point(phi), axis=1)
        inside = np.array([float(surface.a) + 0.25, 0.0])
    return {"links": np.asarray(points(jnp.asarray(q))), "times": np.asarray(FRAMES), "surface": line, "inside": inside}


def _fmt(value, settled=True, unit="s"):
    return f"{value:.3f} {unit}" if settled and math.isfinite(value) else "never"


def summary_row(name: str, traj) -> dict:
    """The summary table's row of a named scenario's trajectory."""
    m = {ch: jax.tree.map(float, metrics.trajectory_metrics(traj, ch)) for ch in metrics.CHANNELS}
    step = "stiffness" in name  # step settling is defined for set points, not for tracking
    return {
        "scenario": name,
        "f_n(T) [N]": f"{m['force']['final']:.6f}",
        "v(T) [m]": f"{m['position']['final']:.6f}",
        "t_s position (2 %)": _fmt(m["position"]["settling_time"], m["position"]["settled"]) if step else "n/a (tracking)",
        "t_s force (2 %)": _fmt(m["force"]["settling_time"], m["force"]["settled"]) if step else "n/a (tracking)",
        "position error < 1 cm after": _fmt(m["position"]["error_settling_time"]),
        "force error < 0.01 N after": _fmt(m["force"]["error_settling_time"]),
    }


def markdown_table(rows) -> str:
    head = list(rows[0])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(r[h]) for h in head) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def run(out) -> str:
    """Simulate every named scenario, draw its figure into out/ and write out/summary.md; returns the table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in SCENARIOS:
        scn = scenario(name)
        traj = simulate(scn)
        file, title = FIGURES[name]
        plots.plot_response(traj, title, out / file, drawing(scn, traj) if scn.plant.arm.can_be_singular else None)
        rows.append(summary_row(name, traj))
        print(f"wrote {out / file}")
    table = markdown_table(rows)
    _io.atomic_write_text(out / "summary.md", table)
    print(f"wrote {out / 'summary.md'}\n")
    return table
