"""XLA configured by the package: tested by what it does to the compiled program, in fresh processes."""
import json
import os
import subprocess
import sys

import pytest

from diffforce import _xla

COMPILED = """
import json, sys, warnings
warnings.simplefilter("always")
{before}
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    import diffforce as df
import jax
jax.config.update("jax_enable_x64", True)  # float64: the loop's carry is above XLA's 1 kB default
import jax.numpy as jnp
scn = df.scenario("stiffness_slanted")
ise = df.Reducer(lambda s0: jnp.zeros(()), lambda acc, s, w: acc + w * (s["f_d"] - s["f_n"]) ** 2, lambda acc: acc)
text = jax.jit(lambda s: df.rollout(s, ise)).lower(scn).compile().as_text()
# 64 lanes of 7 chained 3x3 products, as the spatial dynamics write them
mm = lambda A, B: jnp.sum(A[..., :, :, None] * B[..., None, :, :], axis=-2)
batched = jax.jit(lambda R: mm(mm(R, R), jnp.swapaxes(R, -1, -2))).lower(jnp.ones((64, 7, 3, 3))).compile().as_text()
print(json.dumps({{"one_kernel": "xla_cpu_small_call" in text, "flags": __import__("os").environ.get("XLA_FLAGS", ""),
                  "library_calls": "ynn_fusion" in batched, "warnings": [str(w.message) for w in caught]}}))
"""


def compiled(env=None, before=""):
    full = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", _xla.OFF_SWITCH)}
    full.update(env or {})
    out = subprocess.run([sys.executable, "-c", COMPILED.format(before=before)], env=full, capture_output=True,
                         text=True, check=True, cwd=os.path.dirname(__file__))
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_importing_diffforce_makes_the_rollout_loop_one_kernel():
    assert compiled()["one_kernel"]


@pytest.mark.slow
def test_the_off_switch_leaves_xla_alone():
    result = compiled({_xla.OFF_SWITCH: "0"})
    assert not result["one_kernel"] and "xla_backend_extra_options" not in result["flags"]
    assert "ynn" not in result["flags"]


@pytest.mark.slow
def test_small_batched_products_stay_fused_code_not_library_calls():
    """jaxlib 0.10 hands a batch of 3x3 products to YNNPACK (6x slower per lane, measured); the
    flag diffforce sets keeps them in XLA's fused code. Where the jaxlib has no such flag there is
    nothing to turn off."""
    if _xla._jaxlib_version() < _xla.LIBRARY_FLAGS["--xla_cpu_experimental_ynn_fusion_type"][1]:
        pytest.skip("this jaxlib predates YNNPACK fusions")
    assert compiled({_xla.OFF_SWITCH: "0"})["library_calls"]  # what XLA does by itself
    result = compiled()
    assert not result["library_calls"] and "--xla_cpu_experimental_ynn_fusion_type=" in result["flags"].split()


def test_library_flags_respect_the_users_and_the_jaxlib_version():
    assert _xla.library_flags("", jaxlib=(0, 10)) == ["--xla_cpu_experimental_ynn_fusion_type="]
    assert _xla.library_flags("--xla_cpu_experimental_ynn_fusion_type=LIBRARY_FUSION_TYPE_DOT", jaxlib=(0, 10)) == []
    assert _xla.library_flags("", jaxlib=(0, 9)) == []


@pytest.mark.slow
def test_the_users_flags_and_values_are_kept():
    user = "--xla_cpu_enable_fast_math=false --xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1"
    result = compiled({"XLA_FLAGS": user})
    assert "--xla_cpu_enable_fast_math=false" in result["flags"]
    extra = next(t for t in result["flags"].split() if t.startswith(_xla.EXTRA + "="))
    assert _xla._parse(extra.split("=", 1)[1])["xla_cpu_small_while_loop_byte_threshold"] == "1"
    assert not result["one_kernel"]  # the user's threshold (1 byte) wins over ours


@pytest.mark.slow
def test_a_backend_started_first_gets_one_warning_saying_what_to_set():
    result = compiled(before="import jax; jax.numpy.zeros(1).block_until_ready()")
    assert not result["one_kernel"]
    assert len(result["warnings"]) == 1 and "XLA_FLAGS=" in result["warnings"][0]
    assert "xla_cpu_small_while_loop_byte_threshold=1000000000" in result["warnings"][0]


def test_merged_adds_only_missing_options():
    flags = "--a=1 --xla_backend_extra_options=x=2,y"
    out = _xla.merged(flags, {"x": "9", "z": None, "w": "3"})
    assert out.split()[0] == "--a=1"
    assert _xla._parse(out.split()[1].split("=", 1)[1]) == {"x": "2", "y": None, "z": None, "w": "3"}
    assert _xla.missing({"x": "1", "q": None}, flags) == {"q": None}


@pytest.mark.slow
def test_a_second_command_in_a_fresh_process_compiles_nothing_new(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the test suite's own cache: this test needs one of its own
    env.update({"DIFFFORCE_CACHE_DIR": str(tmp_path / "cache"), "DIFFFORCE_COMPILATION_CACHE": "1"})
    cmd = [sys.executable, "-m", "diffforce.cli", "simulate", "hybrid_wall", "--duration", "0.05", "--out", str(tmp_path / "t.csv")]
    subprocess.run(cmd, env=env, check=True, capture_output=True, cwd=tmp_path)
    first = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert first, "the first run wrote no cache entries"
    subprocess.run(cmd, env=env, check=True, capture_output=True, cwd=tmp_path)
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == first  # every program came from the cache


SETTINGS = """
import json, os
import diffforce as df, diffforce.cli, diffforce.studies.sweeps.run  # every module, the command line's included
import jax
from jax._src import xla_bridge
started = xla_bridge.backends_are_initialized()  # a module-level array would start it, fixing the devices
before = {"started": started, "x64": bool(jax.config.jax_enable_x64), "devices": jax.device_count(),
          "device_flag": "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", "")}
df.configure()
print(json.dumps({**before, "x64_after": bool(jax.config.jax_enable_x64)}))
"""


@pytest.mark.slow
def test_importing_changes_neither_precision_nor_devices_until_configure_is_called():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", SETTINGS], env=env, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"started": False, "x64": False, "devices": 1, "device_flag": False, "x64_after": True}


@pytest.mark.slow
def test_configure_splits_the_cpu_before_the_backend_starts_and_says_when_too_late():
    script = ("import json, diffforce as df, jax, warnings\n"
              "df.configure(cpu_devices=3)\n"
              "with warnings.catch_warnings(record=True) as w:\n"
              "    warnings.simplefilter('always'); df.configure(cpu_devices=2)\n"
              "print(json.dumps({'devices': jax.device_count(), 'warned': [str(x.message) for x in w]}))")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["devices"] == 3
    assert len(result["warned"]) == 1 and "takes effect only before it starts" in result["warned"][0]


def test_sweeps_get_multi_output_fusion_for_planar_arms_only(tmp_path):
    """With it, the Panda press's sweep program did not finish compiling in 6 minutes (26 s without)."""
    import argparse

    from diffforce.cli import _multi_output_fusion
    robot, planar, broken = tmp_path / "robot.toml", tmp_path / "planar.toml", tmp_path / "broken.toml"
    robot.write_text('scenario = "panda_press_table"\n')
    planar.write_text('scenario = "stiffness_slanted"\n')
    broken.write_text('scenario = "stiffness_slanted\n')
    deep = tmp_path / "deep.toml"
    deep.write_text('scenario = "stiffness_slanted"\nx = ' + "[" * 2000 + "]" * 2000 + "\n")  # tomllib: RecursionError
    assert not _multi_output_fusion(argparse.Namespace(config=str(robot)))
    assert _multi_output_fusion(argparse.Namespace(config=str(planar)))
    # a config that cannot be read keeps the option: the sweep itself then says what is wrong
    assert _multi_output_fusion(argparse.Namespace(config=str(broken)))
    assert _multi_output_fusion(argparse.Namespace(config=str(deep)))
    assert _multi_output_fusion(argparse.Namespace(config=str(tmp_path / "missing.toml")))
