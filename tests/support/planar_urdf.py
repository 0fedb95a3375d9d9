"""The seed's two planar arms written as URDF, and a planar stiffness scenario moved onto such an
arm, for tests that hold the spatial code to the planar one."""
import jax.numpy as jnp

import diffforce as df
from diffforce.control import operational as op
from diffforce.control.signals import signal
from diffforce.physics import solids, spatial


def planar_urdf(kind: str, m1=1.0, m2=1.0, a1=1.0, a2=1.0) -> str:
    """The seed's Cartesian arm (joint 2, along y, carries both masses; joint 1 moves m1 along x:
    the chain is y then x) or the revolute two-link arm (point masses at the link ends), as URDF."""
    def link(name, mass, at=(0.0, 0.0, 0.0)):
        return (f'<link name="{name}"><inertial><origin xyz="{at[0]} {at[1]} {at[2]}"/><mass value="{mass}"/>'
                '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>')
    if kind == "cartesian":
        body = (link("base", 0.0) + link("slide_y", m2) + link("slide_x", m1)
                + '<joint name="q2" type="prismatic"><parent link="base"/><child link="slide_y"/><axis xyz="0 1 0"/></joint>'
                + '<joint name="q1" type="prismatic"><parent link="slide_y"/><child link="slide_x"/><axis xyz="1 0 0"/></joint>')
    else:
        body = (link("base", 0.0) + link("link1", m1, (a1, 0, 0)) + link("link2", m2, (a2, 0, 0)) + '<link name="tip"/>'
                + '<joint name="q1" type="continuous"><parent link="base"/><child link="link1"/><axis xyz="0 0 1"/></joint>'
                + f'<joint name="q2" type="continuous"><parent link="link1"/><child link="link2"/><origin xyz="{a1} 0 0"/>'
                '<axis xyz="0 0 1"/></joint>'
                + f'<joint name="tip" type="fixed"><parent link="link2"/><child link="tip"/><origin xyz="{a2} 0 0"/></joint>')
    return f'<robot name="{kind}">{body}</robot>'


def as_spatial(planar: df.Scenario, arm: spatial.SpatialArm, order: list) -> df.Scenario:
    """The planar stiffness scenario on a spatial arm: Table 9.2.1 in 6-D with the plane as a
    half-space (n = -e_u, offset -u_e), the task frame (tangent, z, n) and the same gains."""
    order = jnp.asarray(order)
    c, s = (float(v) for v in planar.plant.surface.tangent)
    n = jnp.array([-s, c, 0.0])
    surface = solids.HalfSpace(n, -planar.plant.surface.offset)
    frame = jnp.stack([jnp.array([c, s, 0.0]), jnp.array([0.0, 0.0, 1.0]), n])
    g = planar.gains
    gains = op.SpatialStiffnessGains(jnp.full(3, g.kp), jnp.full(3, g.kv), jnp.asarray(0.0), jnp.asarray(0.0))
    ref = op.SpatialReference(planar.reference.position, signal(0.0), signal(0.0), planar.reference.force, jnp.zeros(3), frame,
                              jnp.eye(3), planar.q0[order])
    plant = df.Plant(arm, surface, planar.plant.contact)
    return planar.replace(plant=plant, model=df.Model(*plant), gains=gains, reference=ref, q0=planar.q0[order],
                          dq0=planar.dq0[order])
