"""The mesh objects of the sim's scenes: pybullet_data's `random_urdfs` by default, or a
directory in GraspNet-1Billion's layout (`<id>/convex.obj`) that the user points
`--object-dir` at. GraspNet's meshes cannot be fetched here and their licence forbids
bundling them, so nothing of theirs ships with the package.

Scaling, one rule per source for every object: random_urdfs by the URDFs' own mesh scale
(0.015) times DISTRACTOR_SCALE (4.5-7.5 cm objects); GraspNet meshes are in metres and keep
their size, shrunk uniformly where their largest side exceeds MAX_EXTENT_M, so that every
object fits beside the 10 cm target in the 40 cm bin. Objects split into training and
held-out sets by their sorted ids: even positions train, odd ones test.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb

from robot.types import RobotError

DISTRACTOR_SCALE = 0.5  # ~4.5-7.5 cm: bin-sized next to the 10 cm target
URDF_MESH_SCALE = 0.015  # random_urdfs' own <mesh scale>
MAX_EXTENT_M = 0.08
HULL_VERTICES = 32  # simplified convex hulls: clutter settling is the simulator's cost
# Fixed object sets from pybullet_data/random_urdfs, as the paper's Fig. 9 splits its own.
TRAIN_OBJECTS = (0, 3, 4, 8, 9, 12, 14, 16, 21, 23, 24, 29)
TEST_OBJECTS = (1, 5, 7, 10, 13, 15, 17, 18, 19, 20, 26, 28)


@dataclass(frozen=True)
class MeshObject:
    name: str
    obj_path: str  # a Wavefront .obj: its vertices make the collision hull, it is the visual
    scale: float  # applied to the mesh's coordinates (metres after scaling)


class ObjectSetError(RobotError):
    """A --object-dir that holds no usable meshes."""


def read_vertices(obj_path: str) -> np.ndarray:
    """The (N, 3) vertices of a .obj file ("v x y z" lines)."""
    try:
        with open(obj_path) as f:
            rows = [line.split()[1:4] for line in f if line.startswith("v ")]
        vertices = np.array(rows, dtype=np.float64)
    except (OSError, ValueError) as exc:
        raise ObjectSetError(f"cannot read the mesh {obj_path}: {exc}") from None
    if vertices.ndim != 2 or len(vertices) < 4 or not np.isfinite(vertices).all():
        raise ObjectSetError(f"{obj_path} holds no mesh: fewer than 4 finite vertices")
    return vertices


def random_urdf_objects(indices: tuple[int, ...]) -> tuple[MeshObject, ...]:
    import pybullet_data

    root = os.path.join(pybullet_data.getDataPath(), "random_urdfs")
    return tuple(
        MeshObject(
            f"random_urdfs/{i:03d}",
            os.path.join(root, f"{i:03d}", f"{i:03d}.obj"),
            URDF_MESH_SCALE * DISTRACTOR_SCALE,
        )
        for i in indices
    )


def graspnet_objects(directory: str | Path) -> dict[str, tuple[MeshObject, ...]]:
    """{"train": ..., "test": ...} from `<directory>/<id>/convex.obj`."""
    root = Path(directory)
    if not root.is_dir():
        raise ObjectSetError(f"--object-dir {root}: not a directory")
    meshes = sorted(p for p in root.glob("*/convex.obj") if p.is_file())
    if len(meshes) < 2:
        raise ObjectSetError(
            f"--object-dir {root}: needs at least 2 objects in GraspNet's layout "
            f"(<id>/convex.obj), found {len(meshes)}"
        )
    objects = []
    for path in meshes:
        v = read_vertices(str(path))
        extent = float((v.max(0) - v.min(0)).max())
        if extent <= 0:
            raise ObjectSetError(f"{path} is flat: all its vertices coincide")
        objects.append(MeshObject(path.parent.name, str(path), min(1.0, MAX_EXTENT_M / extent)))
    return {"train": tuple(objects[0::2]), "test": tuple(objects[1::2])}


def object_sets(directory: str | None) -> dict[str, tuple[MeshObject, ...]]:
    if directory is not None:
        return graspnet_objects(directory)
    return {"train": random_urdf_objects(TRAIN_OBJECTS), "test": random_urdf_objects(TEST_OBJECTS)}


def _farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """k points spread over the cloud (the hull of these approximates the full hull)."""
    chosen = [int(np.argmax(np.linalg.norm(points - points.mean(0), axis=1)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(min(k, len(points)) - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[chosen]


_SHAPES: dict[tuple[int, str], tuple[int, int, float]] = {}


def spawn_mesh(
    client: int,
    mesh: MeshObject,
    xy: tuple[float, float],
    yaw: float,
    rgba: tuple[float, ...],
    drop_z_m: float,
) -> int:
    """A mesh object dropped from `drop_z_m`; its hull and visual are made once per client."""
    key = (client, mesh.obj_path)
    if key not in _SHAPES:
        obj, v, scale = mesh.obj_path, read_vertices(mesh.obj_path), mesh.scale
        v = (v - (v.max(0) + v.min(0)) / 2) * scale
        hull = _farthest_points(v, HULL_VERTICES)
        col = pb.createCollisionShape(pb.GEOM_MESH, vertices=hull.tolist(), physicsClientId=client)
        vis = pb.createVisualShape(
            pb.GEOM_MESH,
            fileName=obj,
            meshScale=[scale] * 3,
            visualFramePosition=(-(v.max(0) + v.min(0)) / 2).tolist(),
            physicsClientId=client,
        )
        _SHAPES[key] = (col, vis, float(v[:, 2].max() - v[:, 2].min()))
    col, vis, height = _SHAPES[key]
    body = pb.createMultiBody(
        0.05,
        col,
        vis,
        (xy[0], xy[1], drop_z_m + height / 2),
        pb.getQuaternionFromEuler((0, 0, yaw)),
        physicsClientId=client,
    )
    pb.changeVisualShape(body, -1, rgbaColor=rgba, physicsClientId=client)
    pb.changeDynamics(body, -1, lateralFriction=0.7, physicsClientId=client)
    return body


def forget_shapes(client: int) -> None:
    """After resetSimulation the cached collision/visual shapes no longer exist."""
    for key in [k for k in _SHAPES if k[0] == client]:
        del _SHAPES[key]
