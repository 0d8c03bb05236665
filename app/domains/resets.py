"""Autonomous resets written against the HAL, as on the real cell (paper §VI-B).

Block tasks: if the gripper holds the block, place it at a random pose; otherwise find the
block in the heightmap, grasp it at its centroid along its principal axis, and place it at
a random pose. When that fails the cell is asked for a fresh scene (an operator on the real
cell; the mock's automatic operator).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from app.domains.tasks import TaskSpec
from robot.fingers import DEFAULT_HELD_Z_M, RELEASE_CLEARANCE_M, grasp_z
from robot.interfaces import Cell
from robot.types import Pose

OBJECT_MIN_HEIGHT_M = 0.01
# A block stands on its end where it rises higher than this many times the width of what it
# covers (lying: 1; Block-Pick's block on end: 2.9). A top-down grasp lifts it by its top and
# sets it down standing again, so without an operator it never lies down: stage 2 of
# Block-Pick 40 saw it standing in 99 % of 7,600 scenes and its main picked on (experiments).
STANDING_RATIO = 1.5


@dataclass(frozen=True)
class ResetOutcome:
    placed: bool
    regrasps: int
    scene_requested: bool


def blob_grasp(heightmap: np.ndarray, cell: Cell) -> Pose | None:
    """Centroid and principal axis of everything above the table (image moments)."""
    blob = _blob(heightmap)
    if blob is None:
        return None
    (r0, c0), cov = blob
    yaw = 0.5 * math.atan2(2 * cov[0, 1], cov[0, 0] - cov[1, 1])  # long axis in (x, y)
    ws = cell.workspace
    x, y = ws.pixel_to_world(r0, c0)
    top = ws.grasp_height(heightmap, int(round(r0)), int(round(c0)))
    return Pose(x, y, grasp_z(top), yaw % math.pi)


def stands_on_end(heightmap: np.ndarray, cell: Cell) -> bool:
    """What lies above the table is higher than STANDING_RATIO times its narrow width (the
    minor axis of its image moments, as a uniform rectangle's)."""
    blob = _blob(heightmap)
    if blob is None:
        return False
    minor_var = float(np.linalg.eigvalsh(blob[1])[0])
    width_m = math.sqrt(12.0 * max(minor_var, 0.0)) * cell.workspace.resolution_m
    return float(heightmap.max()) > STANDING_RATIO * width_m


def _blob(heightmap: np.ndarray) -> tuple[tuple[float, float], np.ndarray] | None:
    """The centroid (row, col) and pixel covariance of everything above the table."""
    mask = heightmap > OBJECT_MIN_HEIGHT_M
    if mask.sum() < 4:
        return None
    rows, cols = np.nonzero(mask)
    return (rows.mean(), cols.mean()), np.cov(np.stack([rows, cols]))


def random_place_pose(
    task: TaskSpec, cell: Cell, rng: np.random.Generator, release_z_m: float
) -> Pose:
    x, y, yaw = task.region.sample(rng, cell.workspace)
    return Pose(x, y, release_z_m, yaw)


def place_held(task: TaskSpec, cell: Cell, rng: np.random.Generator, held_z_m: float) -> None:
    """Put a held object down at a random pose of the task's placement region."""
    release_z_m = held_z_m + RELEASE_CLEARANCE_M
    cell.support_arm.place(random_place_pose(task, cell, rng, release_z_m))


def reset_block(
    task: TaskSpec,
    cell: Cell,
    rng: np.random.Generator,
    held_at_z_m: float | None,
    episode: int = 0,
    attempts: int = 3,
    request_scene: Callable[[str], None] | None = None,
) -> ResetOutcome:
    """`held_at_z_m`: the TCP height of the grasp that holds the block now, if any. A block
    left standing on its end is the operator's to lay down (a fresh scene)."""
    ask = request_scene or cell.request_scene
    if cell.gripper.object_detected():  # held (also if the pick's own report said no)
        place_held(task, cell, rng, DEFAULT_HELD_Z_M if held_at_z_m is None else held_at_z_m)
        return _lying(cell, ResetOutcome(placed=True, regrasps=0, scene_requested=False), ask)
    tried = 0
    for _ in range(attempts):
        pose = blob_grasp(cell.heightmap(), cell)
        if pose is None:  # nothing in the bin
            break
        tried += 1
        if cell.support_arm.pick(pose).object_detected:
            place_held(task, cell, rng, pose.z_m)
            placed = ResetOutcome(placed=True, regrasps=tried, scene_requested=False)
            return _lying(cell, placed, ask)
    ask("put one block in the bin, clear of the walls")
    return ResetOutcome(placed=False, regrasps=tried, scene_requested=True)


def _lying(cell: Cell, outcome: ResetOutcome, ask: Callable[[str], None]) -> ResetOutcome:
    if not stands_on_end(cell.heightmap(), cell):
        return outcome
    ask("lay the block flat in the bin, clear of the walls: it stands on its end")
    return ResetOutcome(placed=False, regrasps=outcome.regrasps, scene_requested=True)


def reset_place_held(
    task: TaskSpec,
    cell: Cell,
    rng: np.random.Generator,
    held_at_z_m: float | None,
    episode: int = 0,
    request_scene: Callable[[str], None] | None = None,
) -> ResetOutcome:
    """Targeted-Pick: any held object is placed randomly; every `scene_every` episodes the
    operator (in the mock, the automatic one) sets up a fresh, possibly buried, scene."""
    held = cell.gripper.object_detected()
    if held:
        place_held(task, cell, rng, DEFAULT_HELD_Z_M if held_at_z_m is None else held_at_z_m)
    if task.scene_every and episode % task.scene_every == 0:
        (request_scene or cell.request_scene)(targeted_scene(episode))
        return ResetOutcome(placed=held, regrasps=0, scene_requested=True)
    return ResetOutcome(placed=held, regrasps=0, scene_requested=False)


def targeted_scene(episode: int) -> str:
    """Which scene the operator makes: buried or free with the task's 50 %, drawn from the
    episode number (its own stream: the reset's random placements stay as they were)."""
    if np.random.default_rng(episode).random() < 0.5:
        return "bury the target: put the distractors on and around it"
    return "leave the target free: the distractors apart from it"


def deliver_if_held(cell: Cell) -> bool:
    """A picked object (the gripper's signal) to the output tray; whether there was one."""
    held = cell.gripper.object_detected()
    if held:
        cell.deliver_held()
    return held


def reset_drawer(
    task: TaskSpec,
    cell: Cell,
    rng: np.random.Generator,
    held_at_z_m: float | None,
    episode: int = 0,
    request_scene: Callable[[str], None] | None = None,
) -> ResetOutcome:
    """Drawer-Pick: a picked object goes to the output tray, and every episode the operator
    (the mock's automatic one) puts an object back into the drawer, closed or open. Pulling
    a drawer shut and putting an object into it are not primitives of Table I."""
    held = deliver_if_held(cell)
    (request_scene or cell.request_scene)(drawer_scene(episode))
    return ResetOutcome(placed=held, regrasps=0, scene_requested=True)


def drawer_scene(episode: int) -> str:
    """Closed or open with the task's 50 %, drawn from the episode number."""
    if np.random.default_rng([episode, 24]).random() < 0.5:
        return "put an object into the drawer and close it"
    return "put an object into the drawer and leave the drawer open"


def is_empty(heightmap: np.ndarray) -> bool:
    """Nothing above the table."""
    return not (heightmap > OBJECT_MIN_HEIGHT_M).any()


def bin_empty(cell: Cell) -> bool:
    """Nothing left above the table in a fresh camera heightmap."""
    return is_empty(cell.heightmap())


def reset_clear_bin(
    task: TaskSpec,
    cell: Cell,
    rng: np.random.Generator,
    held_at_z_m: float | None,
    episode: int = 0,
    request_scene: Callable[[str], None] | None = None,
) -> ResetOutcome:
    """Drag-Pick: a picked object goes to the output tray; the bin is refilled once it is
    empty, or every `scene_every` episodes (what is left in the corners stays until then:
    the main policy learns what trying them costs)."""
    held = deliver_if_held(cell)
    if bin_empty(cell) or (task.scene_every and episode % task.scene_every == 0):
        (request_scene or cell.request_scene)(clear_bin_scene(task))
        return ResetOutcome(placed=held, regrasps=0, scene_requested=True)
    return ResetOutcome(placed=held, regrasps=0, scene_requested=False)


def clear_bin_scene(task: TaskSpec) -> str:
    return (
        f"refill the bin: {task.objects_per_scene - 4} objects in the middle and one red "
        "block in each corner, against both walls"
    )


def scene_instruction(task: TaskSpec, episode: int) -> str:
    """What the operator is asked to set up for an episode of a task that asks each time."""
    if task.reset == "drawer":
        return drawer_scene(episode)
    if task.clear_bin:
        return clear_bin_scene(task)
    return targeted_scene(episode)


RESETS = {
    "block-centroid": reset_block,
    "place-held": reset_place_held,
    "drawer": reset_drawer,
    "clear-bin": reset_clear_bin,
}
