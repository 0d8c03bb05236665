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
from sim_backend.bodies import spawn_box
from sim_backend.corner_bin import drag_bin
from sim_backend.drawer import drawer_scene
from sim_backend.object_sets import MeshObject, object_sets, spawn_mesh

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
    table = pb.createCollisionShape(
        pb.GEOM_BOX, halfExtents=(0.6, 0.6, 0.01), physicsClientId=client
    )
    table_vis = pb.createVisualShape(
        pb.GEOM_BOX,
        halfExtents=(0.6, 0.6, 0.01),
        rgbaColor=(0.75, 0.75, 0.72, 1),
        physicsClientId=client,
    )
    body = pb.createMultiBody(
        0,
        table,
        table_vis,
        (ws.center_x_m, ws.center_y_m, ws.table_z_m - 0.01),
        physicsClientId=client,
    )
    pb.changeDynamics(body, -1, lateralFriction=0.6, physicsClientId=client)
    half, t = ws.size_m / 2, 0.01
    for sx, sy, hx, hy in (
        (1, 0, t, half + 2 * t),
        (-1, 0, t, half + 2 * t),
        (0, 1, half, t),
        (0, -1, half, t),
    ):
        he = (hx, hy, WALL_HEIGHT_M / 2)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=he, physicsClientId=client)
        vis = pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=he, rgbaColor=(0.4, 0.45, 0.5, 1), physicsClientId=client
        )
        pos = (
            ws.center_x_m + sx * (half + t),
            ws.center_y_m + sy * (half + t),
            ws.table_z_m + WALL_HEIGHT_M / 2,
        )
        pb.createMultiBody(0, shape, vis, pos, physicsClientId=client)


def spawn_block(
    client: int,
    workspace: Workspace,
    pose: PlanarPose,
    rgba: tuple[float, float, float, float] = (0.9, 0.65, 0.2, 1.0),
) -> int:
    he = tuple(s / 2 for s in BLOCK_SIZE_M)
    xyz = (pose.x_m, pose.y_m, workspace.table_z_m + he[2] + 1e-4)
    return spawn_box(client, he, xyz, pose.yaw_rad, rgba, BLOCK_MASS_KG)


def single_block(
    client: int,
    workspace: Workspace,
    rng: np.random.Generator,
    region: PlacementRegion,
    placement: Placement,
) -> list[int]:
    return [spawn_block(client, workspace, PlanarPose(*region.sample(rng, workspace, placement)))]


SCENES = {"single-block": single_block}


# -- Targeted-Pick: a red target block among distractors ------------------------------------
TARGET_RGBA = (0.85, 0.08, 0.06, 1.0)
# Distractor colours: none of them red, so the side camera's colour filter can only be
# fooled by the target (the paper's real set has one green target among other colours).
DISTRACTOR_RGBA = (
    (0.15, 0.35, 0.85, 1),
    (0.2, 0.65, 0.3, 1),
    (0.85, 0.75, 0.2, 1),
    (0.55, 0.55, 0.6, 1),
    (0.45, 0.3, 0.7, 1),
    (0.2, 0.7, 0.75, 1),
)
N_DISTRACTORS = 7


def target_clutter(
    client: int,
    workspace: Workspace,
    rng: np.random.Generator,
    region: PlacementRegion,
    placement: Placement,
    objects: tuple[MeshObject, ...] | None = None,
) -> list[int]:
    """The target first (index 0), then distractors: around and on it half of the time
    ("buried"; placement 'unreachable' forces it, 'reachable' forbids it), else apart."""
    objects = objects or object_sets(None)["train"]
    buried = rng.random() < 0.5 if placement == "any" else placement == "unreachable"
    cx, cy = workspace.center_x_m, workspace.center_y_m
    tx, ty = (float(v) for v in rng.uniform(-0.08, 0.08, size=2) + (cx, cy))
    target = spawn_block(
        client, workspace, PlanarPose(tx, ty, float(rng.uniform(0, np.pi))), TARGET_RGBA
    )
    bodies = [target]
    for i in range(N_DISTRACTORS):
        mesh = objects[int(rng.integers(len(objects)))]
        if buried:  # a ring around the target, the later ones dropped onto it
            angle = 2 * np.pi * i / N_DISTRACTORS + rng.uniform(-0.3, 0.3)
            r = rng.uniform(0.035, 0.06) if i < N_DISTRACTORS - 2 else rng.uniform(0.0, 0.02)
            xy = (tx + r * np.cos(angle), ty + r * np.sin(angle))
            z = 0.04 if i >= N_DISTRACTORS - 2 else 0.002
        else:  # apart: at least 11 cm from the target
            while True:
                xy = tuple(rng.uniform(-0.16, 0.16, size=2) + (cx, cy))
                if np.hypot(xy[0] - tx, xy[1] - ty) > 0.11:
                    break
            z = 0.002 + 0.05 * (i % 2)
        rgba = DISTRACTOR_RGBA[int(rng.integers(len(DISTRACTOR_RGBA)))]
        bodies.append(spawn_mesh(client, mesh, xy, float(rng.uniform(0, np.pi)), rgba, z))
    return bodies


def target_clutter_test(client, workspace, rng, region, placement, objects=None) -> list[int]:
    return target_clutter(
        client, workspace, rng, region, placement, objects or object_sets(None)["test"]
    )


SCENES["target-clutter"] = target_clutter
SCENES["target-clutter-test"] = target_clutter_test
SCENES["drawer"] = drawer_scene
SCENES["drag-bin"] = drag_bin
MESH_SCENES = ("target-clutter", "target-clutter-test", "drag-bin")  # they take `objects=`
# Fewer solver iterations where they do not change outcomes: clutter settling dominates.
SOLVER_ITERATIONS = {"target-clutter": 20, "target-clutter-test": 20}
