"""The identified robot as URDF: the input file with the identified links' <inertial> and the arm's
joints' <dynamics> replaced, everything else kept (written with xml.etree.ElementTree).

urdf.load lumps into each moving link every link fixed to it and every link hanging off the arm's
path below it (a gripper's fingers, at zero), so what is identified is that lumped body in the moving
link's frame. It is written as the moving link's inertial, and the inertials of the links lumped
into it are removed (their mass is in it now). Offsets, armature and a payload have no URDF
element: they are in the parameter file.
"""
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from diffforce import _io
from diffforce.physics.urdf import MOVABLE


def _number(x) -> str:
    return repr(float(x))


def write(source, path, arm, identified_links, end_link: str | None = None) -> None:
    """Write `source` (the URDF file the prior came from) with `arm`'s bodies for the links at
    indices `identified_links` and its damping and friction on every joint of the arm."""
    tree = ET.parse(source)
    root = tree.getroot()
    links = {link.get("name"): link for link in root.findall("link")}
    joints = {joint.get("name"): joint for joint in root.findall("joint")}
    children = {}
    for j in joints.values():
        children.setdefault(j.find("parent").get("link"), []).append(j)
    path_joints = set(arm.names)
    mass, com, inertia = (np.asarray(x, float) for x in (arm.mass, arm.com, arm.inertia))
    for k in identified_links:
        top = arm.links[k]
        # the links lumped into this one: down the tree until the arm's next moving joint
        stack = [j.find("child").get("link") for j in children.get(top, [])
                 if not (j.get("name") in path_joints and j.get("type") in MOVABLE)]
        while stack:
            name = stack.pop()
            old = links[name].find("inertial")
            if old is not None:
                links[name].remove(old)
            stack += [j.find("child").get("link") for j in children.get(name, [])
                      if not (j.get("name") in path_joints and j.get("type") in MOVABLE)]
        link = links[top]
        old = link.find("inertial")
        if old is not None:
            link.remove(old)
        new = ET.Element("inertial")
        ET.SubElement(new, "origin", xyz=" ".join(map(_number, com[k])), rpy="0 0 0")
        ET.SubElement(new, "mass", value=_number(mass[k]))
        I = inertia[k]
        ET.SubElement(new, "inertia", ixx=_number(I[0, 0]), ixy=_number(I[0, 1]), ixz=_number(I[0, 2]),
                      iyy=_number(I[1, 1]), iyz=_number(I[1, 2]), izz=_number(I[2, 2]))
        link.insert(0, new)
    for j, name in enumerate(arm.names):
        joint = joints[name]
        dynamics = joint.find("dynamics")
        if dynamics is None:
            dynamics = ET.SubElement(joint, "dynamics")
        dynamics.set("damping", _number(arm.damping[j]))
        dynamics.set("friction", _number(arm.friction[j]))
    ET.indent(tree)
    _io.atomic_write_bytes(Path(path), ET.tostring(root, encoding="utf-8", xml_declaration=True))
