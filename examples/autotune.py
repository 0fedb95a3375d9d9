"""Auto-tune hybrid position/force gains in Python, two ways.

1. By hand: a loss from `df.rollout` and `df.losses`, its gradient by `jax.value_and_grad`, and an
   optax optimiser on log-gains (so gains stay positive), robust over three plant stiffnesses.
2. With the packaged tuner (`df.tune`): the same kind of task as a config, projected L-BFGS,
   stopping rules and counted evaluations.

Run: python examples/autotune.py
"""
import jax
import jax.numpy as jnp
import optax

import diffforce as df

df.configure()

# The canonical task's plants (docs/spec.md §5), shortened to 3 s: the controller assumes
# k_e = 1000 N/m; the plants have 500, 1000 and 2000 N/m (`vary` keeps the model fixed).
base = df.with_params(df.scenario("hybrid_slanted", duration=3.0, control="sampled"), k_e_model=1000.0)
plants = jnp.array([500.0, 1000.0, 2000.0])
GAINS = ("kTp", "kTv", "kNp", "kNv")
# tracking errors scaled by 1 cm and 0.1 N, and an effort term that keeps the gains within what the
# 1 kHz controller (and the integrator's step) can take
terms = [df.losses.tracking("position", 0.01), df.losses.tracking("force", 0.1),
         df.losses.effort(1e-3, base.plant.arm)]


def loss(log_gains):
    tuned = df.with_params(base, **dict(zip(GAINS, jnp.exp(log_gains))))
    per_plant = jax.vmap(lambda ke: df.rollout(df.vary(tuned, {"k_e": ke}), df.losses.time_average(terms, 3.0)))(plants)
    return jnp.mean(per_plant)


value_and_grad = jax.jit(jax.value_and_grad(loss))
log_gains = jnp.log(jnp.array([10.0, 10.0, 10.0, 10.0]))  # the book's gains
opt = optax.adam(0.2)
state = opt.init(log_gains)
first, _ = value_and_grad(log_gains)
for _ in range(40):
    value, grad = value_and_grad(log_gains)
    updates, state = opt.update(grad, state)
    log_gains = optax.apply_updates(log_gains, updates)
final, _ = value_and_grad(log_gains)
print(f"1. adam, 40 steps: J {float(first):.4f} -> {float(final):.4f}; gains "
      + ", ".join(f"{g}={float(v):.3g}" for g, v in zip(GAINS, jnp.exp(log_gains))))
assert final < 0.5 * first

# 2. The packaged tuner on the same kind of task, as a config (a TOML file's contents as a dict).
config = {
    "task": "example", "scenario": "hybrid_slanted", "duration": 3.0, "control": "sampled",
    "set": {"k_e_model": 1000.0}, "batch": {"k_e": [500.0, 1000.0, 2000.0]},
    "loss": {"terms": [{"kind": "ise", "channel": "position", "scale": 0.01},
                       {"kind": "ise", "channel": "force", "scale": 0.1}, {"kind": "effort", "weight": 1e-3}]},
    "tune": {"gains": list(GAINS), "steps": 60},
}
result = df.tune(config, progress=False)  # out=DIR would also write result.json and checkpoints
print(f"2. L-BFGS: J {result.initial.loss:.4f} -> {result.final.loss:.4f} in {result.evaluations} "
      f"evaluations (stopped: {result.stopped}); gains " + ", ".join(f"{g}={v:.3g}" for g, v in result.final.gains.items()))
assert result.final.loss <= final * 1.05
