"""The law registry (control/laws.py: the spatial laws of control/operational.py and control/deployed/,
the planar ones of control/controllers.py): every law is one class holding its gains, torque, memory and step-rate rule, and
nothing outside them names a law."""
import re

import numpy as np
import pytest
from paths import ROOT

import diffforce as df
from diffforce.control import controllers, laws, operational


@pytest.mark.parametrize("registry,base", [(laws.SPATIAL, operational.Law), (controllers.LAWS, controllers.PlanarLaw)])
def test_every_law_is_one_class_with_its_gains_and_torque(registry, base):
    assert registry and len({law.__name__ for law in registry.values()}) == len(registry)
    for gains, law in registry.items():
        assert issubclass(law, base) and law.gains is gains, law
        assert law.torque is not base.torque, f"{law.__name__} has no torque"
        assert law.rates is not base.rates or base is operational.Law, f"{law.__name__} has no step-rate rule"
        assert callable(gains.fields), f"{gains.__name__} declares no fields"
        if base is operational.Law:  # memory comes in pairs: a law that starts one updates it
            assert (law.init is base.init) == (law.update is base.update), law
        assert law.settles in ("step", "tracking")


def test_the_spatial_registry_is_what_checks_and_documents_the_laws():
    spec = (ROOT / "docs" / "spec.md").read_text()
    for gains in laws.SPATIAL:
        assert f"`{gains.__name__}`" in spec, f"docs/spec.md does not list {gains.__name__}"
    assert set(laws.SPATIAL) >= {law.gains for law in operational.BUILT_IN}


def test_nothing_outside_the_registries_branches_on_a_law():
    names = "|".join(g.__name__ for g in (*laws.SPATIAL, *controllers.LAWS))
    pattern = re.compile(rf"isinstance\([^)]*\b({names})\b")
    for path in (ROOT / "src" / "diffforce").rglob("*.py"):
        if path.name in ("operational.py", "controllers.py"):
            continue
        hits = [line.strip() for line in path.read_text().splitlines() if pattern.search(line)]
        assert not hits, f"{path.relative_to(ROOT)} branches on a law: {hits}"


@pytest.mark.slow
@pytest.mark.parametrize("name", list(df.SCENARIOS))
def test_every_built_in_scenario_has_a_registered_law_with_a_finite_step_rate(name):
    if name.startswith(("panda", "ur5")):
        pytest.importorskip("cmeel")
    df.configure()
    scn = df.scenario(name)
    registry = laws.SPATIAL if isinstance(scn.plant.arm, df.spatial.SpatialArm) else controllers.LAWS
    assert type(scn.gains) in registry
    from diffforce.simulation.validation import step_rate
    assert np.isfinite(float(step_rate(scn))) and float(step_rate(scn)) > 0


@pytest.mark.slow
@pytest.mark.parametrize("joint", [7, 5])
@pytest.mark.parametrize("bad", [1e7, np.nan])
def test_a_robot_whose_wrist_alone_diverges_is_reported_diverged(joint, bad):
    """The divergence check (analysis/metrics.py, the `stable` of every sweep row and metric) reads
    every joint's position and velocity, not the planar arm's two: a Panda trajectory with only one
    wrist joint's velocity gone (beyond |x| < 10⁶, or NaN) is not stable."""
    pytest.importorskip("cmeel")
    df.configure()
    traj = {k: np.asarray(v) for k, v in df.simulate(df.scenario("panda_hold", duration=0.05)).items()}
    assert bool(df.metrics.trajectory_metrics(traj, "position")["stable"])
    broken = dict(traj, **{f"dq{joint}": traj[f"dq{joint}"].copy()})
    broken[f"dq{joint}"][-10:] = bad
    assert not bool(df.metrics.trajectory_metrics(broken, "position")["stable"])
    from diffforce.simulation import samples
    typed = samples.from_columns(traj)
    assert typed.dof == 7 and len(typed.joint_state()) == 14
    assert all(x is typed.q[i] for i, x in enumerate(typed.joint_state()[:7]))
