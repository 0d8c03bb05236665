"""Occlusion-free observations after a pre-primitive (paper Table I, Fig. 3).

The arm stays down after Pre-Push / Pre-Drag and would hide the scene from the top-down
camera, so the observation is the previous heightmap with the two fingertips drawn in at
the TCP pose and the gripper opening the arm reports. Sim and real cell share this code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.types import Pose
from robot.workspace import Workspace

PREGRASP_WIDTH_M = 0.085  # the jaws' opening on the way down to a grasp (sim and real cell)
GRASP_DEPTH_M = 0.02  # a grasp closes with the fingertips this far below the object's top
MIN_TCP_Z_M = 0.005  # never drive the fingertips into the table
# A 6-DOF grasp's z (Table IV: 0.02-0.20 m) is the height of its grasp point, this far up
# the tool's axis from the fingertips: z = 0.02 puts the tips at MIN_TCP_Z_M, so the
# lowest bin still grasps a 2 cm object.
GRASP_POINT_ABOVE_TIP_M = 0.015
DEFAULT_HELD_Z_M = 0.02  # release height when the grasp height is unknown
RELEASE_CLEARANCE_M = 0.003  # a held object is released this far above where it was grasped


def grasp_z(top_m: float) -> float:
    """The TCP height of a grasp on an object whose top is at `top_m` above the table."""
    return max(top_m - GRASP_DEPTH_M, MIN_TCP_Z_M)


@dataclass(frozen=True)
class FingerGeometry:
    """Robotiq 2F-140 fingertip pads, as seen from above."""

    pad_length_m: float = 0.022  # along the jaw (perpendicular to closing)
    pad_thickness_m: float = 0.012  # along the closing axis
    length_m: float = 0.06  # how far the drawn fingers rise above the TCP


def draw_fingers(
    heightmap: np.ndarray,
    workspace: Workspace,
    tcp: Pose,
    opening_m: float,
    fingers: FingerGeometry = FingerGeometry(),
) -> np.ndarray:
    """A copy of `heightmap` with both finger pads raised to the fingers' top height."""
    out = np.array(heightmap, dtype=np.float32, copy=True)
    top = min(tcp.z_m - workspace.table_z_m + fingers.length_m, workspace.height_m)
    n = workspace.pixels
    xs, ys = workspace.pixel_to_world(np.arange(n)[:, None], np.arange(n)[None, :])
    dx, dy = xs - tcp.x_m, ys - tcp.y_m
    # gripper frame: u along the jaw, v along the closing axis (0 yaw: closing along +y)
    c, s = math.cos(tcp.yaw_rad), math.sin(tcp.yaw_rad)
    u = dx * c + dy * s
    v = -dx * s + dy * c
    half = opening_m / 2
    on_pad = (np.abs(u) <= fingers.pad_length_m / 2) & (
        (np.abs(v - (half + fingers.pad_thickness_m / 2)) <= fingers.pad_thickness_m / 2)
        | (np.abs(v + (half + fingers.pad_thickness_m / 2)) <= fingers.pad_thickness_m / 2)
    )
    out[on_pad] = np.maximum(out[on_pad], top)
    return out
