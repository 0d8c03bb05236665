"""HAL poses <-> UR poses. The HAL's frame is the robot base frame shifted down to the table
(z = height above the table, as in the heightmap); a UR pose is x, y, z (m, base frame) and
a rotation vector. The tool points down: R = Rz(yaw) @ Rx(pi)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from robot.types import Pose


def rotation_down(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return rz @ np.diag([1.0, -1.0, -1.0])  # Rx(pi)


def to_ur(pose: Pose, table_z_m: float) -> list[float]:
    rv = cv2.Rodrigues(rotation_down(pose.yaw_rad))[0].ravel()
    return [pose.x_m, pose.y_m, pose.z_m + table_z_m, *map(float, rv)]


def from_ur(ur_pose, table_z_m: float) -> Pose:
    r = cv2.Rodrigues(np.asarray(ur_pose[3:6], dtype=np.float64))[0]
    yaw = math.atan2(r[1, 0], r[0, 0])
    return Pose(float(ur_pose[0]), float(ur_pose[1]), float(ur_pose[2]) - table_z_m, yaw)


def matrix_from_ur(ur_pose) -> np.ndarray:
    """A UR pose as a 4 x 4 homogeneous transform (for hand-eye calibration inputs)."""
    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(np.asarray(ur_pose[3:6], dtype=np.float64))[0]
    m[:3, 3] = ur_pose[:3]
    return m
