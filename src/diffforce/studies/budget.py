"""What a study will cost before it runs: planned step rates by kind of system, and the time and
memory a tuning run or a sweep needs, so that work beyond a day (or beyond the machine) is refused
with its estimate instead of starting blind.

The rates are those the benchmarks measure on the project's 2-core CPU (benchmarks/results/):
- planar arms, batched over two devices: benchmarks/bench_sweep.py (twice its two-pass
  rollout_steps_per_s, sweep.json); one rollout at a time: benchmarks/bench_rollout.py (the public
  API's ISE rollout, rollout.json);
- spatial arms cost about in proportion to their joints: benchmarks/bench_spatial.py's 7-joint Panda
  (batched_steps_per_s on 2 CPU devices, and single_steps_per_s, spatial.json) times 7, per joint;
- a value and gradient costs a multiple of the loss: benchmarks/bench_tuning.py (the planar tasks'
  reverse mode, tuning.json) and `bench_spatial.py gradients` (spatial_gradients.json).
"""
from diffforce.simulation.system import system_of

PLANAR_STEP_RATE = 2e8  # steps/s, batched
PLANAR_SINGLE_STEP_RATE = 2.2e7  # steps/s, one rollout
SPATIAL_JOINT_STEP_RATE = 2.1e6  # steps/s × joints, batched
SPATIAL_JOINT_SINGLE_STEP_RATE = 8.4e5  # steps/s × joints, one rollout
GRADIENT_COST = {"planar": 5.0, "spatial": 6.5}  # value and gradient / loss
# A lane's working memory in doubles per joint squared: above what XLA's compiled evaluator reports
# as its temporaries per lane (memory_analysis) for the planar arms and the Panda. A reverse-mode
# gradient keeps one carry of this size per step (each step is recomputed from it).
LANE_WORDS = 32
LIMIT_HOURS = 24.0


def machine_memory() -> int:
    """This machine's physical memory [bytes]."""
    import os
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def kind_of(scn) -> str:
    return system_of(scn).NAME


def dof(scn) -> int:
    return system_of(scn).dof(scn.plant.arm)


def step_rate(scn, batched: bool = True) -> tuple[float, str]:
    """Planned integrator steps per second of one rollout (each of a batch, or alone), and the
    kind of system and benchmark it comes from."""
    if kind_of(scn) == "spatial":
        rate = SPATIAL_JOINT_STEP_RATE if batched else SPATIAL_JOINT_SINGLE_STEP_RATE
        return rate / dof(scn), f"a {dof(scn)}-joint spatial arm (benchmarks/bench_spatial.py)"
    if batched:
        return PLANAR_STEP_RATE, "a planar arm (benchmarks/bench_sweep.py)"
    return PLANAR_SINGLE_STEP_RATE, "a planar arm (benchmarks/bench_rollout.py)"


def lane_state_bytes(scn) -> int:
    """A bound on the working memory of one rollout being advanced: its state, the integrator's
    stages and the dynamics' matrices."""
    return 8 * LANE_WORDS * dof(scn) ** 2


def duration_text(hours: float) -> str:
    return f"{hours * 3600:.3g} s" if hours < 1 / 60 else f"{hours:.3g} h" if hours < 48 else f"{hours / 24:.3g} days"


def tuning(scn, evaluations: int, rollouts: int, reverse: bool) -> dict:
    """Time and memory of a tuning run: `evaluations` values and gradients of `rollouts` rollouts
    each (plants × passes), every one scn.steps × scn.substeps integrator steps."""
    steps = scn.steps * scn.substeps
    rate, source = step_rate(scn, batched=False)
    seconds = evaluations * rollouts * steps * GRADIENT_COST[kind_of(scn)] / rate
    memory = rollouts * (steps if reverse else 1) * lane_state_bytes(scn)
    return {"steps": steps, "rate": rate, "rate_source": source, "hours": seconds / 3600, "memory": memory}
