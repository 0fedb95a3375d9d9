"""Physically consistent robots (mass > 0, inertias a real body's) at URDF load, in `check` and
traced in `valid` (NaN values and NaN gradients), and the URDF loader's own checks of the file."""
import logging
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from planar_urdf import as_spatial, planar_urdf

import diffforce as df
from diffforce.analysis import stability
from diffforce.errors import InputError
from diffforce.physics import spatial, urdf
from diffforce.simulation import validation


def link(name, mass=1.0, inertia=(0.1, 0.1, 0.1, 0.0, 0.0, 0.0)):
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    return (f'<link name="{name}"><inertial><mass value="{mass}"/><inertia ixx="{ixx}" iyy="{iyy}" izz="{izz}" '
            f'ixy="{ixy}" ixz="{ixz}" iyz="{iyz}"/></inertial></link>')


def joint(name, parent, child, kind="revolute", xyz="0 0 0"):
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}"/><axis xyz="0 0 1"/></joint>')


def robot(*parts):
    return f'<robot name="r">{"".join(parts)}</robot>'


ARM = (link("base", 0.0, (0,) * 6), link("upper"), link("fore"), joint("shoulder", "base", "upper"),
       joint("elbow", "upper", "fore", xyz="0.5 0 0"))


def refused(text, **kwargs) -> str:
    with pytest.raises(InputError) as err:
        urdf.load(text, **kwargs)
    message = str(err.value)
    assert "\n" not in message
    return message


# ---------------------------------------------------------------------------------------------
# The rule itself, against eigenvalues by NumPy

def test_the_inertia_rule_agrees_with_the_principal_moments_from_numpy():
    """Random bodies: principal moments drawn to obey or break the triangle inequalities (some
    negative), turned by a random rotation; the rule (principal minors, no eigen-solver) against
    numpy's eigenvalues, NumPy and traced JAX alike. Draws within 1e-3 of the border are left out."""
    rng = np.random.default_rng(7)
    J = rng.uniform(-0.5, 2.0, (4000, 3))
    Q, _ = np.linalg.qr(rng.normal(size=(4000, 3, 3)))
    I = np.einsum("nij,nj,nkj->nik", Q, J, Q)
    lam = np.linalg.eigvalsh(I)
    slack = np.min(np.concatenate([lam, lam.sum(axis=1, keepdims=True) - 2 * lam], axis=1), axis=1)
    clear = np.abs(slack) > 1e-3 * np.abs(lam.sum(axis=1))
    expected = slack[clear] >= 0
    assert 0.2 < expected.mean() < 0.8  # both kinds drawn
    np.testing.assert_array_equal(spatial.consistent_inertia(I[clear]), expected)
    np.testing.assert_array_equal(np.asarray(jax.jit(spatial.consistent_inertia)(jnp.asarray(I[clear]))), expected)
    # borders: a point mass (0), a thin rod (ixx = iyy, izz = 0, rounded), a flat plate (izz = ixx + iyy)
    border = np.array([np.zeros((3, 3)), np.diag([1 / 12, 1 / 12, 0.0]), np.diag([0.3, 0.7, 1.0 + 1e-9])])
    assert spatial.consistent_inertia(border).all()
    asymmetric = np.diag([1.0, 1.0, 1.0]) + np.array([[0, 0.1, 0], [0, 0, 0], [0, 0, 0]])
    assert not spatial.consistent_inertia(asymmetric)


# ---------------------------------------------------------------------------------------------
# URDF load: each link's own inertial before it is lumped; the tree

@pytest.mark.parametrize("fore, parts, names", [
    # a negative eigenvalue though every diagonal entry is positive and obeys the triangle inequalities
    (link("fore", 1.0, (1.0, 1.0, 1.0, 0.0, 0.8, 0.8)), (), ["link 'fore'", "principal moments -0.131"]),
    (link("fore", 1.0, (0.35, 0.2, 0.1, 0.0, 0.0, 0.0)), (), ["link 'fore'", "ixx=0.35", "triangle"]),
    # an off-path gripper link of negative mass, lumped into the forearm: the sum stays positive
    (link("fore"), (link("finger", -0.3), joint("grip", "fore", "finger", "prismatic", "0.2 0 0")),
     ["link 'finger'", "mass -0.3 kg", ">= 0"]),
    (link("fore"), (link("tag", 0.0, (0.01, 0.01, 0.01, 0.0, 0.0, 0.0)), joint("tag_joint", "fore", "tag", "fixed")),
     ["link 'tag'", "mass 0 but inertia"]),
])
def test_an_impossible_link_is_named_before_it_is_lumped(fore, parts, names):
    message = refused(robot(*ARM, *parts).replace(link("fore"), fore), end_link="fore")
    assert all(n in message for n in names), message


@pytest.mark.parametrize("parts, names", [
    # a 3-link loop hanging from nothing (beside the arm): each link has one parent, none is a root
    ((link("p"), link("q"), link("s"), joint("pq", "p", "q"), joint("qs", "q", "s"), joint("sp", "s", "p")),
     ["cycle", "is its own ancestor", "'pq'", "'qs'", "'sp'"]),
    # a loop closed back onto the arm: the upper arm gets a second parent
    ((link("wrist"), joint("wrist_joint", "fore", "wrist"), joint("back", "wrist", "upper")),
     ["link 'upper' is the child of two joints", "'shoulder'", "'back'"]),
    ((joint("tool_joint", "fore", "probe", "fixed"),), ["joint 'tool_joint'", "child link 'probe'", "does not define"]),
    ((link("probe"), joint("tool_joint", "flange", "probe", "fixed")), ["joint 'tool_joint'", "parent link 'flange'"]),
    ((link("upper"),), ["link 'upper' is defined twice"]),
])
def test_a_urdf_that_is_no_tree_is_named(parts, names):
    message = refused(robot(*ARM, *parts), end_link="fore")
    assert all(n in message for n in names), message


def test_malformed_xml_gives_the_parsers_message_and_line():
    message = refused(robot(*ARM).replace("</robot>", "\n\n<link name='x'>\n</robot>"))
    assert "line 4" in message and "mismatch" in message, message


def test_a_wrong_tool_or_armature_is_named():
    assert "tool has shape (3, 3)" in refused(robot(*ARM), tool=np.eye(3))
    turned = np.eye(4)
    turned[:3, :3] = 2 * np.eye(3)
    assert "RᵀR = 1" in refused(robot(*ARM), tool=turned)
    message = refused(robot(*ARM), armature=[0.1, 0.2, 0.3])
    assert "armature has 3 values" in message and "shoulder, elbow" in message
    assert ">= 0" in refused(robot(*ARM), armature=-0.1)


def test_a_massless_link_is_accepted_where_its_joint_has_armature():
    """The forearm carries nothing: its joint's inertia is its armature alone (M22 = armature; the
    shoulder's M11 = armature + the upper arm's izz)."""
    text = robot(*ARM).replace(link("fore"), '<link name="fore"/>')
    assert "joint 'elbow'" in refused(text, end_link="fore")
    arm = urdf.load(text, end_link="fore", armature=0.3)
    M, (mass, com, _) = jax.jit(lambda arm: (spatial.mass_matrix(arm, jnp.array([0.4, -0.7])), spatial.bodies(arm)))(arm)
    np.testing.assert_allclose(np.asarray(M), [[0.3 + 0.1, 0.0], [0.0, 0.3]], rtol=1e-12, atol=1e-15)
    assert np.all(np.isfinite(np.asarray(com))) and float(mass[-1]) == 0.0


@pytest.mark.slow
def test_a_long_chain_hanging_off_the_arm_loads_quickly_and_is_lumped():
    """20000 links of 1 kg, 1 mm apart along x from the forearm's frame, lumped into it (no
    recursion): their mass, centre of mass (the mean of the points) and inertia about it (a row of
    point masses: Σ m (x - x̄)² about y and z, plus each link's own 0.1 kg m²)."""
    n = 20000
    chain = [link(f"c{i}") + joint(f"cj{i}", "fore" if i == 0 else f"c{i - 1}", f"c{i}", "revolute", "0.001 0 0")
             for i in range(n)]
    start = time.perf_counter()
    arm = urdf.load(robot(*ARM, *chain), end_link="fore")
    assert time.perf_counter() - start < 15.0  # linear: seconds; a cycle or a deep recursion never returned
    x = 0.001 * np.arange(1, n + 1)
    xs = np.concatenate([[0.0], x])  # the forearm itself at its origin
    assert float(arm.mass[1]) == pytest.approx(n + 1, rel=1e-12)
    np.testing.assert_allclose(np.asarray(arm.com[1]), [xs.mean(), 0.0, 0.0], rtol=1e-12, atol=1e-12)
    spread = np.sum((xs - xs.mean()) ** 2)
    np.testing.assert_allclose(np.diag(np.asarray(arm.inertia[1])), 0.1 * (n + 1) + np.array([0.0, spread, spread]), rtol=1e-10)


def test_a_string_with_an_encoding_declaration_loads_and_nothing_is_logged(caplog):
    path = urdf.robot_description("panda_description/urdf/panda.urdf") if _robots() else None
    text = path.read_text() if path else robot(*ARM)
    body = text[text.index("?>") + 2:] if text.lstrip().startswith("<?xml") else text
    declared = '<?xml version="1.0" encoding="UTF-8"?>\n' + body
    end = "panda_link8" if path else "fore"
    with caplog.at_level(logging.DEBUG):
        arm = urdf.load(declared, end_link=end)
        with pytest.raises(InputError):
            urdf.load(declared.replace("</robot>", "<link name='x'></robot>"), end_link=end)
    # JAX's own debug lines (tracing and compiling the loader's small programs, the first time in a
    # process or after its programs are freed, and the compilation cache's file lock) are not the loader's
    assert not [r for r in caplog.records if not r.name.startswith(("jax", "filelock"))]
    np.testing.assert_array_equal(np.asarray(arm.mass), np.asarray(urdf.load(path or text, end_link=end).mass))


def _robots() -> bool:
    from diffforce.simulation import robots
    return robots.available()


def test_entities_are_neither_fetched_nor_expanded(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("SECRET")
    external = (f'<?xml version="1.0"?><!DOCTYPE r [<!ENTITY s SYSTEM "file://{secret}">]>'
                + robot(*ARM).replace('name="r"', 'name="&s;"'))
    laughs = ('<?xml version="1.0"?><!DOCTYPE r [<!ENTITY a "aaaaaaaaaa">' + "".join(
        f'<!ENTITY {chr(98 + k)} "{("&" + chr(97 + k) + ";") * 10}">' for k in range(8)) + ']>'
        + robot(*ARM).replace('name="r"', 'name="&i;"'))
    for text in (external, laughs):
        start = time.perf_counter()
        message = refused(text, end_link="fore")
        assert "SECRET" not in message and time.perf_counter() - start < 2.0


# ---------------------------------------------------------------------------------------------
# check, valid and the poisoned rollout: NaN values and NaN gradients

@pytest.fixture(scope="module")
def spatial_scn():
    planar = df.scenario("stiffness_slanted", duration=0.02)
    return as_spatial(planar, urdf.load(planar_urdf("cartesian"), gravity=(0.0, -9.81, 0.0)), [1, 0])


@pytest.mark.slow  # check's first start measures compile op by op
def test_check_names_an_impossible_parameter_after_it_is_set(spatial_scn):
    validation.check(spatial_scn)
    with pytest.raises(InputError, match=r"payload=-0.2 is invalid: must be >= 0 kg"):
        validation.check(df.with_params(spatial_scn, payload=-0.2))
    with pytest.raises(InputError, match=r"mass_2=0.0 kg of link 'slide_x' .* armature_2 > 0"):
        validation.check(df.with_params(spatial_scn, mass_2=0.0))
    arm = spatial_scn.plant.arm
    bad = arm.replace(inertia=arm.inertia.at[0].set(jnp.diag(jnp.array([0.1, 0.5, 0.1]))))
    scn = spatial_scn.replace(plant=spatial_scn.plant._replace(arm=bad))
    with pytest.raises(InputError, match=r"inertia of link 'slide_y' \(moved by joint 'q2'\) is not physically consistent"):
        validation.check(scn)
    validation.check(df.with_params(spatial_scn, mass_2=0.0, armature_2=0.05))  # the joint's inertia: its armature


@pytest.mark.slow
def test_valid_applies_the_same_rule_traced(spatial_scn):
    valid = jax.jit(validation.valid)  # one program for every scenario below (their shapes are one)
    arm = spatial_scn.plant.arm
    bad = arm.replace(inertia=arm.inertia.at[0].set(jnp.diag(jnp.array([0.1, 0.5, 0.1]))))
    assert valid(spatial_scn) and valid(df.with_params(spatial_scn, payload=0.0))
    assert not valid(spatial_scn.replace(plant=spatial_scn.plant._replace(arm=bad)))
    assert not valid(spatial_scn.replace(model=spatial_scn.model._replace(arm=bad)))
    assert not valid(df.with_params(spatial_scn, payload=-0.2)) and not valid(df.with_params(spatial_scn, mass_2=0.0))
    assert valid(df.with_params(spatial_scn, mass_2=0.0, armature_2=0.05))


def test_the_poison_reaches_the_cotangent():
    """poisoned (every rollout's and reduction's output): NaN value and NaN derivative where not ok,
    the function and its derivative where ok (reverse and forward mode)."""
    from diffforce.simulation.rollout import poisoned
    f = lambda p: poisoned({"y": 3.0 * p ** 2, "flag": p > 0}, p >= 0)["y"]
    assert jax.grad(f)(2.0) == 12.0 and jax.jvp(f, (2.0,), (1.0,))[1] == 12.0 and f(2.0) == 12.0
    assert np.isnan(f(-1.0)) and np.isnan(jax.grad(f)(-1.0)) and np.isnan(jax.jvp(f, (-1.0,), (1.0,))[1])


@pytest.mark.slow
def test_an_invalid_traced_payload_gives_a_nan_value_and_a_nan_gradient(spatial_scn):
    """The rollout of the Cartesian arm written as URDF under jit(value_and_grad) in the payload."""
    height = df.Reducer(lambda s0: 0.0, lambda acc, s, w: acc + w * s["q1"] ** 2, lambda acc: acc)
    loss = jax.jit(jax.value_and_grad(lambda p: df.rollout(df.with_params(spatial_scn, payload=p), height)))
    value, grad = loss(0.3)
    assert np.isfinite(value) and np.isfinite(grad) and grad != 0.0
    value, grad = loss(-0.3)
    assert np.isnan(value) and np.isnan(grad)


def test_the_stability_margin_of_an_invalid_plant_is_nan(spatial_scn):
    lam = jnp.array([0.5 + 0.1j, 0.9, -0.2])
    margin = jax.jit(stability.margin)
    good = margin(spatial_scn.replace(control="sampled"), lam)
    assert float(good.value) == pytest.approx(0.9)
    bad = margin(df.with_params(spatial_scn, payload=-1.0).replace(control="sampled"), lam)
    assert np.isnan(float(bad.value)) and np.isnan(float(bad.natural_frequency))
