"""Scenario files (docs/scenarios.md): the built-ins as files and back, and the one-line errors of bad
files. (Robots diffforce does not ship, against Pinocchio's dynamics of the same URDF:
tests/reference/pinocchio/test_scenario_files_pinocchio.py.)"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ur5_cell import UR5_CELL

import diffforce as df
from diffforce.cli import main
from diffforce.control.controllers import Model
from diffforce.control.operational import SpatialReference
from diffforce.control.signals import signal
from diffforce.errors import InputError
from diffforce.physics import contact, solids, spatial, urdf
from diffforce.physics.plant import Plant
from diffforce.simulation import catalog, robots, scenario_file

df.configure()
pytestmark = pytest.mark.skipif(not robots.available(), reason="example-robot-data is not installed")

# as before its comparisons with Pinocchio moved to tests/reference/pinocchio/: run where Pinocchio is installed
pytest.importorskip("pinocchio")


def leaves_equal(a, b):
    la, ta = jax.tree_util.tree_flatten(a.replace(source=None))
    lb, tb = jax.tree_util.tree_flatten(b.replace(source=None))
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(catalog.ROBOTS))
def test_every_built_in_exports_and_writes_back_to_the_same_arrays(tmp_path, name):
    exported = tmp_path / f"{name}.toml"
    assert main(["scenarios", "--export", name, "--out", str(exported)]) == 0
    built_in = df.scenario(name)
    assert leaves_equal(df.scenario(str(exported)), built_in)
    written = built_in.to_file(tmp_path / "written.toml")  # every value explicit
    assert leaves_equal(df.Scenario.from_file(written), built_in)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(catalog.ROBOTS))
def test_every_built_in_file_reproduces_its_trajectory(tmp_path, name):
    scn = df.scenario(name)
    dt = float(scn.dt)
    short = dict(duration=20 * dt)
    main(["scenarios", "--export", name, "--out", str(tmp_path / "a.toml")])
    ours = df.simulate(df.scenario(name, **short))
    for again in (df.scenario(str(tmp_path / "a.toml"), **short),
                  df.scenario(str(scn.to_file(tmp_path / "b.toml")), **short)):
        theirs = df.simulate(again)
        for k in ours:
            np.testing.assert_allclose(theirs[k], ours[k], rtol=0, atol=1e-12, err_msg=k)


def test_the_press_file_is_the_press_built_from_its_parts():
    """panda_press_table's file against the scenario written out of the physics modules by hand."""
    arm = urdf.load(urdf.robot_description("panda_description/urdf/panda.urdf"), end_link="panda_link8",
                    tool_length=0.10, armature=0.1)
    ready = jnp.asarray(robots.PANDA_READY)
    R, x = spatial.tool_pose(arm, ready)
    plant = Plant(arm, solids.table(float(x[2]) - 0.05), contact.environment(2e4))
    ref = SpatialReference(signal(0.0), signal(0.0), signal(0.05, rise=-0.05, rate=6.0), signal(rise=10.0, rate=6.0),
                              x, jnp.eye(3), R, ready)
    gains = robots.as_arrays(robots.PANDA_IMPEDANCE)
    by_hand = df.Scenario(plant=plant, gains=gains, model=Model(*plant), reference=ref, q0=ready,
                          dq0=jnp.zeros(7), dt=jnp.asarray(1e-3), steps=3000, control="sampled", name="panda_press_table")
    assert leaves_equal(df.scenario("panda_press_table"), by_hand)


def test_shipped_files_and_the_catalogue_agree():
    names = sorted(p.stem for p in scenario_file.SHIPPED.glob("*.toml"))
    assert names == sorted(catalog.ROBOTS)
    for name in names:
        spec = scenario_file.read(scenario_file.shipped(name))
        assert (spec.name, spec.description) == (name, catalog.ROBOTS[name])


# ---------------------------------------------------------------------------------------------
# One-line errors, each naming its key

BASE = UR5_CELL


@pytest.mark.parametrize("change,message", [
    (('"ur_description/urdf/ur5_robot.urdf"', '"ur_description/urdf/ur55.urdf"'),
     "key robot.description = 'ur_description/urdf/ur55.urdf': example-robot-data has no"),
    (('end_link = "tool0"', 'end_link = "hand"'), "key robot.end_link = 'hand': end_link='hand' is not a link"),
    (("q0 = [0.0, -1.5707963267948966,", "q0 = [-1.5707963267948966,"), "key robot.q0 = .* has 5 values: the arm 'ur5' has 6 joints"),
    (("clearance = 0.05", "clearance = -0.02"), "key surface.clearance = -0.02 puts the table 0.02 m above the tool tip"),
    (('law = "joint_pd"', 'law = "pid"'), "key controller.law = 'pid': unknown; allowed: joint_pd, spatial_stiffness"),
    (("kd = [", "kv = ["), "key controller.gains.kv: unknown gain of joint_pd; allowed: kp, kd, kp_q1"),
    (("[horizon]", '[reference.path]\ntype = "waypoints"\npoints = [[0.01, 0.0], [0.02, 0.0]]\ntimes = [0.05, 0.02]\n[horizon]'),
     r"key reference.path.times = \[0.05, 0.02\]: times must increase"),
    (("[horizon]", '[reference.path]\ntype = "csv"\nfile = "path.csv"\n[horizon]'),
     "key reference.path.file = 'path.csv': its columns are \\['time', 'x'\\]; must be t, x, y"),
    (("q0 = [0.0, -1.5707963267948966,", "q0 = [9.0, -1.5707963267948966,"),
     r"key robot.q0\[0\] = 9 is beyond the limits"),
    (("[horizon]", '[reference.path]\ntype = "line"\nto = [3.0, 0.0]\ntime = 0.05\n[horizon]'),
     r"\[reference.path\]: at t = .* beyond its reach"),
    (("clearance = 0.05", "clearance = 5.0"), r"\[surface\]: the surface is .* beyond its reach"),
    (("length = 0.1", "length = 0.1\npayload = 200.0"), "key robot.q0: the gravity load alone at q0 needs"),
    (("armature = 0.1", "armature = 0.1\ncolour = 3"), r"\[robot\]: Object contains unknown field `colour`"),
])
@pytest.mark.slow
def test_bad_files_are_one_line_naming_the_key(tmp_path, change, message):
    (tmp_path / "path.csv").write_text("time,x\n0,0\n")
    file = tmp_path / "cell.toml"
    assert change[0] in BASE
    file.write_text(BASE.replace(change[0], change[1], 1))
    with pytest.raises(InputError, match=message) as err:
        df.scenario(str(file))
    assert "\n" not in str(err.value) and str(file) in str(err.value)


@pytest.mark.slow
def test_a_file_is_taken_wherever_a_name_is(tmp_path, capsys):
    file = tmp_path / "cell.toml"
    file.write_text(BASE)
    assert main(["parameters", str(file)]) == 0
    assert "kp_q1" in capsys.readouterr().out
    assert main(["simulate", str(file), "--duration", "0.01", "--out", str(tmp_path / "t.csv")]) == 0
    assert (tmp_path / "t.csv").read_text().count("\n") == 7  # the header and the samples at 0, 2, 4, 6, 8 and 10 ms


def test_the_parser_names_the_scenarios_for_a_bad_name(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "nope", "--out", "x.csv"])
    err = capsys.readouterr().err
    assert "invalid choice: 'nope'" in err and "panda_hold" in err and ".toml" in err and err.count("\n") == 1


def test_a_config_takes_a_scenario_file_relative_to_itself(tmp_path):
    from diffforce.studies.config import reader, schema
    (tmp_path / "cells").mkdir()
    (tmp_path / "cells" / "cell.toml").write_text(BASE)
    (tmp_path / "tune.toml").write_text('scenario = "cells/cell.toml"\n')
    cfg = reader.load(tmp_path / "tune.toml")
    assert cfg["scenario"] == str(tmp_path / "cells" / "cell.toml")
    decoded = schema.msgspec.convert({**cfg, "set": {}}, schema.Base)
    # the file's own timing unless the config says otherwise
    own = df.scenario(cfg["scenario"])
    assert leaves_equal(reader.base_scenario(decoded), own)
    other = "continuous" if own.control == "sampled" else "sampled"
    decoded = schema.msgspec.convert({**cfg, "set": {}, "control": other}, schema.Base)
    assert reader.base_scenario(decoded).control == other


@pytest.mark.slow
def test_waypoints_are_reached_at_their_times_with_a_smooth_law(tmp_path):
    file = tmp_path / "cell.toml"
    file.write_text(BASE.replace("[horizon]", '[reference.path]\ntype = "waypoints"\npoints = [[0.02, 0.0], [0.02, 0.03]]\n'
                                 'times = [0.04, 0.08]\n[horizon]'))
    ref = df.scenario(str(file)).reference
    t = jnp.array([0.0, 0.02, 0.04, 0.06, 0.08, 0.2])
    ref = ref._replace(position=jax.vmap(ref.position), lateral=jax.vmap(ref.lateral))
    smooth = lambda s: s**3 * (10 - 15 * s + 6 * s**2)
    np.testing.assert_allclose(ref.position(t), [0, 0.02 * smooth(0.5), 0.02, 0.02, 0.02, 0.02], atol=2e-6)
    np.testing.assert_allclose(ref.lateral(t), [0, 0, 0, 0.03 * smooth(0.5), 0.03, 0.03], atol=2e-6)
