"""The typed sample (simulation/samples.py): one writer to named columns and its inverse, for the
planar and the spatial systems, and access by column name."""
import numpy as np
import pytest

import diffforce as df
from diffforce.simulation import samples


def _round_trip(traj):
    typed = samples.from_columns(traj)
    back = samples.columns(typed)
    assert set(back) == set(traj)  # the same columns (a jitted dict comes back in sorted key order)
    for k in traj:
        assert back[k] is traj[k] or np.array_equal(np.asarray(back[k]), np.asarray(traj[k]), equal_nan=True)
    return typed


@pytest.mark.slow
def test_a_planar_trajectory_round_trips_and_has_its_two_joints():
    traj = df.simulate(df.scenario("stiffness_slanted", duration=0.05))
    typed = _round_trip(traj)
    assert typed.dof == 2 and typed.tau_cmd is None and "u" in typed.extra and "u_d" in typed.extra
    assert samples.has(typed, "q2") and not samples.has(typed, "q3") and not samples.has(typed, "tau_cmd1")
    np.testing.assert_array_equal(samples.value(typed, "dq2"), traj["dq2"])
    with pytest.raises(KeyError):
        samples.value(typed, "q3")


@pytest.mark.slow
def test_a_spatial_trajectory_round_trips_with_every_joint():
    pytest.importorskip("cmeel")
    df.configure()
    traj = df.simulate(df.scenario("panda_hold", duration=0.02))
    typed = _round_trip(traj)
    assert typed.dof == 7 and len(typed.tau_cmd) == 7 and len(typed.joint_state()) == 14
    for i in range(7):  # the joints in order, whatever their number (q10 after q9)
        np.testing.assert_array_equal(typed.q[i], traj[f"q{i + 1}"])
        np.testing.assert_array_equal(samples.value(typed, f"sat{i + 1}"), traj[f"sat{i + 1}"])


def test_columns_sort_joints_numerically_and_missing_fields_are_nan():
    t = np.linspace(0.0, 1.0, 5)
    cols = {"t": t, "v": t, "v_d": np.ones(5), **{f"q{i}": t * i for i in (10, 2, 1)}}
    typed = samples.from_columns(cols)
    assert [float(x[-1]) for x in typed.q] == [1.0, 2.0, 10.0]
    assert np.all(np.isnan(typed.f_n)) and typed.dq == () and typed.tau_cmd is None
    with pytest.raises(KeyError, match="lack t"):
        samples.from_columns({"v": t})


@pytest.mark.slow
def test_a_users_reducer_reads_samples_by_column_name():
    """df.Reducer's samples read like the columns of df.simulate (s["f_n"], "q2" in s) inside a
    rollout, and give what the trajectory's columns give."""
    import jax.numpy as jnp
    scn = df.scenario("stiffness_slanted", duration=0.2)
    ise = df.Reducer(lambda s0: jnp.zeros(()), lambda acc, s, w: acc + w * (s["f_d"] - s["f_n"]) ** 2 * ("q2" in s),
                     lambda acc: acc)
    traj = df.simulate(scn)
    f_d, f_n, t = (np.asarray(traj[k]) for k in ("f_d", "f_n", "t"))
    expected = np.sum(np.diff(t) * (f_d[:-1] - f_n[:-1]) ** 2)
    assert float(df.rollout(scn, ise)) == pytest.approx(expected, rel=1e-12)
