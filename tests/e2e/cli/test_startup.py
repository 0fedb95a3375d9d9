"""The command line answers what needs no simulation without starting JAX (docs/spec.md §7)."""
import subprocess
import sys

import diffforce
from diffforce.simulation import catalog, library, robots


def _fresh(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout


def test_help_and_scenarios_do_not_import_jax():
    out = _fresh("import sys\nfrom diffforce import cli\n"
                 "for argv in (['scenarios'], ['--help'], ['simulate', '--help']):\n"
                 "    try:\n        cli.main(argv)\n    except SystemExit:\n        pass\n"
                 "print('JAX_IMPORTED' if 'jax' in sys.modules else 'NO_JAX')")
    assert out.strip().endswith("NO_JAX") and "panda_press_table" in out and "(`diffforce scenarios` says" in out


def test_import_diffforce_is_lazy_and_every_export_resolves():
    assert _fresh("import sys, diffforce\nprint('jax' in sys.modules)").strip() == "False"
    assert set(diffforce.__all__) == set(diffforce._EXPORTS)
    for name in diffforce.__all__:
        assert getattr(diffforce, name) is not None, name


def test_the_catalog_names_every_scenario_function_and_nothing_else():
    assert list(library.SCENARIOS) == list(catalog.ALL)
    for name, (build, source) in library.SCENARIOS.items():
        assert build.__name__ == name and source == catalog.ALL[name]
    assert set(robots.SCENARIOS) == set(catalog.ROBOTS)
