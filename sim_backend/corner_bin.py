"""Drag-Pick's scene: a bin to clear, with four red blocks in its four corners, flush
against both walls, and free objects between them (pybullet_data's random_urdfs, or the
user's --object-dir, and procedural boxes).

A corner block cannot be picked by the jaws: one pad would have to pass between the block
and a wall. A suction cup on its top can drag it out. The layout turns with the bin under
90-degree turns (the corners map onto corners), as the C4 networks assume.
"""

from __future__ import annotations

import math

import numpy as np

from robot.placement import Placement, PlacementRegion
from robot.workspace import Workspace
from sim_backend.bodies import spawn_box
from sim_backend.object_sets import MeshObject, object_sets, spawn_mesh

CORNER_BLOCK_M = (0.045, 0.045, 0.04)  # under the 6 cm walls
CORNER_RGBA = (0.85, 0.08, 0.06, 1.0)
FREE_RGBA = ((0.15, 0.35, 0.85, 1), (0.2, 0.65, 0.3, 1), (0.85, 0.75, 0.2, 1), (0.45, 0.3, 0.7, 1))
N_MESHES, N_BOXES = 3, 2  # free objects: meshes and procedural boxes
FREE_HALF_M = 0.1  # free objects' centres within this of the bin's centre
FREE_SPACING_M = 0.065
OBJECT_MASS_KG = 0.08


def corner_blocks(client: int, workspace: Workspace) -> list[int]:
    half = tuple(s / 2 for s in CORNER_BLOCK_M)
    inset = workspace.size_m / 2 - half[0] - 0.0005  # the walls' faces stand at the box edge
    return [
        spawn_box(
            client,
            half,
            (
                workspace.center_x_m + sx * inset,
                workspace.center_y_m + sy * inset,
                workspace.table_z_m + half[2] + 1e-4,
            ),
            0.0,
            CORNER_RGBA,
            OBJECT_MASS_KG,
        )
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
    ]


def drag_bin(
    client: int,
    workspace: Workspace,
    rng: np.random.Generator,
    region: PlacementRegion,
    placement: Placement,
    objects: tuple[MeshObject, ...] | None = None,
) -> list[int]:
    """[four corner blocks, then the free objects]; placement "unreachable": the corner
    blocks alone (the scene that needs the supporting policy), "reachable": none of them."""
    meshes = objects or object_sets(None)["train"]
    bodies = [] if placement == "reachable" else corner_blocks(client, workspace)
    if placement == "unreachable":
        return bodies
    cx, cy = workspace.center_x_m, workspace.center_y_m
    spots: list[tuple[float, float]] = []
    while len(spots) < N_MESHES + N_BOXES:
        xy = tuple(float(v) for v in rng.uniform(-FREE_HALF_M, FREE_HALF_M, size=2))
        if all(math.dist(xy, s) >= FREE_SPACING_M for s in spots):
            spots.append(xy)
    for i, (dx, dy) in enumerate(spots):
        yaw, rgba = float(rng.uniform(0, math.pi)), FREE_RGBA[i % len(FREE_RGBA)]
        if i < N_MESHES:
            mesh = meshes[int(rng.integers(len(meshes)))]
            bodies.append(spawn_mesh(client, mesh, (cx + dx, cy + dy), yaw, rgba, 0.002))
        else:
            half = (float(rng.uniform(0.02, 0.03)), float(rng.uniform(0.014, 0.02)), 0.0175)
            xyz = (cx + dx, cy + dy, workspace.table_z_m + half[2] + 1e-4)
            bodies.append(spawn_box(client, half, xyz, yaw, rgba, OBJECT_MASS_KG))
    return bodies
