"""Values that cross the hardware boundary: poses, primitive results, errors."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import Enum

import numpy as np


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


def tool_rotation(yaw_rad: float, phi_rad: float = 0.0, theta_rad: float = 0.0) -> np.ndarray:
    """The tool's axes in the base frame, R = Rz(yaw) Rx(phi) Ry(theta): its y axis is the
    jaws' closing direction, its z axis points from the fingertips up to the flange."""
    cz, sz = math.cos(yaw_rad), math.sin(yaw_rad)
    cx, sx = math.cos(phi_rad), math.sin(phi_rad)
    cy, sy = math.cos(theta_rad), math.sin(theta_rad)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    return rz @ rx @ ry


def angles_of(rotation: np.ndarray) -> tuple[float, float, float]:
    """(yaw, phi, theta) of a tool rotation (`tool_rotation`'s inverse, |phi| < pi/2)."""
    r = np.asarray(rotation, dtype=np.float64)
    yaw = math.atan2(-r[0, 1], r[1, 1])  # the closing axis seen from above
    c, s = math.cos(yaw), math.sin(yaw)
    m = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ r  # Rx(phi) Ry(theta)
    return yaw, math.atan2(m[2, 1], m[1, 1]), math.atan2(m[0, 2], m[0, 0])


@dataclass(frozen=True)
class Pose:
    """An end-effector pose in the robot base frame (metres, radians).

    `z_m` is the height of the fingertips above the table; `yaw_rad` the rotation of the
    jaws about the vertical axis (0: the fingers close along the world y axis). A 6-DOF
    grasp tilts the tool after the yaw by `phi_rad` about its own x axis (towards one
    finger) and `theta_rad` about its y axis, the closing direction (`tool_rotation`).
    """

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float = 0.0
    phi_rad: float = 0.0
    theta_rad: float = 0.0

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v)
            for v in (self.x_m, self.y_m, self.z_m, self.yaw_rad, self.phi_rad, self.theta_rad)
        )

    @property
    def tilted(self) -> bool:
        return bool(self.phi_rad or self.theta_rad)

    def rotation(self) -> np.ndarray:
        return tool_rotation(self.yaw_rad, self.phi_rad, self.theta_rad)

    def backed_off(self, distance_m: float) -> Pose:
        """This pose moved `distance_m` up the tool's axis: where a tilted approach starts
        (straight up for an upright tool)."""
        if not self.tilted:
            return replace(self, z_m=self.z_m + distance_m)
        axis = self.rotation()[:, 2] * distance_m
        return replace(self, x_m=self.x_m + axis[0], y_m=self.y_m + axis[1], z_m=self.z_m + axis[2])

    def backed_off_to(self, z_m: float) -> Pose:
        """Up the tool's axis to the height `z_m`."""
        return self.backed_off((z_m - self.z_m) / float(self.rotation()[2, 2]))


# An arm that refuses a pose out of its reach moves nothing (the mock's main arm, paper
# Fig. 4a): the fault it reports, which the robot-time estimate counts as no motion
OUT_OF_REACH = "target outside the main arm's reach"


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
