"""Every bad input of docs/spec.md §9 gets an error naming the parameter, its value and what is allowed."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

import diffforce as df
from diffforce import cli
from diffforce.errors import InputError
from diffforce.physics.vec import Vec2
from diffforce.simulation.scenario import steps_for


def base(name="stiffness_slanted"):
    return df.scenario(name).replace(steps=10)


@pytest.mark.parametrize("key,value,message", [
    ("m1", 0.0, "m1=0.0 is invalid: must be > 0 kg"),
    ("m2", -1.0, "m2=-1.0 is invalid: must be > 0 kg"),
    ("m1_model", 0.0, "m1_model=0.0 is invalid: must be > 0 kg"),
    ("k_e", 0.0, "k_e=0.0 is invalid: must be > 0 N/m"),
    ("k_e_model", -5.0, "k_e_model=-5.0 is invalid: must be > 0 N/m"),
    ("kp", 0.0, "kp=0.0 is invalid: must be > 0"),
    ("kv", -1.0, "kv=-1.0 is invalid: must be >= 0"),
    ("k_e", math.nan, "k_e=nan is invalid: must be finite"),
    ("m2", math.inf, "m2=inf is invalid: must be finite"),
    ("b_e", -2.0, "b_e=-2.0 is invalid: must be >= 0 N s/m"),
    ("mu", -0.1, "mu=-0.1 is invalid: must be >= 0"),
])
def test_bad_parameter_values(key, value, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        df.simulate(df.with_params(base(), **{key: value}))


def test_negative_hybrid_gain():
    with pytest.raises(InputError, match=r"kNv=-3.0 is invalid: must be >= 0"):
        df.simulate(df.with_params(base("hybrid_slanted"), kNv=-3.0))


@pytest.mark.parametrize("dt", [0.0, -1e-3, math.nan])
def test_bad_dt(dt):
    with pytest.raises(InputError, match="dt="):
        df.simulate(base().replace(dt=jnp.asarray(dt)))


@pytest.mark.parametrize("duration,dt", [(0.0, 1e-3), (-1.0, 1e-3), (1.0005, 1e-3)])
def test_bad_horizon(duration, dt):
    with pytest.raises(InputError, match="duration="):
        steps_for(duration, dt)


def test_bad_steps():
    with pytest.raises(InputError, match=r"steps=0 is invalid: must be a positive integer"):
        df.simulate(base().replace(steps=0))


@pytest.mark.slow
def test_unstable_dt_is_refused_with_the_remedy():
    with pytest.raises(InputError, match=r"dt=0.01 s is too large .* exceeds 1.0 allowed for rk4; .* substeps >= 4"):
        df.simulate(df.with_params(base().replace(dt=jnp.asarray(0.01)), k_e=1e5))
    df.simulate(df.with_params(base().replace(dt=jnp.asarray(0.01), substeps=4), k_e=1e5))  # the remedy works


def test_unknown_names():
    with pytest.raises(InputError, match=r"unknown scenario 'nope'; known: stiffness_slanted"):
        df.scenario("nope")
    with pytest.raises(InputError, match=r"unknown parameter 'kTp' for scenario 'stiffness_slanted'; allowed: kp, kv"):
        df.with_params(base(), kTp=3.0)
    with pytest.raises(InputError, match=r"unknown parameter 'a' for scenario 'stiffness_slanted'"):
        df.with_params(base(), a=3.0)
    with pytest.raises(InputError, match=r"integrator='euler' is not one of"):
        df.simulate(base().replace(integrator="euler"))
    with pytest.raises(InputError, match=r"delay=2 needs control='sampled'"):
        df.simulate(base().replace(delay=2))


def test_start_outside_the_ellipse_valid_region():
    scn = df.scenario("stiffness_ellipse").replace(steps=10)
    with pytest.raises(InputError, match=r"q0=\[-1.0, 0.0\] puts the end effector at \[-1.0, 0.0\], outside the valid region of the plant surface Ellipse"):
        df.simulate(scn.replace(q0=jnp.array([-1.0, 0.0])))
    phi = np.deg2rad(40.0)
    with pytest.raises(InputError, match="outside the valid region"):
        df.simulate(scn.replace(q0=jnp.array([2 * np.cos(phi), np.sin(phi)])))


def test_circle_is_refused():
    with pytest.raises(InputError, match=r"a=1.0, b=1.0: the semi-axes must differ"):
        df.simulate(df.with_params(df.scenario("stiffness_ellipse").replace(steps=10), a=1.0, b=1.0))


def test_singular_jacobian_for_hybrid():
    # A model surface whose tangent coordinate is degenerate at q0: a plane with its tangent scaled
    # to zero makes J singular.
    scn = base("hybrid_slanted")
    bad = scn.model.surface._replace(tangent=Vec2(jnp.asarray(0.0), jnp.asarray(0.0)))
    with pytest.raises(InputError, match="the task Jacobian is singular"):
        df.simulate(scn.replace(model=scn.model._replace(surface=bad)))


@pytest.mark.parametrize("argv,message", [
    (["simulate", "stiffness_slanted", "--gains", "kp25", "--out", "x.csv"], "--gains: 'kp25' is not NAME=NUMBER"),
    (["simulate", "stiffness_slanted", "--gains", "kTp=3", "--out", "x.csv"], "unknown gain 'kTp'"),
    (["simulate", "hybrid_wall", "--set", "stiffness=3", "--out", "x.csv"], "unknown parameter 'stiffness'"),
    (["simulate", "hybrid_wall", "--set", "k_e=-1", "--out", "x.csv"], "k_e=-1.0 is invalid"),
    (["simulate", "hybrid_wall", "--duration", "0", "--out", "x.csv"], "duration=0.0"),
])
def test_command_line_errors(argv, message, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    assert message in capsys.readouterr().err


EAGER = """
import logging, jax, diffforce as df
df.configure()
jax.config.update("jax_log_compiles", True)
count = []
class Count(logging.Handler):
    def emit(self, record):
        count.append("Compiling" in record.getMessage())
logging.getLogger("jax").addHandler(Count()); logging.getLogger("jax").setLevel(logging.DEBUG)
df.check(df.scenario("panda_press_table"))
print(sum(count))
"""


@pytest.mark.slow
def test_a_robot_scenario_is_read_and_checked_in_a_few_programs():
    """Reading a robot's scenario file and checking it (its start, its step rate) compiles a few
    programs, not one per array operation (174 before the checks were compiled whole: time to the
    first answer, docs/performance.md). Counted in a fresh process without a compilation cache."""
    import os
    import subprocess
    import sys
    pytest.importorskip("cmeel")
    env = {**os.environ, "DIFFFORCE_COMPILATION_CACHE": "0", "JAX_ENABLE_COMPILATION_CACHE": "false"}
    out = subprocess.run([sys.executable, "-c", EAGER], env=env, capture_output=True, text=True, check=True)
    assert int(out.stdout.strip().splitlines()[-1]) <= 40
