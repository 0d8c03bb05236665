"""Values that cross the hardware boundary: poses, primitive results, errors."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum


class RobotError(Exception):
    """Base of every error a backend raises; the message is a sentence a user can act on."""


class WorkspaceError(RobotError):
    """A pose or point that lies outside the workspace box, or is not a finite number."""


class Primitive(str, Enum):
    """Table I of the paper: the action language of both policies."""

    PICK = "pick"
    PLACE = "place"
    PUSH = "push"
    PRE_PUSH = "pre-push"
    DRAG = "drag"
    PRE_DRAG = "pre-drag"
    HOME = "home"  # not a policy's action: the arm's return to its home, clear of the camera

    @property
    def is_grasping(self) -> bool:
        """Grasping primitives carry a rotation; non-grasping ones are planar (x, y) only."""
        return self in (Primitive.PICK, Primitive.PLACE)


class Tool(str, Enum):
    """Table III's grippers: which one a primitive uses (JP: jaw-parallel, S: suction)."""

    JAWS = "jaws"
    SUCTION = "suction"


@dataclass(frozen=True)
class Pose:
    """A top-down end-effector pose in the robot base frame (metres, radians).

    `z_m` is the height of the fingertips above the table; `yaw_rad` the rotation of the
    jaws about the vertical axis (0: the fingers close along the world y axis).
    """

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float = 0.0

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.x_m, self.y_m, self.z_m, self.yaw_rad))


@dataclass(frozen=True)
class PrimitiveResult:
    """What the arm reports after a primitive, from signals the real cell has.

    `completed`: the motion ran to its end. `contact`: the descent stopped on something above
    its target height. `object_detected`: the gripper reports an object between its jaws
    (after closing, and again after lifting for a pick). `fault`: why it did not complete.
    """

    primitive: Primitive
    completed: bool
    contact: bool = False
    object_detected: bool = False
    gripper_width_m: float = 0.0
    fault: str | None = None
    motion_s: float = 0.0
