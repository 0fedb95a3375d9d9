"""A vmapped parameter study: stiffness control over a grid of gains × plane inclinations, in one
compiled call, metrics reduced inside the scan (no trajectories stored).

For bigger studies, with files, resume and figures, use `diffforce sweep CONFIG.toml` (or
`df.sweep(config, out)`), which runs the same rows sharded over every device.

Run: python examples/vmapped_study.py
"""
import jax
import jax.numpy as jnp
import numpy as np

import diffforce as df

df.configure()

scn = df.scenario("stiffness_slanted", duration=4.0)
kp = jnp.geomspace(3.0, 100.0, 8)  # [N/m]
angle = jnp.array([30.0, 45.0, 60.0])  # plane inclination [deg]; the controller knows it ("follows")


def on_plane(scn, angle):
    """The plane turned to `angle` about the origin, the arm starting on it where it started on the
    45° plane (u = u_e, v = 5 m): turning the plane alone would leave the start 1.22 m inside the
    60° plane, a 1222 N push that says nothing about the controller (df.check refuses it)."""
    row = df.vary(scn, {"angle_deg": angle}, model="follows")
    a = jnp.deg2rad(angle)
    normal, tangent = jnp.stack([jnp.sin(a), -jnp.cos(a)]), jnp.stack([jnp.cos(a), jnp.sin(a)])
    return row.replace(q0=df.get_param(row, "offset") * normal + 5.0 * tangent)


def force_metrics(kp, angle):
    row = on_plane(df.with_params(scn, kp=kp), angle)
    return df.metrics.response_metrics(row, "force")  # the 2 % band around the last sample


for a in angle:  # every row starts on its plane, as `check` wants (vmap cannot check traced values)
    df.check(on_plane(scn, float(a)))


grid = jax.jit(jax.vmap(jax.vmap(force_metrics, (None, 0)), (0, None)))(kp, angle)  # (8, 3) of each metric
print("force settling time [s] (2 % band), kv = 10 N s/m")
print("kp [N/m]  " + "  ".join(f"{a:5.0f}°" for a in angle))
for i, k in enumerate(kp):
    print(f"{float(k):8.2f}  " + "  ".join(f"{float(t):6.3f}" for t in grid["settling_time"][i]))
best = np.unravel_index(np.nanargmin(grid["settling_time"]), grid["settling_time"].shape)
print(f"fastest: kp = {float(kp[best[0]]):.3g} N/m on the {float(angle[best[1]]):.0f}° plane, "
      f"overshoot {float(grid['overshoot'][best]):.1f} %")
# the study agrees with one plain rollout of the same row
single = df.metrics.response_metrics(df.with_params(scn, kp=float(kp[3]), angle_deg=45.0), "force")
assert np.isclose(float(single["settling_time"]), float(grid["settling_time"][3, 1]), rtol=1e-12)
