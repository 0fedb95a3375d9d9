"""`diffforce reproduce`: the seed's figures and a summary table of every named scenario."""
import math
from pathlib import Path

import jax

from diffforce import _io, plots
from diffforce.analysis import metrics
from diffforce.simulation.library import SCENARIOS, scenario
from diffforce.simulation.rollout import simulate

FIGURES = {  # scenario -> (file name, title)
    "stiffness_slanted": ("fig_9_2_7.png", "Stiffness control on the slanted plane (seed Fig. 9.2.7)"),
    "hybrid_slanted": ("fig_9_3_2.png", "Hybrid position/force control on the slanted plane (seed Fig. 9.3.2)"),
    "hybrid_wall": ("fig_hybrid_wall.png", "Hybrid position/force control on the wall q1 = 3 m (seed Sec. 9.3)"),
    "stiffness_ellipse": ("fig_stiffness_ellipse.png", "Stiffness control on the ellipse, target at 20° (seed Ex. 9.2-2)"),
    "hybrid_ellipse": ("fig_hybrid_ellipse.png", "Hybrid control on the ellipse (seed Ex. 9.2-2 + Table 9.3.1)"),
}


def _fmt(value, settled=True, unit="s"):
    return f"{value:.3f} {unit}" if settled and math.isfinite(value) else "never"


def summary_row(name: str, traj) -> dict:
    """The summary table's row of a named scenario's trajectory."""
    m = {ch: jax.tree.map(float, metrics.trajectory_metrics(traj, ch)) for ch in metrics.CHANNELS}
    step = name.startswith("stiffness")  # step settling is defined for set points, not for tracking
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
        traj = simulate(scenario(name))
        file, title = FIGURES[name]
        plots.plot_response(traj, title, out / file)
        rows.append(summary_row(name, traj))
        print(f"wrote {out / file}")
    table = markdown_table(rows)
    _io.atomic_write_text(out / "summary.md", table)
    print(f"wrote {out / 'summary.md'}\n")
    return table
