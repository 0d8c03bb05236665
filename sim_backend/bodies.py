"""Procedural bodies shared by the scenes: boxes (blocks, corner blocks, drawer objects)."""

from __future__ import annotations

import pybullet as pb

BOX_FRICTION = 0.8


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
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half_extents, physicsClientId=client)
    visual = pb.createVisualShape(
        pb.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba, physicsClientId=client
    )
    body = pb.createMultiBody(
        mass_kg,
        shape,
        visual,
        xyz,
        pb.getQuaternionFromEuler((0, 0, yaw_rad)),
        physicsClientId=client,
    )
    pb.changeDynamics(
        body,
        -1,
        lateralFriction=BOX_FRICTION,
        spinningFriction=spinning_friction,
        physicsClientId=client,
    )
    return body
