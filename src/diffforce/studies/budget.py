"""What a study will cost before it runs: the time and memory a tuning run, a sweep or a command's
rollouts need, from the step rates each kind of system plans (its `planned_rate` and
`GRADIENT_COST`, measured by benchmarks/), so that work beyond a day (or beyond the machine) is
refused with its estimate instead of starting blind, a horizon planned beyond an hour asks for
--allow-large, and long work says its estimate before it starts (progress.phase).
"""
from diffforce.errors import ConfigError
from diffforce.simulation.system import system_of

# A lane's working memory in doubles per joint squared: above what XLA's compiled evaluator reports
# as its temporaries per lane (memory_analysis) for the planar arms and the Panda. A reverse-mode
# gradient keeps one carry of this size per step (each step is recomputed from it).
LANE_WORDS = 32
LIMIT_HOURS = 24.0  # a resumable study (a sweep, a tune) planned beyond this is refused
# A command planned beyond this (one rollout's horizon, or the whole of a command that cannot be
# resumed: simulate, settling, stability) asks for --allow-large: it is more likely a typo in a
# horizon or a step than an intended run.
LARGE_HOURS = 1.0


def machine_memory() -> int:
    """This machine's physical memory [bytes]."""
    import os
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def dof(scn) -> int:
    return system_of(scn).dof(scn.plant.arm)


def step_rate(scn, batched: bool = True) -> tuple[float, str]:
    """Planned integrator steps per second (of a batch's rollouts together, or of one alone), and
    the benchmark it comes from: the system's own `planned_rate`."""
    return system_of(scn).planned_rate(scn.plant.arm, batched)


def gradient_cost(scn) -> float:
    """A value and gradient's cost in loss evaluations, as the system's benchmark measured it."""
    return system_of(scn).GRADIENT_COST


def plan(scn, what: str, rollouts: int = 1, cost: float = 1.0, batched: bool = False, resumable: bool = False,
         allow_large: bool = False) -> float:
    """The planned seconds of `rollouts` rollouts of scn's horizon (each `cost` times a rollout:
    two horizons, a derivative), refused with the estimate where one rollout's horizon, or the
    whole of work that cannot be resumed, passes LARGE_HOURS (unless allow_large). `what` names
    the work in the message."""
    steps = int(scn.steps) * int(scn.substeps)
    single, source = step_rate(scn, batched=False)
    horizon_s = cost * steps / single
    rate = min(step_rate(scn, batched=True)[0], rollouts * single) if batched else single  # a few lanes fill no batch
    seconds = rollouts * cost * steps / rate
    if allow_large:
        return seconds
    if horizon_s > 3600 * LARGE_HOURS or (not resumable and seconds > 3600 * LARGE_HOURS):
        which = "one rollout of its horizon" if horizon_s > 3600 * LARGE_HOURS else f"its {rollouts} rollout(s)"
        raise ConfigError(f"{what}: {which} ({scn.duration:g} s at dt {float(scn.dt):g} s, {steps:,} integrator steps "
                          f"each) needs about {duration_text(max(horizon_s, seconds) / 3600)} at {single:.3g} steps/s "
                          f"({source}): beyond {LARGE_HOURS:g} h; shorten the horizon or lengthen dt, or pass "
                          "--allow-large to run it anyway")
    return seconds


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
    seconds = evaluations * rollouts * steps * gradient_cost(scn) / rate
    memory = rollouts * (steps if reverse else 1) * lane_state_bytes(scn)
    return {"steps": steps, "rate": rate, "rate_source": source, "hours": seconds / 3600, "memory": memory}
