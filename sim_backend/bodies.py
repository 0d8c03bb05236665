"""Procedural bodies shared by the scenes: boxes (blocks, corner blocks, drawer objects)
and cylinders (drawer objects)."""

from __future__ import annotations

import pybullet as pb

FRICTION = 0.8


def spawn_box(
    client: int,
    half_extents: tuple[float, float, float],
    xyz: tuple[float, float, float],
    yaw_rad: float,
    rgba: tuple[float, ...],
    mass_kg: float,
    spinning_friction: float = 0.001,
) -> int:
    """A box whose centre is at `xyz`, turned by `yaw_rad` about z."""
    shape = {"halfExtents": half_extents}
    return _spawn(client, pb.GEOM_BOX, shape, shape, xyz, yaw_rad, rgba, mass_kg, spinning_friction)


def spawn_cylinder(
    client: int,
    radius_m: float,
    height_m: float,
    xyz: tuple[float, float, float],
    yaw_rad: float,
    rgba: tuple[float, ...],
    mass_kg: float,
    spinning_friction: float = 0.0,
) -> int:
    """An upright cylinder whose centre is at `xyz`."""
    collision = {"radius": radius_m, "height": height_m}
    visual = {"radius": radius_m, "length": height_m}  # pybullet names the height twice
    return _spawn(
        client, pb.GEOM_CYLINDER, collision, visual, xyz, yaw_rad, rgba, mass_kg, spinning_friction
    )


def _spawn(client, geom, collision, visual, xyz, yaw_rad, rgba, mass_kg, spinning_friction) -> int:
    shape = pb.createCollisionShape(geom, **collision, physicsClientId=client)
    look = pb.createVisualShape(geom, **visual, rgbaColor=rgba, physicsClientId=client)
    body = pb.createMultiBody(
        mass_kg,
        shape,
        look,
        xyz,
        pb.getQuaternionFromEuler((0, 0, yaw_rad)),
        physicsClientId=client,
    )
    pb.changeDynamics(
        body,
        -1,
        lateralFriction=FRICTION,
        spinningFriction=spinning_friction,
        physicsClientId=client,
    )
    return body
