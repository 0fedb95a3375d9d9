"""One sample of a rollout, typed: the fields every system fills, and one writer to columns.

Every system (simulation/system.py) returns a `Sample` from its `sample`: the time, the joints'
positions, velocities and torques (any number of joints), the contact force, the force set-point
and the position channel with its reference. What only one kind of system has (a spatial arm's tool
pose and saturation flags, a planar arm's u) is in `extra`, by column name. The joints' values
are tuples of scalars, not arrays: a stacked array inside the time step would split XLA's fused loop
body (docs/performance.md's rollout benchmark measures it).

A sample also reads by column name, `s["f_n"]`, as a user's Reducer may. `columns` is the one way a
sample becomes named columns (`diffforce simulate`'s CSV and Parquet,
`df.simulate`'s dict: t, q1..qn, dq1..dqn, tau1..taun, the shared fields, then `extra`), and
`from_columns` its inverse. A trajectory is a Sample whose leaves have a leading axis of samples.

Adding an output column: put it in the system's `sample` (a shared field if every system has it,
else `extra`) and, for the CSV's order, in the system's `columns`.
"""
import re
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

JOINT_FIELDS = ("q", "dq", "tau", "tau_cmd")  # per joint: q1, dq1, tau1, tau_cmd1, ...
_JOINT = re.compile(r"(q|dq|tau|tau_cmd)(\d+)")


class Sample(NamedTuple):
    t: Array  # [s]
    q: tuple  # per joint [rad or m]
    dq: tuple  # [rad/s or m/s]
    tau: tuple  # applied joint torques or forces [N m or N]
    tau_cmd: tuple | None  # commanded, before saturation (None: the system does not saturate)
    f_n: Array  # normal contact force [N]
    f_t: Array  # tangential contact force [N]
    f_d: Array  # force set-point [N]
    v: Array  # the position channel (docs/spec.md §6) [m]
    v_d: Array  # its reference [m]
    extra: dict  # the system's own columns by name

    @property
    def dof(self) -> int:
        return len(self.q)

    # a sample reads like the dict of its columns too (s["f_n"], s["q3"], "tau_cmd1" in s): what a
    # user's Reducer written against the columns of `df.simulate` expects
    def __getitem__(self, key):
        return value(self, key) if isinstance(key, str) else tuple.__getitem__(self, key)

    def __contains__(self, key) -> bool:
        return has(self, key) if isinstance(key, str) else tuple.__contains__(self, key)

    def joint_state(self) -> tuple:
        """Every joint's position and velocity: what a divergence check reads."""
        return (*self.q, *self.dq)


SCALARS = tuple(k for k in Sample._fields if k not in (*JOINT_FIELDS, "extra"))


def has(s: Sample, name: str) -> bool:
    """Whether the sample has the column `name`."""
    return name in SCALARS or name in s.extra or _joint(s, name) is not None


def value(s: Sample, name: str) -> Array:
    """The column `name` of a sample (a shared field, a joint's q3, or one of `extra`)."""
    if name in SCALARS:
        return getattr(s, name)
    if name in s.extra:
        return s.extra[name]
    found = _joint(s, name)
    if found is None:
        raise KeyError(name)
    return found


def _joint(s: Sample, name: str):
    m = _JOINT.fullmatch(name)
    if m is None:
        return None
    values, i = getattr(s, m[1]), int(m[2])
    return values[i - 1] if values is not None and 1 <= i <= len(values) else None


def columns(s: Sample) -> dict[str, Array]:
    """The sample (or trajectory) as named columns: t, q1..qn, dq1..dqn, tau1..taun, the shared
    fields, tau_cmd1..n where the system saturates, then `extra`."""
    out = {"t": s.t}
    for name in ("q", "dq", "tau"):
        out.update({f"{name}{i + 1}": x for i, x in enumerate(getattr(s, name))})
    out.update({k: getattr(s, k) for k in SCALARS if k != "t"})
    if s.tau_cmd is not None:
        out.update({f"tau_cmd{i + 1}": x for i, x in enumerate(s.tau_cmd)})
    out.update(s.extra)
    return out


def from_columns(cols: dict) -> Sample:
    """The Sample of named columns (what `columns` writes). A shared field the columns lack (a
    signal built by hand for the metrics: t, v, v_d) is NaN, never a plausible number; missing
    joints are none."""
    joints = {name: {} for name in JOINT_FIELDS}
    extra = {}
    for key, x in cols.items():
        m = _JOINT.fullmatch(key)
        if m is not None:
            joints[m[1]][int(m[2])] = x
        elif key not in SCALARS:
            extra[key] = x
    if "t" not in cols:
        raise KeyError("columns lack t: not a trajectory of samples")
    t = jnp.asarray(cols["t"])
    shared = {k: cols[k] if k in cols else jnp.full(t.shape, jnp.nan, t.dtype) for k in SCALARS}
    ordered = {k: tuple(v[i] for i in sorted(v)) for k, v in joints.items()}
    return Sample(**shared, q=ordered["q"], dq=ordered["dq"], tau=ordered["tau"], tau_cmd=ordered["tau_cmd"] or None,
                  extra=extra)
