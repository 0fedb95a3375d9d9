"""`diffforce reproduce`: the seed's figures and a summary table of every named scenario, and of
the scenario files it is given."""
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from diffforce import _io, plots
from diffforce.analysis import metrics
from diffforce.errors import InputError
from diffforce.physics import spatial, surfaces
from diffforce.physics.vec import Vec2
from diffforce.simulation import robots, scenario_file
from diffforce.simulation.library import SCENARIOS, scenario
from diffforce.simulation.rollout import simulate
from diffforce.simulation.system import system_of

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
    "panda_hold": ("fig_panda_hold.png", "Panda: joint PD + gravity compensation back to the ready pose (free motion)"),
    "panda_touch_table": ("fig_panda_touch_table.png", "Panda: joint PD to a pose 2 cm below the table, resting on it"),
    "panda_press_table": ("fig_panda_press_table.png", "Panda: Cartesian impedance + PI force loop, pressing the table with 10 N"),
    "panda_press_shaped": ("fig_panda_press_shaped.png", "Panda: the same press with inertia shaping (6 kg, 0.25 kg m² per task axis)"),
    "panda_press_stiff": ("fig_panda_press_stiff.png", "Panda: the press on a stiff table (5·10⁵ N/m), integral force loop, 10 N"),
    "panda_wipe_table": ("fig_panda_wipe_table.png", "Panda: operational-space hybrid control, a 10 cm circle at 5 N"),
    "panda_wipe_friction": ("fig_panda_wipe_friction.png", "Panda: the hybrid wipe on a table with friction μ = 0.3"),
    "panda_wipe_impedance": ("fig_panda_wipe_impedance.png", "Panda: Cartesian impedance + PI force loop, the same circle at 5 N"),
    "ur5_hold": ("fig_ur5_hold.png", "UR5: joint PD + gravity compensation back to the ready pose (free motion)"),
    "ur5_touch_table": ("fig_ur5_touch_table.png", "UR5: joint PD to a pose 2 cm below the table, resting on it"),
    "ur5_push_wall": ("fig_ur5_push_wall.png", "UR5: admittance at 500 Hz, pushing a wall with 20 N"),
}
FRAMES = (0.0, 1.5, 3.0, 4.5, 10.0)  # instants at which the revolute arm is drawn [s]
ROBOT_FRAMES = 4  # the most instants at which a spatial arm is drawn
POSE_APART = 0.02  # [m] a drawn pose differs from every other drawn one by more than this at some point
PATCH_HALF, PATCH_POINTS = 0.25, 21  # [m] the drawn surface patch's half-width, and its grid's points per side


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


def nice_step(span: float, parts: int = 40) -> float:
    """The smallest of 1, 2, 2.5, 5 x 10^k that divides span into at most `parts` (a round time step)."""
    rough = span / parts
    decade = 10.0 ** np.floor(np.log10(rough))
    return float(next(m * decade for m in (1.0, 2.0, 2.5, 5.0, 10.0) if m * decade >= rough * (1 - 1e-9)))


def distinct_instants(poses: np.ndarray, most: int = ROBOT_FRAMES, apart: float = POSE_APART) -> list[int]:
    """Indices of up to `most` poses (frames, points, 3) that differ: the first and the last, then the
    pose farthest from those chosen (the largest distance of a point) while it is more than
    `apart` [m] from each; in time order. An arm that barely moves is drawn once or twice, not
    overdrawn."""
    gap = lambda i, chosen: min(np.max(np.linalg.norm(poses[i] - poses[j], axis=-1)) for j in chosen)
    chosen = [0] + ([len(poses) - 1] if len(poses) > 1 and gap(len(poses) - 1, [0]) > apart else [])
    while len(chosen) < most:
        far = max(range(len(poses)), key=lambda i: gap(i, chosen))
        if gap(far, chosen) <= apart:
            break
        chosen.append(far)
    return sorted(chosen)


def robot_drawing(scn, traj) -> dict:
    """What plots.plot_robot_response draws: the arm's joint origins and tool point at a few
    instants of distinct poses (on a round time grid), the tool's path, and a patch of the surface
    around it: (PATCH_POINTS, PATCH_POINTS, 3) points on the solid."""
    arm = scn.plant.arm
    n = arm.dof
    t = np.asarray(traj["t"])
    grid = np.arange(0.0, t[-1] + 1e-9, nice_step(t[-1]))
    k = np.unique(np.searchsorted(t, grid - 1e-9).clip(0, len(t) - 1))
    q = np.stack([np.asarray(traj[f"q{i + 1}"]) for i in range(n)], axis=1)

    def points(qi):
        (_, origins), (_, tip) = spatial.forward_kinematics(arm, qi)
        return jnp.concatenate([jnp.zeros((1, 3)), origins, tip[None]])
    links = np.asarray(jax.vmap(points)(jnp.asarray(q[k])))
    keep = distinct_instants(links)
    links, k = links[keep], k[keep]
    path = np.stack([np.asarray(traj[c]) for c in "xyz"], axis=1)
    surface = scn.plant.surface
    # a patch of the surface where the path is: a grid on its tangent plane there, each point moved
    # along the outward normal by its depth onto the solid (exact for a plane, a sphere or a
    # cylinder, whose depth is the distance along that normal)
    centre = path.mean(axis=0)
    normal = np.asarray(surface.outward(jnp.asarray(centre)))
    centre = centre + float(surface.depth(jnp.asarray(centre))) * normal  # onto the surface
    u = np.cross(normal, [0.0, 0.0, 1.0] if abs(normal[2]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    a = np.linspace(-PATCH_HALF, PATCH_HALF, PATCH_POINTS)
    flat = centre + a[:, None, None] * u + a[None, :, None] * w  # (k, k, 3)
    onto = jax.vmap(lambda p: p + surface.depth(p) * surface.outward(p))
    patch = np.asarray(onto(jnp.asarray(flat.reshape(-1, 3)))).reshape(flat.shape)
    return {"links": links, "times": [float(x) for x in t[k]], "surface": patch, "path": path}


def _fmt(value, settled=True, unit="s"):
    return f"{value:.3f} {unit}" if settled and math.isfinite(value) else "never"


def summary_row(name: str, traj, kind: str | None = None) -> dict:
    """The summary table's row of a scenario's trajectory; kind: the scenario's name where the row's
    is a file's path (an exported built-in then gets the built-in's columns)."""
    m = {ch: jax.tree.map(float, metrics.trajectory_metrics(traj, ch)) for ch in metrics.CHANNELS}
    # step settling is defined for set points (a force to press with), not for tracking
    kind = name if kind is None else kind
    step = "stiffness" in kind or kind in ("panda_press_table", "panda_press_shaped", "panda_press_stiff", "ur5_push_wall")
    return {
        "scenario": name,
        "f_n(T) [N]": f"{m['force']['final']:.6f}",
        "v(T) [m]": f"{m['position']['final']:.6f}",
        "t_s position (2 %)": _fmt(m["position"]["settling_time"], m["position"]["settled"]) if step else "n/a (tracking)",
        "t_s force (2 %)": _fmt(m["force"]["settling_time"], m["force"]["settled"]) if step else "n/a (tracking)",
        "position error < 1 cm after": _fmt(m["position"]["error_settling_time"]),
        "force error < 0.01 N after": _fmt(m["force"]["error_settling_time"]),
    }


RECOMPUTED = "recomputed"  # the column that says why a row kept from an earlier run was not recomputed


def markdown_table(rows) -> str:
    head = list(dict.fromkeys(h for r in rows for h in r))
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(r.get(h, "")) for h in head) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def read_table(text: str) -> list[dict]:
    """The rows of a table markdown_table wrote (an unreadable line is no row)."""
    lines = [line.strip() for line in text.splitlines() if line.strip().startswith("|")]
    if len(lines) < 2:
        return []
    cells = lambda line: [c.strip() for c in line.strip("|").split("|")]
    head = cells(lines[0])
    return [dict(zip(head, c)) for c in map(cells, lines[2:]) if len(c) == len(head)]


def merged_rows(rows: list[dict], earlier: list[dict], why: dict[str, str]) -> list[dict]:
    """The rows of this run, and every row of an earlier table whose scenario this run did not
    recompute, kept with the reason in a column RECOMPUTED (why[name], else that it was not asked
    for); in the catalogue's order. A table is never shortened by a partial run."""
    done = {r["scenario"] for r in rows}
    kept = [{**{k: v for k, v in r.items() if k != RECOMPUTED},
             RECOMPUTED: f"no: {why.get(r['scenario'], 'not among the scenarios of the last run')}; values of an earlier run"}
            for r in earlier if r.get("scenario") and r["scenario"] not in done]
    if not kept:
        return rows
    order = {name: i for i, name in enumerate(SCENARIOS)}
    every = [{**r, RECOMPUTED: "yes"} for r in rows] + kept
    return sorted(every, key=lambda r: order.get(r["scenario"], len(order)))


def figure_of(name: str, scn) -> tuple[str, str]:
    """(file name, title) of a scenario's figure: a built-in's from FIGURES, a scenario file's
    fig_file_STEM.png (never a built-in's figure) titled with its path and description."""
    if not scenario_file.is_file_name(name):
        return FIGURES[name]
    description = scenario_file.read(name).description
    return f"fig_file_{Path(name).stem}.png", f"{name}: {description or scn.name}"


def run(out, names=None) -> str:
    """Simulate every named scenario (or those of `names`: built-ins, or scenario files FILE.toml),
    draw its figure into out/ and write out/summary.md; returns the table. A file's row is named by
    its path. Rows of out/summary.md this run does not recompute (the robots without their
    descriptions, or scenarios not in `names`) stay, marked (merged_rows)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows, why = [], {}
    names = list(dict.fromkeys(names or SCENARIOS))
    stems = {}
    for name in filter(scenario_file.is_file_name, names):  # two files would draw into one figure
        other = stems.setdefault(Path(name).stem, name)
        if other != name:
            raise InputError(f"scenario files {other!r} and {name!r} have the same name {Path(name).stem!r}: their "
                             f"figures would both be fig_file_{Path(name).stem}.png; rename one, or run them apart")
    if not robots.available() and any(n in robots.SCENARIOS for n in names):
        why = {n: "example-robot-data is not installed (pip install 'diffforce[robots]')" for n in robots.SCENARIOS}
        names = [n for n in names if n not in robots.SCENARIOS]
        print("the robot scenarios (Panda, UR5) need their descriptions: pip install 'diffforce[robots]'; skipped "
              f"(their rows of {out / 'summary.md'} are kept, marked as not recomputed)")
    loaded = {name: scenario(name) for name in names}  # every file read (and its faults said) before any runs
    for name, scn in loaded.items():
        traj = simulate(scn)
        file, title = figure_of(name, scn)
        if system_of(scn).NAME == "spatial":
            plots.plot_robot_response(traj, title, out / file, robot_drawing(scn, traj))
        else:
            plots.plot_response(traj, title, out / file, drawing(scn, traj) if scn.plant.arm.can_be_singular else None)
        rows.append(summary_row(name, traj, scn.name))
        print(f"wrote {out / file}")
    summary = out / "summary.md"
    earlier = read_table(summary.read_text(encoding="utf-8")) if summary.is_file() else []
    table = markdown_table(merged_rows(rows, earlier, why)) if rows or earlier else ""
    _io.atomic_write_text(summary, table)
    print(f"wrote {summary}\n")
    return table
