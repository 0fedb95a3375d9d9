"""Settings that describe no real loop (issue 50, class 1): the sensors' levels against the control
period, the delays against the horizon, non-finite numbers and bad path files in a scenario file,
a diverged state's contact force, a tool that no joint moves. Each is one line naming the parameter,
its value and what is allowed, on every path (the API, a file, the traced `valid`); and the
description of a file comes back when the scenario is written out again (class 7)."""
import math
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ur5_cell import UR5_CELL

import diffforce as df
from diffforce import cli
from diffforce.physics import contact, sensors, solids, spatial, urdf
from diffforce.simulation import robots, scenario_file, validation

df.configure()


def _refused(s, dt, match):
    with pytest.raises(df.InputError, match=match) as err:
        sensors.check(s, dt)
    assert "\n" not in str(err.value)
    assert not bool(sensors.valid(s, dt))  # the traced rule agrees


@pytest.mark.parametrize("levels,dt,match", [
    # a first-order low-pass above the Nyquist frequency of its sensor (here at its own 200 Hz)
    (dict(force_cutoff=120.0, force_rate=200.0), 1e-3, r"force_cutoff=120.0 Hz is invalid: must be below the force "
                                                       r"sensor's Nyquist frequency, 100 Hz"),
    (dict(force_cutoff=501.0, force_order=2), 1e-3, r"force_cutoff=501.0 Hz .* Nyquist frequency, 500 Hz"),
    (dict(velocity_cutoff=260.0), 2e-3, r"velocity_cutoff=260.0 Hz is invalid: .* Nyquist frequency, 250 Hz"),
    (dict(force_rate=2000.0), 1e-3, r"force_rate=2000.0 Hz is invalid: must be <= the control rate, 1/dt = 1000 Hz"),
    (dict(position_quantum=0.5), 1e-3, r"position_quantum=0.5 rad is invalid: must be <= 0.01"),
    (dict(control_jitter=2e-3), 1e-3, r"control_jitter=0.002 s is invalid: must be <= dt"),
])
def test_a_sensor_level_beyond_what_its_period_allows_is_named(levels, dt, match):
    _refused(sensors.sensors(**levels), dt, match)


@pytest.mark.parametrize("levels,dt", [
    (dict(force_cutoff=99.0, force_rate=200.0), 1e-3),
    (dict(force_cutoff=499.0, force_order=2), 1e-3),
    (dict(velocity_cutoff=240.0, force_rate=500.0), 2e-3),  # a sensor at the control rate
    (dict(position_quantum=1e-4, control_jitter=1e-3), 1e-3),
])
def test_levels_within_their_rules_pass_both_ways(levels, dt):
    s = sensors.sensors(**levels)
    sensors.check(s, dt)
    assert bool(sensors.valid(s, dt))


def test_traced_levels_are_ruled_by_valid():
    s = sensors.sensors(force_rate=250.0)
    ok = jax.jit(lambda c: sensors.valid(s.replace(force_cutoff=c), 1e-3))
    assert bool(ok(124.0)) and not bool(ok(126.0))
    sensors.check(s.replace(force_cutoff=jnp.asarray(126.0)), None)  # a traced period: left to valid


@pytest.mark.parametrize("delay,ok", [(9, True), (10, False), (1001, False)])
def test_a_delay_as_long_as_the_horizon_is_refused(delay, ok):
    scn = df.scenario("stiffness_slanted").replace(steps=10 if delay < 1000 else 2000, control="sampled", delay=delay)
    if ok:
        validation.check_static(scn)
        return
    match = (r"delay=10 periods is invalid: must be shorter than the horizon, 10 periods" if delay == 10
             else r"delay=1001 is invalid: at most 1000 periods")
    with pytest.raises(df.InputError, match=match):
        validation.check_static(scn)


def test_the_force_sensors_delay_follows_the_same_rule():
    scn = df.scenario("stiffness_slanted").replace(steps=20, control="sampled")  # check_static reads no arm
    for delay, match in ((20, "force_delay=20 periods is invalid: must be shorter than the horizon, 20 periods"),
                         (10**9, "force_delay=1000000000 is invalid: at most 1000 periods")):
        with pytest.raises(df.InputError, match=match):
            validation.check_static(scn.replace(sensors=sensors.sensors(force_delay=delay)))
    validation.check_static(scn.replace(sensors=sensors.sensors(force_delay=19)))


RAW = {"robot": {"q0": [0.0]}, "controller": {"law": "joint_pd", "gains": {"kp": [1.0]}}, "horizon": {"duration": 1.0}}


@pytest.mark.parametrize("where,value,said", [
    (("controller", "rate"), math.inf, "key controller.rate = inf: must be a finite number"),
    (("controller", "gains", "kf_p"), math.nan, "key controller.gains.kf_p = nan: must be a finite number"),
    (("robot", "q0"), [0.0, -math.inf], r"key robot.q0\[1\] = -inf: must be a finite number"),
    (("horizon", "duration"), math.inf, "key horizon.duration = inf: must be a finite number"),
])
def test_a_non_finite_number_in_a_file_is_named_by_its_key(where, value, said):
    raw = {k: dict(v) for k, v in RAW.items()}
    raw["controller"]["gains"] = dict(raw["controller"]["gains"])
    node = raw
    for k in where[:-1]:
        node = node[k]
    node[where[-1]] = value
    with pytest.raises(df.InputError, match=rf"^cell.toml: {said}$"):
        scenario_file.decode(raw, "cell.toml")


@pytest.mark.parametrize("rows,said", [
    ("0,0,0\n", r"has 1 row\(s\) of t, x, y: a path needs at least two"),
    ("", r"has 0 row\(s\)"),
    ("0,0,0\n0.1,0.01,zero\n", r"line 3 is '0.1,0.01,zero'; every row below the header must be three finite numbers"),
    ("0,0,0\n0.1,0.01\n0.2,0.02,0\n", r"line 3 is '0.1,0.01'"),
    ("0,0,0\n0.1,nan,0\n0.2,0.01,0\n", r"line 3 is '0.1,nan,0'"),
    ("0,0,0\n0.1,0.01,0\n0.2,inf,0\n", r"line 4 is '0.2,inf,0'"),
])
def test_a_bad_path_file_names_its_line(tmp_path, rows, said):
    (tmp_path / "path.csv").write_text("t,x,y\n" + rows)
    with pytest.raises(df.InputError, match=said) as err:
        scenario_file._csv_points("path.csv", tmp_path, "cell.toml")
    assert str(err.value).startswith("cell.toml: key reference.path.file = 'path.csv'") and "\n" not in str(err.value)


def test_a_good_path_file_is_read_as_written(tmp_path):
    (tmp_path / "path.csv").write_text("t,x,y\n0,0,0\n\n0.5,0.01,-0.02\n")
    t, xy = scenario_file._csv_points("path.csv", tmp_path, "cell.toml")
    np.testing.assert_array_equal(t, [0.0, 0.5])
    np.testing.assert_array_equal(xy, [[0.0, 0.0], [0.01, -0.02]])


@pytest.mark.slow
def test_a_diverged_state_has_no_contact_force():
    env = contact.environment(1e4)
    nan = jnp.full(3, jnp.nan)
    assert math.isnan(float(solids.tip_contact(solids.table(0.0), env, nan, jnp.zeros(3)).normal_force))
    assert math.isnan(float(contact.one_sided(jnp.asarray(jnp.nan), jnp.asarray(jnp.nan))))
    # the finite cases as before, and the derivative at rest off the surface still 0
    assert float(solids.tip_contact(solids.table(0.0), env, jnp.array([0.0, 0.0, 0.1]), jnp.zeros(3)).normal_force) == 0.0
    assert float(solids.tip_contact(solids.table(0.0), env, jnp.array([0.0, 0.0, -0.001]), jnp.zeros(3)).normal_force) == \
        pytest.approx(10.0)
    assert float(jax.grad(lambda d: contact.one_sided(d, 1e4 * d))(-0.1)) == 0.0


ONE_JOINT = """<robot name="one"><link name="base"/><link name="arm"><inertial><mass value="1"/>
<origin xyz="0 0 0.1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
<joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
<limit lower="-3" upper="3" effort="10" velocity="1"/></joint></robot>"""


@pytest.mark.slow
def test_a_tool_that_no_joint_moves_is_singular_not_nan(tmp_path):
    (tmp_path / "one.urdf").write_text(ONE_JOINT)
    on_axis = urdf.load(tmp_path / "one.urdf")  # the tool at the joint's origin, on its axis: J_v = 0
    assert float(spatial.manipulability(on_axis, jnp.zeros(1))) == 0.0
    tool = np.eye(4)
    tool[0, 3] = 0.2
    off_axis = urdf.load(tmp_path / "one.urdf", tool=tool)  # a crank: one direction, moved as any other
    assert float(spatial.manipulability(off_axis, jnp.zeros(1))) == pytest.approx(1.0)


# ---------------------------------------------------------------------------------------------
# Through a scenario file and the command line (each compiles a robot's start checks: slow)

CELL = 'description = "a UR5 \\"cell\\" for issue 50 — ünïcode, kept"\n' + UR5_CELL

needs_robots = pytest.mark.skipif(not robots.available(), reason="example-robot-data is not installed")


@pytest.mark.slow
@needs_robots
@pytest.mark.parametrize("change,said", [
    (("[horizon]", "[sensors]\nforce_cutoff = 300.0\n[horizon]"), r"\[sensors\]: force_cutoff=300.0 Hz is invalid"),
    (("[horizon]", "[sensors]\nvelocity_cutoff = 251.0\n[horizon]"), r"\[sensors\]: velocity_cutoff=251.0 Hz is invalid"),
    (("[horizon]", "[sensors]\nforce_rate = 501.0\n[horizon]"), r"\[sensors\]: force_rate=501.0 Hz is invalid"),
    (("[horizon]", "[sensors]\nforce_delay = 1000000000\n[horizon]"), r"\[sensors\]: force_delay=1000000000 is invalid"),
    (("[horizon]", "[sensors]\nposition_quantum = 10.0\n[horizon]"), r"\[sensors\]: position_quantum=10.0 rad is invalid"),
    (('law = "joint_pd"', 'law = "joint_pd"\ndelay = 80'), r"\[controller\]: delay=80 periods is invalid: must be shorter "
                                                           r"than the horizon, 50 periods"),
    (('law = "joint_pd"', 'law = "joint_pd"\nrate = inf'), "key controller.rate = inf: must be a finite number"),
    (("kd = [100.0,", "kd = [nan,"), r"key controller.gains.kd\[0\] = nan: must be a finite number"),
    (("[horizon]", '[reference.path]\ntype = "csv"\nfile = "one.csv"\n[horizon]'), "a path needs at least two"),
])
def test_the_command_line_names_the_key_and_exits_2(tmp_path, capsys, change, said):
    (tmp_path / "one.csv").write_text("t,x,y\n0,0,0\n")
    file = tmp_path / "cell.toml"
    file.write_text(CELL.replace(*change, 1))
    assert cli.main(["simulate", str(file), "--out", str(tmp_path / "t.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{file}: " in err and re.search(said, err), err
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.slow
@needs_robots
def test_a_files_description_comes_back_when_written_out(tmp_path):
    (tmp_path / "cell.toml").write_text(CELL)
    scn = df.Scenario.from_file(tmp_path / "cell.toml")
    again = scenario_file.read(scn.to_file(tmp_path / "again.toml"))
    assert again.description == 'a UR5 "cell" for issue 50 — ünïcode, kept'
    (tmp_path / "bare.toml").write_text(CELL.split("\n", 1)[1])  # no description: none written back
    assert scenario_file.read(df.Scenario.from_file(tmp_path / "bare.toml").to_file(tmp_path / "b.toml")).description == ""
    told = scenario_file.read(scn.to_file(tmp_path / "told.toml", description="said here"))
    assert told.description == "said here"  # an explicit one wins
    shipped = df.scenario("panda_press_table")  # a built-in: the shipped file's own line
    assert scenario_file.read(shipped.to_file(tmp_path / "press.toml")).description == \
        scenario_file.read(scenario_file.shipped("panda_press_table")).description


@pytest.mark.slow
@needs_robots
def test_a_scenario_of_a_float32_process_is_written_out_and_read_back(tmp_path):
    """Without df.configure() the arrays are float32: the reference's rotation is one to 1e-7, and
    is written as its nearest rotation (it failed the reader's check before)."""
    import subprocess
    import sys
    (tmp_path / "cell.toml").write_text(CELL)
    code = ("import diffforce as df, jax; s = df.Scenario.from_file('cell.toml'); assert not jax.config.jax_enable_x64; "
            "s.to_file('again.toml'); t = df.Scenario.from_file('again.toml'); "
            "import numpy as np; assert np.allclose(np.asarray(t.reference.rotation), np.asarray(s.reference.rotation), atol=1e-6)")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert scenario_file.read(tmp_path / "again.toml").description == scenario_file.read(tmp_path / "cell.toml").description


@pytest.mark.slow
@needs_robots
def test_a_task_space_law_on_an_arm_of_fewer_joints_is_refused_in_one_line(tmp_path, capsys):
    (tmp_path / "one.urdf").write_text(ONE_JOINT)
    cell = CELL.replace('description = "ur_description/urdf/ur5_robot.urdf"\nend_link = "tool0"\nq0 = [0.0, '
                        '-1.5707963267948966, 1.5707963267948966, -1.5707963267948966, -1.5707963267948966, 0.0]',
                        'urdf = "one.urdf"\nend_link = "arm"\nq0 = [0.0]')
    cell = cell.replace("length = 0.1", "xyz = [0.3, 0.0, 0.0]")
    gains = ("kp = [1500.0, 1500.0, 1000.0, 200.0, 200.0, 100.0]\nkd = [100.0, 100.0, 80.0, 20.0, 20.0, 10.0]")
    impedance = cell.replace('law = "joint_pd"', 'law = "impedance"').replace(
        gains, "k_t = [800.0, 800.0, 400.0]\nk_r = [40.0, 40.0, 40.0]\nzeta_t = 1.0\nzeta_r = 1.0\nk_null = 0.0\n"
               "d_null = 0.0\nkf_p = 0.5\nkf_i = 1.0")
    (tmp_path / "imp.toml").write_text(impedance)
    assert cli.main(["simulate", str(tmp_path / "imp.toml"), "--out", str(tmp_path / "t.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the Impedance law needs an arm of at least 6 joints" in err and "'one' has 1" in err, err
    (tmp_path / "pd.toml").write_text(cell.replace(gains, "kp = [10.0]\nkd = [1.0]"))  # a joint-space law runs it
    assert cli.main(["simulate", str(tmp_path / "pd.toml"), "--duration", "0.01", "--out", str(tmp_path / "t.csv")]) == 0
