"""Spatial arms from URDF (docs/spec.md §12): a fixed-base serial chain from its root link to an end link.

Parsing is yourdfpy's (a maintained URDF reader with no mesh loading needed: it reads links, joints,
inertials, limits, dynamics and mimics into plain objects in a few milliseconds); this module turns
the chain into a `SpatialArm`:

- the revolute, continuous and prismatic joints on the path from the root to `end_link` become the
  arm's joints; fixed joints on it fold into the next joint's placement or into the tool;
- every link hanging from a path link by fixed joints, or off the path altogether (a gripper's
  fingers: their joints are locked at zero, as a closed gripper), adds its mass and inertia to the
  path link it hangs from;
- inertials (mass, centre of mass, inertia tensor with its origin's rpy), joint axes and origins,
  position, velocity and effort limits and `<dynamics>` damping and friction are read as given;
  the URDF has no rotor inertia, so `armature` is a parameter (0 unless given).

Unsupported content is an InputError naming it: a floating or planar joint on the path, a mimic
joint on the path, a second root, a link moved by a joint but carrying no mass at all.
"""
import io
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from diffforce.errors import InputError
from diffforce.physics.spatial import SpatialArm

MOVABLE = ("revolute", "continuous", "prismatic")


def _load(source):
    import yourdfpy
    text = str(source)
    try:
        if text.lstrip().startswith("<"):
            return yourdfpy.URDF.load(io.StringIO(text), load_meshes=False, build_scene_graph=False,
                                      load_collision_meshes=False)
        path = Path(source)
        if not path.is_file():
            raise InputError(f"URDF file {text!r} does not exist")
        return yourdfpy.URDF.load(str(path), load_meshes=False, build_scene_graph=False, load_collision_meshes=False)
    except InputError:
        raise
    except Exception as err:  # yourdfpy and lxml raise many types for malformed files
        raise InputError(f"cannot read the URDF {text[:80]!r}: {type(err).__name__}: {err}") from None


def _inertial(link) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, centre of mass, inertia about it in the link's axes) of a link; zeros if it has none."""
    if link.inertial is None or link.inertial.mass is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    T = np.asarray(link.inertial.origin if link.inertial.origin is not None else np.eye(4), float)
    inertia = np.asarray(link.inertial.inertia if link.inertial.inertia is not None else np.zeros((3, 3)), float)
    return float(link.inertial.mass), T[:3, 3].copy(), T[:3, :3] @ inertia @ T[:3, :3].T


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


def load(source, end_link: str | None = None, tool=None, armature=None, gravity=(0.0, 0.0, -9.81),
         slip_speed: float = 1e-2, tool_length: float = 0.0, tip_radius: float = 0.0) -> SpatialArm:
    """A SpatialArm from a URDF file path or an XML string.

    Arguments:
        end_link: the link the chain ends at (the flange); required where the tree branches.
        tool: a 4×4 transform of the tool frame in the end link's frame (default: identity); the
            tool point, where the arm touches surfaces, is its origin.
        armature: (n,) rotor inertia per joint [kg m²], or one value for all (default 0).
        tool_length, tip_radius: a probe [m] along the tool frame's z axis and its spherical tip.
    """
    urdf = _load(source)
    robot = urdf.robot
    links = {link.name: link for link in robot.links}
    by_child = {j.child: j for j in robot.joints}
    children = {}
    for j in robot.joints:
        children.setdefault(j.parent, []).append(j)
    roots = [name for name in links if name not in by_child]
    if len(roots) != 1:
        raise InputError(f"URDF {robot.name!r} has {len(roots)} root links ({', '.join(roots)}): a fixed-base arm has one")
    root = roots[0]
    if end_link is None:
        leaves = [name for name in links if name not in children]
        if len(leaves) != 1:
            raise InputError(f"URDF {robot.name!r} branches (its leaves are {', '.join(sorted(leaves))}): name the "
                             "end link of the arm (end_link=...)")
        end_link = leaves[0]
    if end_link not in links:
        raise InputError(f"end_link={end_link!r} is not a link of URDF {robot.name!r}; links: {', '.join(links)}")
    path = []
    link = end_link
    while link != root:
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

    def subtree_body(name):
        """Mass, com and inertia of link `name` and of everything hanging from it off the path,
        in its frame (off-path joints locked at zero)."""
        body = _inertial(links[name])
        for j in children.get(name, []):
            if j.child in on_path:
                continue
            body = _lump(body, _moved(subtree_body(j.child), np.asarray(j.origin if j.origin is not None else np.eye(4), float)))
        return body

    # walk the path: fixed joints fold into the placement of the next movable joint (or the tool),
    # and their links' bodies into the body of the movable joint's link
    placement = np.eye(4)  # the current frame in the frame of the last movable joint's link (or the base)
    joints, bodies, base = [], [], None
    body_of_current = subtree_body(root)
    for j in path:
        T = np.asarray(j.origin if j.origin is not None else np.eye(4), float)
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
    tool = flange @ (np.eye(4) if tool is None else np.asarray(tool, float))

    n = len(joints)
    for (j, _), (m, _, I) in zip(joints, bodies):
        if m == 0.0 and not np.any(I):
            raise InputError(f"link {j.child!r}, moved by joint {j.name!r}, has no inertial and carries nothing: "
                             "its joint would have no inertia; give it an <inertial> (or an armature)")
    arm_armature = np.zeros(n) if armature is None else np.broadcast_to(np.asarray(armature, float), (n,)).copy()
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
        tool_rotation=f(tool[:3, :3]), tool_translation=f(tool[:3, 3]), tool_length=f(tool_length),
        tip_radius=f(tip_radius), payload_mass=f(0.0), payload_com=f(np.zeros(3)),
        base_rotation=f(np.eye(3)), base_translation=f(np.zeros(3)), gravity=f(gravity),
        lower=f([limit(j, "lower", -np.inf) if j.type != "continuous" else -np.inf for j, _ in joints]),
        upper=f([limit(j, "upper", np.inf) if j.type != "continuous" else np.inf for j, _ in joints]),
        velocity_limit=f([limit(j, "velocity", np.inf) for j, _ in joints]),
        effort_limit=f([limit(j, "effort", np.inf) for j, _ in joints]),
        prismatic=tuple(j.type == "prismatic" for j, _ in joints), names=tuple(j.name for j, _ in joints),
        links=tuple(j.child for j, _ in joints), name=robot.name)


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
