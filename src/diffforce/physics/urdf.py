"""Spatial arms from URDF (docs/spec.md §12): a fixed-base serial chain from its root link to an end link.

The XML is read by lxml (safe settings below); the elements a dynamics model needs (links with their
<inertial>, joints with type, parent, child, <origin>, <axis>, <limit>, <dynamics>, <mimic>) are
read here into plain tuples, and nothing else (meshes, visuals, collisions, transmissions, Gazebo
tags) is looked at. This module turns the chain into a `SpatialArm`:

- the revolute, continuous and prismatic joints on the path from the root to `end_link` become the
  arm's joints; fixed joints on it fold into the next joint's placement or into the tool;
- every link hanging from a path link by fixed joints, or off the path altogether (a gripper's
  fingers: their joints are locked at zero, as a closed gripper), adds its mass and inertia to the
  path link it hangs from;
- inertials (mass, centre of mass, inertia tensor with its origin's rpy), joint axes and origins,
  position, velocity and effort limits and `<dynamics>` damping and friction are read as given;
  the URDF has no rotor inertia, so `armature` is a parameter (0 unless given).

Unsupported content is an InputError naming it: a floating or planar joint on the path, a mimic
joint on the path, a second root, a link moved by a joint but carrying no mass at all (unless the
joint has armature). So is what no robot can be, each found before any walk of the tree: malformed
XML (the parser's message and line; no entity is expanded or fetched, a DOCTYPE is refused), a joint
naming a link not defined, a link with two parents, a cycle, and a link moved by the arm whose own
inertial is no body's (spatial.consistent_inertia), checked before it is lumped into another.
"""
from pathlib import Path
from types import SimpleNamespace
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from diffforce.errors import InputError
from diffforce.physics.spatial import CONSISTENCY, SpatialArm, consistent_inertia

MOVABLE = ("revolute", "continuous", "prismatic")


# The XML parser's settings: no external entities or DTDs fetched, no entity expansion (a
# billion-laughs file), no network; a URDF has no use for a DTD, so one is refused outright.
_PARSER = dict(resolve_entities=False, no_network=True, load_dtd=False, huge_tree=False, remove_blank_text=True)


def _load(source):
    """The Robot (links and joints) of a URDF file path or XML text, parsed by lxml with safe
    settings (the parser's own message and line where it is malformed)."""
    from lxml import etree
    text = str(source)
    if isinstance(source, bytes):
        what, data = "text", source
    elif text.lstrip().startswith("<"):  # bytes: lxml refuses a str with an encoding declaration
        what, data = "text", text.encode("utf-8")
    else:
        path = Path(source)
        if not path.is_file():
            raise InputError(f"URDF file {text!r} does not exist")
        try:
            what, data = repr(text), path.read_bytes()
        except OSError as err:
            raise InputError(f"cannot read the URDF file {text!r}: {err.strerror or err}") from None
    try:
        root = etree.fromstring(data, parser=etree.XMLParser(**_PARSER))
    except etree.XMLSyntaxError as err:
        raise InputError(f"cannot read the URDF {what}: line {err.lineno}: {err.msg}") from None
    if root.getroottree().docinfo.doctype:
        raise InputError(f"the URDF {what} has a document type declaration (<!DOCTYPE ...>): not allowed in a URDF "
                         "(entities are not expanded)")
    if root.tag != "robot":
        raise InputError(f"the URDF {what}'s root element is <{root.tag}>: must be <robot>")
    return _robot(root, what)


class Inertial(NamedTuple):
    mass: float
    origin: np.ndarray  # 4×4: the centre of mass and the inertia's axes in the link's frame
    inertia: np.ndarray  # 3×3 about the centre of mass [kg m²]


class Link(NamedTuple):
    name: str
    inertial: Inertial | None


class Joint(NamedTuple):
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # 4×4: the joint frame in the parent link's frame
    axis: np.ndarray | None
    limit: SimpleNamespace | None  # lower, upper, velocity, effort (None where not given)
    dynamics: SimpleNamespace | None  # damping, friction
    mimic: SimpleNamespace | None  # joint


class Robot(NamedTuple):
    name: str
    links: list
    joints: list


def _numbers(element, attribute: str, count: int, default, where: str) -> np.ndarray:
    text = element.get(attribute) if element is not None else None
    if text is None:
        return np.asarray(default, float)
    try:
        values = np.array([float(v) for v in text.split()])
    except ValueError:
        values = np.zeros(0)
    if values.shape != (count,) or not np.all(np.isfinite(values)):
        raise InputError(f"{where}: {attribute}={text!r} must be {count} finite number(s)")
    return values


def _origin(element, where: str) -> np.ndarray:
    """The 4×4 transform of an <origin xyz rpy>: R = Rz(yaw) Ry(pitch) Rx(roll), URDF's fixed axes."""
    xyz = _numbers(element, "xyz", 3, np.zeros(3), where)
    r, p, y = _numbers(element, "rpy", 3, np.zeros(3), where)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    T = np.eye(4)
    T[:3, :3] = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                 [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                 [-sp, cp * sr, cp * cr]]
    T[:3, 3] = xyz
    return T


def _optional(element, names: tuple, where: str) -> SimpleNamespace | None:
    if element is None:
        return None
    return SimpleNamespace(**{n: (None if element.get(n) is None else float(_numbers(element, n, 1, 0.0, where)[0]))
                              for n in names})


def _robot(root, what: str) -> Robot:
    """The links and joints of a <robot> element."""
    name = root.get("name", "")
    links, joints = [], []
    for el in root.findall("link"):
        link = el.get("name")
        if not link:
            raise InputError(f"the URDF {what} has a <link> without a name")
        where = f"link {link!r}"
        inertial = el.find("inertial")
        if inertial is not None:
            mass = inertial.find("mass")
            I = inertial.find("inertia")
            values = {k: float(_numbers(I, k, 1, 0.0, f"{where} <inertia>")[0])
                      for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
            tensor = np.array([[values["ixx"], values["ixy"], values["ixz"]],
                               [values["ixy"], values["iyy"], values["iyz"]],
                               [values["ixz"], values["iyz"], values["izz"]]])
            inertial = Inertial(float(_numbers(mass, "value", 1, 0.0, f"{where} <mass>")[0]),
                                _origin(inertial.find("origin"), f"{where} <inertial><origin>"), tensor)
        links.append(Link(link, inertial))
    for el in root.findall("joint"):
        joint = el.get("name")
        if not joint:
            raise InputError(f"the URDF {what} has a <joint> without a name")
        where = f"joint {joint!r}"
        parent, child = el.find("parent"), el.find("child")
        if parent is None or child is None or not parent.get("link") or not child.get("link"):
            raise InputError(f"{where} lacks <parent link=...> or <child link=...>")
        kind = el.get("type")
        if kind not in (*MOVABLE, "fixed", "floating", "planar"):
            raise InputError(f"{where} has type {kind!r}: a URDF joint is revolute, continuous, prismatic, fixed, "
                             "floating or planar")
        axis = el.find("axis")
        axis = None if axis is None else _numbers(axis, "xyz", 3, (1.0, 0.0, 0.0), f"{where} <axis>")
        if axis is not None and kind in MOVABLE and not np.linalg.norm(axis) > 0:
            raise InputError(f"{where}: <axis xyz> is zero: a moving joint needs a direction")
        mimic = el.find("mimic")
        joints.append(Joint(joint, kind, parent.get("link"), child.get("link"), _origin(el.find("origin"), where), axis,
                            _optional(el.find("limit"), ("lower", "upper", "velocity", "effort"), f"{where} <limit>"),
                            _optional(el.find("dynamics"), ("damping", "friction"), f"{where} <dynamics>"),
                            None if mimic is None else SimpleNamespace(joint=mimic.get("joint"))))
    return Robot(name, links, joints)


def _inertial(link) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, centre of mass, inertia about it in the link's axes) of a link; zeros if it has none."""
    if link.inertial is None or link.inertial.mass is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    T = np.asarray(link.inertial.origin if link.inertial.origin is not None else np.eye(4), float)
    inertia = np.asarray(link.inertial.inertia if link.inertial.inertia is not None else np.zeros((3, 3)), float)
    return float(link.inertial.mass), T[:3, 3].copy(), T[:3, :3] @ inertia @ T[:3, :3].T


def _check_inertials(links: dict) -> None:
    """The physical-consistency rule (spatial.consistent_inertia) on every moving link's own inertial,
    before any is lumped into another (a negative mass would hide in its parent's sum): mass >= 0
    (0: no body, and then no inertia), the inertia a real body's."""
    names = list(links)
    raw = [links[n].inertial for n in names]
    mass = np.array([float(i.mass) if i is not None and i.mass is not None else 0.0 for i in raw])
    inertia = np.array([np.asarray(i.inertia, float) if i is not None and i.inertia is not None else np.zeros((3, 3))
                        for i in raw]).reshape(-1, 3, 3)
    show = lambda I: (f"ixx={I[0, 0]:g} iyy={I[1, 1]:g} izz={I[2, 2]:g} ixy={I[0, 1]:g} ixz={I[0, 2]:g} iyz={I[1, 2]:g}"
                      f" (principal moments {', '.join(f'{v:.4g}' for v in np.linalg.eigvalsh(I))})")
    finite = np.isfinite(mass) & np.all(np.isfinite(inertia), axis=(1, 2))
    for k in np.flatnonzero(~finite)[:1]:
        raise InputError(f"link {names[k]!r} has a non-finite inertial (mass {float(mass[k])!r}): must be finite")
    for k in np.flatnonzero(mass < 0)[:1]:
        raise InputError(f"link {names[k]!r} has mass {float(mass[k])!r} kg: must be >= 0 kg (0: a link with no body)")
    for k in np.flatnonzero((mass == 0) & np.any(inertia != 0, axis=(1, 2)))[:1]:
        raise InputError(f"link {names[k]!r} has mass 0 but inertia {show(inertia[k])} kg m²: a massless link has no "
                         "rotational inertia (give it its mass, or zero inertia)")
    for k in np.flatnonzero(~consistent_inertia(inertia))[:1]:
        raise InputError(f"link {names[k]!r} has inertia {show(inertia[k])} kg m², which no body has: it must be "
                         f"{CONSISTENCY}")


def _tree(robot) -> tuple[dict, dict, dict, str]:
    """(links by name, the joint whose child each link is, each link's child joints, the root), the
    URDF checked first to be a tree: every joint between known links, every link the child of one
    joint at most, no cycle, one root."""
    links = {}
    for link in robot.links:
        if link.name in links:
            raise InputError(f"link {link.name!r} is defined twice in URDF {robot.name!r}: link names must be unique")
        links[link.name] = link
    by_child, children, joint_names = {}, {}, set()
    for j in robot.joints:
        if j.name in joint_names:
            raise InputError(f"joint {j.name!r} is defined twice in URDF {robot.name!r}: joint names must be unique")
        joint_names.add(j.name)
        for role, name in (("parent", j.parent), ("child", j.child)):
            if name not in links:
                raise InputError(f"joint {j.name!r} names {role} link {name!r}, which URDF {robot.name!r} does not define")
        if j.child in by_child:
            raise InputError(f"link {j.child!r} is the child of two joints, {by_child[j.child].name!r} and {j.name!r}: "
                             "a URDF is a tree (each link has one parent)")
        by_child[j.child] = j
        children.setdefault(j.parent, []).append(j)
    roots = [name for name in links if name not in by_child]
    reached = set(roots)
    stack = list(roots)
    while stack:  # everything below the roots; a link not reached is on a cycle or below one
        for j in children.get(stack.pop(), []):
            reached.add(j.child)
            stack.append(j.child)
    if len(reached) < len(links):
        link = next(name for name in links if name not in reached)
        seen = []
        while link not in seen:  # up the parents to the cycle
            seen.append(link)
            link = by_child[link].parent
        cycle = seen[seen.index(link):]
        raise InputError(f"URDF {robot.name!r} has a cycle: link {link!r} is its own ancestor (through "
                         f"joints {' -> '.join(repr(by_child[n].name) for n in cycle)}); a URDF is a tree")
    if len(roots) != 1:
        shown = ", ".join(roots[:5]) + (f", ... ({len(roots) - 5} more)" if len(roots) > 5 else "")
        raise InputError(f"URDF {robot.name!r} has {len(roots)} root links ({shown}): a fixed-base arm has one")
    return links, by_child, children, roots[0]


def _moving(path: list, children: dict, on_path: set) -> list:
    """The links whose bodies the arm's dynamics carries: the path's links from the first moving
    joint on, and everything hanging from them off the path. Links fixed to the base (the root and
    what hangs from it before the first joint, a mobile robot's other limbs) never move: their
    inertials are not the arm's and are not checked."""
    first = next((k for k, j in enumerate(path) if j.type in MOVABLE), len(path))
    stack = [j.child for j in path[first:]]
    found = []
    while stack:
        name = stack.pop()
        found.append(name)
        stack.extend(j.child for j in children.get(name, []) if j.child not in on_path)
    return found


def _lump(a, b):
    """Two bodies' (mass, com, inertia about the com), in one frame, as one."""
    (m1, c1, I1), (m2, c2, I2) = a, b
    m = m1 + m2
    if m == 0.0:
        return 0.0, np.zeros(3), I1 + I2
    c = (m1 * c1 + m2 * c2) / m
    shift = lambda mass, d: mass * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, I1 + shift(m1, c1 - c) + I2 + shift(m2, c2 - c)


def _moved(body, T):
    """A body (mass, com, inertia) given in a frame placed at T (4×4) in another frame, in that one."""
    m, c, I = body
    return m, T[:3, :3] @ c + T[:3, 3], T[:3, :3] @ I @ T[:3, :3].T


def _subtree_bodies(links: dict, children: dict, on_path: set, origin) -> dict:
    """{path link: (mass, com, inertia about the com)} of the link and everything hanging from it
    off the path, in its frame (off-path joints locked at zero): each body placed in the path
    link's frame, then summed at once (no recursion: a chain of 10⁵ links may hang off the path)."""
    tops, owner, frames, own = list(on_path), [], [], []
    for k, top in enumerate(tops):
        stack = [(top, np.eye(4))]
        while stack:
            name, T = stack.pop()
            owner.append(k)
            frames.append(T)
            own.append(_inertial(links[name]))
            stack.extend((j.child, T @ origin(j)) for j in children.get(name, []) if j.child not in on_path)
    owner, T = np.asarray(owner), np.asarray(frames)
    m = np.array([b[0] for b in own])
    R = T[:, :3, :3]
    c = np.einsum("nij,nj->ni", R, np.array([b[1] for b in own])) + T[:, :3, 3]
    I = np.einsum("nij,njk,nlk->nil", R, np.array([b[2] for b in own]), R)
    sum_by = lambda x: np.stack([np.bincount(owner, weights=col, minlength=len(tops))
                                 for col in x.reshape(len(x), -1).T], axis=-1).reshape(len(tops), *x.shape[1:])
    mass = sum_by(m[:, None])[:, 0]
    com = sum_by(m[:, None] * c) / np.where(mass > 0, mass, 1.0)[:, None]  # a massless subtree: 0
    d = c - com[owner]
    I = I + m[:, None, None] * (np.einsum("ni,ni->n", d, d)[:, None, None] * np.eye(3) - d[:, :, None] * d[:, None, :])
    return dict(zip(tops, zip(map(float, mass), com, sum_by(I))))


def load(source, end_link: str | None = None, tool=None, armature=None, gravity=(0.0, 0.0, -9.81),
         slip_speed: float = 1e-2, tool_length: float = 0.0, tip_radius: float = 0.0,
         stribeck_speed: float = 0.1) -> SpatialArm:
    """A SpatialArm from a URDF file path or an XML string.

    Arguments:
        end_link: the link the chain ends at (the flange); required where the tree branches.
        tool: a 4×4 transform of the tool frame in the end link's frame (default: identity); the
            tool point, where the arm touches surfaces, is its origin.
        armature: (n,) rotor inertia per joint [kg m²], or one value for all (default 0).
        tool_length, tip_radius: a probe [m] along the tool frame's z axis and its spherical tip.
        slip_speed, stribeck_speed: the joint friction's velocity scales [rad/s] (SpatialArm); the
            Stribeck excess itself starts at 0 (URDF has no place for it).
    """
    robot = _load(source)
    links, by_child, children, root = _tree(robot)
    if end_link is None:
        leaves = [name for name in links if name not in children]
        if len(leaves) != 1:
            shown = ", ".join(sorted(leaves)[:10]) + (", ..." if len(leaves) > 10 else "")
            raise InputError(f"URDF {robot.name!r} branches (its leaves are {shown}): name the "
                             "end link of the arm (end_link=...)")
        end_link = leaves[0]
    if end_link not in links:
        shown = ", ".join(list(links)[:20]) + (", ..." if len(links) > 20 else "")
        raise InputError(f"end_link={end_link!r} is not a link of URDF {robot.name!r}; links: {shown}")
    path = []
    link = end_link
    while link != root:  # ends: _tree refused cycles
        path.append(by_child[link])
        link = by_child[link].parent
    path.reverse()
    on_path = {root, *(j.child for j in path)}
    for j in path:
        if j.type not in (*MOVABLE, "fixed"):
            raise InputError(f"joint {j.name!r} is of type {j.type!r}: a fixed-base arm's joints are revolute, "
                             "continuous, prismatic or fixed (a floating or planar base is not supported)")
        if j.type in MOVABLE and j.mimic is not None:
            raise InputError(f"joint {j.name!r} mimics {j.mimic.joint!r}: mimic joints on the arm are not supported")

    _check_inertials({name: links[name] for name in _moving(path, children, on_path)})
    origin = lambda j: np.asarray(j.origin if j.origin is not None else np.eye(4), float)
    subtree_body = _subtree_bodies(links, children, on_path, origin).__getitem__

    # walk the path: fixed joints fold into the placement of the next movable joint (or the tool),
    # and their links' bodies into the body of the movable joint's link
    placement = np.eye(4)  # the current frame in the frame of the last movable joint's link (or the base)
    joints, bodies = [], []
    body_of_current = subtree_body(root)
    for j in path:
        T = origin(j)
        if j.type == "fixed":
            placement = placement @ T
            child = subtree_body(j.child)
            body_of_current = _lump(body_of_current, _moved(child, placement))
            continue
        if joints:
            bodies.append(body_of_current)
        joints.append((j, placement @ T))
        placement = np.eye(4)
        body_of_current = subtree_body(j.child)
    bodies.append(body_of_current)
    if not joints:
        raise InputError(f"URDF {robot.name!r} has no revolute, continuous or prismatic joint between {root!r} and {end_link!r}")
    flange = placement  # the end link in the last movable joint's link frame
    tool = flange @ _transform(tool)

    arm_armature = _armature(armature, [j.name for j, _ in joints])
    for (j, _), (m, _, _inertia), a in zip(joints, bodies, arm_armature):
        if m == 0.0 and a == 0.0:  # then I = 0 too (_check_inertials: no inertia without mass)
            raise InputError(f"link {j.child!r}, moved by joint {j.name!r}, has no inertial and carries nothing: "
                             "its joint would have no inertia; give it an <inertial> (or an armature > 0)")
    limit = lambda j, key, default: float(getattr(j.limit, key)) if j.limit is not None and getattr(j.limit, key) is not None else default
    dynamic = lambda j, key: float(getattr(j.dynamics, key) or 0.0) if j.dynamics is not None else 0.0
    def axis(j):  # URDF's default axis is x
        a = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), float)
        return a / np.linalg.norm(a)
    f = lambda x: jnp.asarray(np.asarray(x, float))
    return SpatialArm(
        placement_rotation=f([T[:3, :3] for _, T in joints]), placement_translation=f([T[:3, 3] for _, T in joints]),
        axis=f([axis(j) for j, _ in joints]),
        mass=f([b[0] for b in bodies]), com=f([b[1] for b in bodies]), inertia=f([b[2] for b in bodies]),
        armature=f(arm_armature), damping=f([dynamic(j, "damping") for j, _ in joints]),
        friction=f([dynamic(j, "friction") for j, _ in joints]), slip_speed=f(slip_speed),
        stribeck=f(np.zeros(len(joints))), stribeck_speed=f(stribeck_speed),
        tool_rotation=f(tool[:3, :3]), tool_translation=f(tool[:3, 3]), tool_length=f(tool_length),
        tip_radius=f(tip_radius), payload_mass=f(0.0), payload_com=f(np.zeros(3)),
        base_rotation=f(np.eye(3)), base_translation=f(np.zeros(3)), gravity=f(gravity),
        lower=f([limit(j, "lower", -np.inf) if j.type != "continuous" else -np.inf for j, _ in joints]),
        upper=f([limit(j, "upper", np.inf) if j.type != "continuous" else np.inf for j, _ in joints]),
        velocity_limit=f([limit(j, "velocity", np.inf) for j, _ in joints]),
        effort_limit=f([limit(j, "effort", np.inf) for j, _ in joints]),
        prismatic=tuple(j.type == "prismatic" for j, _ in joints), names=tuple(j.name for j, _ in joints),
        links=tuple(j.child for j, _ in joints), name=robot.name)


def _transform(tool) -> np.ndarray:
    """The tool mount (default: identity), checked to be a 4×4 rigid transform."""
    if tool is None:
        return np.eye(4)
    try:
        T = np.asarray(tool, float)
    except (TypeError, ValueError):
        raise InputError(f"tool={tool!r} is invalid: must be a 4×4 homogeneous transform (numbers)") from None
    if T.shape != (4, 4):
        raise InputError(f"tool has shape {T.shape}: must be a 4×4 homogeneous transform of the tool frame in the end link's frame")
    R = T[:3, :3]
    if (not np.all(np.isfinite(T)) or not np.allclose(T[3], (0.0, 0.0, 0.0, 1.0))
            or not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0):
        raise InputError(f"tool={T.tolist()!r} is invalid: must be a homogeneous transform (a rotation, "
                         "RᵀR = 1 and det R = 1, and the last row 0 0 0 1)")
    return T


def _armature(armature, joints: list) -> np.ndarray:
    """(n,) armature per joint from one value or n, each finite and >= 0 [kg m² or kg]."""
    n = len(joints)
    if armature is None:
        return np.zeros(n)
    try:
        a = np.asarray(armature, float)
    except (TypeError, ValueError):
        raise InputError(f"armature={armature!r} is invalid: must be a number or {n} numbers (one per joint)") from None
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise InputError(f"armature has {a.size} values (shape {a.shape}): the arm has {n} joints "
                         f"({', '.join(joints)}); give one value or {n}")
    if not np.all(np.isfinite(a) & (a >= 0)):
        raise InputError(f"armature={a.tolist()!r} is invalid: each must be finite and >= 0 kg m² (kg for a prismatic joint)")
    return a.copy()


def robot_description(relative: str) -> Path:
    """A file of the example-robot-data package (e.g. "panda_description/urdf/panda.urdf"), which
    ships robots with identified inertias; an InputError says how to install it where it is missing."""
    from importlib.metadata import PackageNotFoundError, distribution
    try:
        dist = distribution("example-robot-data")
    except PackageNotFoundError:
        raise InputError("the robot descriptions come from the package example-robot-data: "
                         "pip install 'diffforce[robots]'") from None
    path = Path(dist.locate_file(f"cmeel.prefix/share/example-robot-data/robots/{relative}"))
    if not path.is_file():
        raise InputError(f"example-robot-data has no {relative!r}")
    return path
