"""Task scenes of the mock cell, rebuilt from a seeded generator (same seed, same scene).

The single-block tasks (Block-Pick, Block-Push) draw the block from the task's
`robot.placement.PlacementRegion`; the mock's main arm reaches only its easy square.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as pb

from robot.placement import Placement, PlacementRegion
from robot.workspace import Workspace

BLOCK_SIZE_M = (0.10, 0.035, 0.035)  # long enough that a 90-degree-off grasp cannot close on it
BLOCK_MASS_KG = 0.08
WALL_HEIGHT_M = 0.06


@dataclass(frozen=True)
class PlanarPose:
    x_m: float
    y_m: float
    yaw_rad: float


def build_static(client: int, workspace: Workspace) -> None:
    """Table and bin walls (the walls stand just outside the heightmap box)."""
    ws = workspace
    table = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=(0.6, 0.6, 0.01),
                                    physicsClientId=client)
    table_vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=(0.6, 0.6, 0.01),
                                     rgbaColor=(0.75, 0.75, 0.72, 1), physicsClientId=client)
    body = pb.createMultiBody(0, table, table_vis,
                              (ws.center_x_m, ws.center_y_m, ws.table_z_m - 0.01),
                              physicsClientId=client)
    pb.changeDynamics(body, -1, lateralFriction=0.6, physicsClientId=client)
    half, t = ws.size_m / 2, 0.01
    for sx, sy, hx, hy in ((1, 0, t, half + 2 * t), (-1, 0, t, half + 2 * t),
                           (0, 1, half, t), (0, -1, half, t)):
        he = (hx, hy, WALL_HEIGHT_M / 2)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=he, physicsClientId=client)
        vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=he, rgbaColor=(0.4, 0.45, 0.5, 1),
                                   physicsClientId=client)
        pos = (ws.center_x_m + sx * (half + t), ws.center_y_m + sy * (half + t),
               ws.table_z_m + WALL_HEIGHT_M / 2)
        pb.createMultiBody(0, shape, vis, pos, physicsClientId=client)


def spawn_block(client: int, workspace: Workspace, pose: PlanarPose,
                rgba: tuple[float, float, float, float] = (0.9, 0.65, 0.2, 1.0)) -> int:
    he = tuple(s / 2 for s in BLOCK_SIZE_M)
    shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=he, physicsClientId=client)
    vis = pb.createVisualShape(pb.GEOM_BOX, halfExtents=he, rgbaColor=rgba,
                               physicsClientId=client)
    orn = pb.getQuaternionFromEuler((0, 0, pose.yaw_rad))
    body = pb.createMultiBody(BLOCK_MASS_KG, shape, vis,
                              (pose.x_m, pose.y_m, workspace.table_z_m + he[2] + 1e-4), orn,
                              physicsClientId=client)
    pb.changeDynamics(body, -1, lateralFriction=0.8, spinningFriction=0.001,
                      physicsClientId=client)
    return body


def single_block(client: int, workspace: Workspace, rng: np.random.Generator,
                 region: PlacementRegion, placement: Placement) -> list[int]:
    return [spawn_block(client, workspace, PlanarPose(*region.sample(rng, workspace, placement)))]


SCENES = {"single-block": single_block}
