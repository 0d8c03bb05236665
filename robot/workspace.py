"""Workspace geometry shared by every backend: pixel <-> world, point cloud -> heightmap.

Convention: heightmap row r covers x in [x_min + r*res, x_min + (r+1)*res), column c covers
y in [y_min + c*res, ...). Rows and columns therefore form a right-handed frame like (x, y),
so a rotation of the scene about z is the same rotation of the image in (row, col).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot.types import Pose, WorkspaceError

GRASP_TOP_RADIUS_PX = 3  # a grasp's top: the highest point this near its pixel
# No pose tilts the tool further from vertical about either axis: the 6-DOF heads choose
# +-30 degrees at most (learning.six_dof), so a larger tilt is bad input, refused.
MAX_TILT_RAD = math.pi / 4


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box in the robot base frame, seen as a square heightmap."""

    center_x_m: float = 0.5
    center_y_m: float = 0.0
    table_z_m: float = 0.0
    size_m: float = 0.4
    height_m: float = 0.2
    pixels: int = 128

    def __post_init__(self) -> None:
        values = (self.center_x_m, self.center_y_m, self.table_z_m, self.size_m, self.height_m)
        if not all(math.isfinite(v) for v in values):
            raise WorkspaceError("workspace box has a non-finite coordinate")
        if self.size_m <= 0 or self.height_m <= 0 or self.pixels < 16:
            raise WorkspaceError("workspace box needs a positive size, height and >= 16 pixels")

    # -- box ---------------------------------------------------------------------------------
    @property
    def resolution_m(self) -> float:
        return self.size_m / self.pixels

    @property
    def x_min_m(self) -> float:
        return self.center_x_m - self.size_m / 2

    @property
    def y_min_m(self) -> float:
        return self.center_y_m - self.size_m / 2

    def contains(self, x_m: float, y_m: float, z_m: float | None = None) -> bool:
        inside = (
            self.x_min_m <= x_m <= self.x_min_m + self.size_m
            and self.y_min_m <= y_m <= self.y_min_m + self.size_m
        )
        if z_m is not None:
            inside = inside and self.table_z_m <= z_m <= self.table_z_m + self.height_m
        return inside

    def check_pose(self, pose: Pose) -> Pose:
        """Return the pose if it is finite and inside the box, else raise WorkspaceError."""
        if not pose.is_finite():
            raise WorkspaceError(f"refused pose with a non-finite value: {pose}")
        if max(abs(pose.phi_rad), abs(pose.theta_rad)) > MAX_TILT_RAD:
            raise WorkspaceError(
                f"refused pose tilted by more than {math.degrees(MAX_TILT_RAD):.0f} degrees: "
                f"phi={math.degrees(pose.phi_rad):.1f} theta={math.degrees(pose.theta_rad):.1f}"
            )
        if not self.contains(pose.x_m, pose.y_m, pose.z_m):
            raise WorkspaceError(
                f"refused pose outside the workspace box: x={pose.x_m:.3f} y={pose.y_m:.3f} "
                f"z={pose.z_m:.3f} m; box x [{self.x_min_m:.3f}, {self.x_min_m + self.size_m:.3f}]"
                f" y [{self.y_min_m:.3f}, {self.y_min_m + self.size_m:.3f}]"
                f" z [{self.table_z_m:.3f}, {self.table_z_m + self.height_m:.3f}]"
            )
        return pose

    def clamp_x(self, x_m: float) -> float:
        return min(max(x_m, self.x_min_m), self.x_min_m + self.size_m)

    def clamp_y(self, y_m: float) -> float:
        return min(max(y_m, self.y_min_m), self.y_min_m + self.size_m)

    # -- pixels ------------------------------------------------------------------------------
    def pixel_to_world(self, row: float, col: float) -> tuple[float, float]:
        """Centre of pixel (row, col) in metres."""
        res = self.resolution_m
        return self.x_min_m + (row + 0.5) * res, self.y_min_m + (col + 0.5) * res

    def world_to_pixel(self, x_m: float, y_m: float) -> tuple[int, int]:
        """The pixel holding (x, y); raises if it is outside the heightmap."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise WorkspaceError(f"non-finite point ({x_m}, {y_m})")
        row = math.floor((x_m - self.x_min_m) / self.resolution_m)
        col = math.floor((y_m - self.y_min_m) / self.resolution_m)
        if not (0 <= row < self.pixels and 0 <= col < self.pixels):
            raise WorkspaceError(f"point ({x_m:.3f}, {y_m:.3f}) m is outside the heightmap")
        return row, col

    # -- projection --------------------------------------------------------------------------
    def heightmap_from_points(self, points_m: np.ndarray) -> np.ndarray:
        """Orthographic projection of an (N, 3) base-frame cloud: max height per cell.

        Points outside the box and non-finite points are dropped; cells that no point falls
        into read as the table (0). Heights are metres above the table, float32.
        """
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        res = self.resolution_m
        rows = np.floor((pts[:, 0] - self.x_min_m) / res).astype(np.int64)
        cols = np.floor((pts[:, 1] - self.y_min_m) / res).astype(np.int64)
        heights = pts[:, 2] - self.table_z_m
        keep = (
            (rows >= 0)
            & (rows < self.pixels)
            & (cols >= 0)
            & (cols < self.pixels)
            & (heights >= -1e-6)
            & (heights <= self.height_m)
        )
        flat = rows[keep] * self.pixels + cols[keep]
        heights = np.clip(heights[keep], 0.0, None)
        heightmap = np.zeros(self.pixels * self.pixels, dtype=np.float64)
        # Per-cell maximum without a Python loop: scatter in ascending height order so
        # the highest point of each cell is written last.
        order = np.argsort(heights, kind="stable")
        heightmap[flat[order]] = heights[order]
        return heightmap.reshape(self.pixels, self.pixels).astype(np.float32)

    def grasp_height(
        self, heightmap: np.ndarray, row: int, col: int, radius_px: int = GRASP_TOP_RADIUS_PX
    ) -> float:
        """Maximum height in the (2r+1)^2 window around (row, col): where the jaws must clear."""
        r0, r1 = max(row - radius_px, 0), min(row + radius_px + 1, self.pixels)
        c0, c1 = max(col - radius_px, 0), min(col + radius_px + 1, self.pixels)
        return float(heightmap[r0:r1, c0:c1].max())

    def yaw_from_bin(self, rotation_bin: int, bins: int) -> float:
        """Rotation bin k of `bins` equal bins over [0, pi)."""
        return rotation_bin * math.pi / bins
