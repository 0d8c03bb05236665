"""HAL poses <-> UR poses. The HAL's frame is the robot base frame shifted down to the table
(z = height above the table, as in the heightmap); a UR pose is x, y, z (m, base frame) and
a rotation vector. The HAL's tool axes (robot.types.tool_rotation) have z pointing up the
tool; the UR tool frame's z points out of the flange, down at the fingers:
R_ur = R_hal @ Rx(pi)."""

from __future__ import annotations

import cv2
import numpy as np

from robot.types import Pose, angles_of, tool_rotation

_FLIP = np.diag([1.0, -1.0, -1.0])  # Rx(pi)


def rotation_down(yaw_rad: float, phi_rad: float = 0.0, theta_rad: float = 0.0) -> np.ndarray:
    return tool_rotation(yaw_rad, phi_rad, theta_rad) @ _FLIP


def to_ur(pose: Pose, table_z_m: float) -> list[float]:
    rv = cv2.Rodrigues(rotation_down(pose.yaw_rad, pose.phi_rad, pose.theta_rad))[0].ravel()
    return [pose.x_m, pose.y_m, pose.z_m + table_z_m, *map(float, rv)]


def from_ur(ur_pose, table_z_m: float) -> Pose:
    r = cv2.Rodrigues(np.asarray(ur_pose[3:6], dtype=np.float64))[0]
    yaw, phi, theta = angles_of(r @ _FLIP)
    return Pose(
        float(ur_pose[0]), float(ur_pose[1]), float(ur_pose[2]) - table_z_m, yaw, phi, theta
    )


def matrix_from_ur(ur_pose) -> np.ndarray:
    """A UR pose as a 4 x 4 homogeneous transform (for hand-eye calibration inputs)."""
    m = np.eye(4)
    m[:3, :3] = cv2.Rodrigues(np.asarray(ur_pose[3:6], dtype=np.float64))[0]
    m[:3, 3] = ur_pose[:3]
    return m
