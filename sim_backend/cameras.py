"""Simulated cameras: an exact top-down orthographic depth camera and a side RGB camera."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from robot.interfaces import DepthCamera, SideCamera
from robot.workspace import Workspace


def _orthographic(half_m: float, near_m: float, far_m: float) -> list[float]:
    """Column-major OpenGL orthographic projection (PyBullet has only a perspective helper)."""
    m = np.zeros((4, 4))
    m[0, 0] = m[1, 1] = 1.0 / half_m
    m[2, 2] = -2.0 / (far_m - near_m)
    m[2, 3] = -(far_m + near_m) / (far_m - near_m)
    m[3, 3] = 1.0
    return m.T.reshape(-1).tolist()


class OrthoDepthCamera(DepthCamera):
    """Renders the workspace box straight down, one ray per heightmap cell centre.

    The cloud it returns is metric and in the base frame, so it goes through the same
    `Workspace.heightmap_from_points` as the Zivid's.
    """

    def __init__(self, client: int, workspace: Workspace, height_above_table_m: float = 0.8):
        self.client = client
        ws = workspace
        self.pixels = ws.pixels
        self.eye_z = ws.table_z_m + height_above_table_m
        self.proj = _orthographic(ws.size_m / 2, 0.1, 1.0)
        p = self.proj
        # The depth-buffer planes as PyBullet's renderer applies them (FIELD-NOTES: a plain
        # linear decode is off by up to 17 mm; this one is exact on known boxes).
        self._far = p[14] / (p[10] + 1.0)
        self._near = p[14] / (p[10] - 1.0)
        if not (
            self._near < height_above_table_m - ws.height_m and height_above_table_m < self._far
        ):
            raise ValueError("depth camera planes do not cover the workspace box")
        res = ws.resolution_m
        # The tiny renderer samples pixel corners, not centres: offset the eye by half a
        # cell (measured on box edges) so every ray hits the centre of a heightmap cell.
        ex, ey = ws.center_x_m + res / 2, ws.center_y_m - res / 2
        # Up = +x: image rows then run along -x and columns along -y (both flipped below).
        self.view = pb.computeViewMatrix((ex, ey, self.eye_z), (ex, ey, ws.table_z_m), (1, 0, 0))
        centres = (np.arange(ws.pixels) + 0.5) * res
        self._x = (ws.x_min_m + ws.size_m - centres)[:, None].repeat(ws.pixels, 1)
        self._y = (ws.y_min_m + ws.size_m - centres)[None, :].repeat(ws.pixels, 0)

    def capture_points(self) -> np.ndarray:
        _, _, _, depth, _ = pb.getCameraImage(
            self.pixels,
            self.pixels,
            self.view,
            self.proj,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        d = np.asarray(depth, dtype=np.float64).reshape(self.pixels, self.pixels)
        dist = self._far * self._near / (self._far - (self._far - self._near) * d)
        z = self.eye_z - dist
        z[d >= 1.0] = np.nan  # nothing hit: no return, as a real camera gives NaN
        return np.stack([self._x, self._y, z], axis=-1).reshape(-1, 3)


class SimSideCamera(SideCamera):
    """A small perspective RGB camera looking at the gripper's home pose from the side."""

    def __init__(
        self,
        client: int,
        target_xyz: tuple[float, float, float],
        width_px: int = 96,
        height_px: int = 72,
    ):
        self.client = client
        self.size = (width_px, height_px)
        eye = (target_xyz[0], target_xyz[1] - 0.30, target_xyz[2] + 0.04)
        self.view = pb.computeViewMatrix(eye, target_xyz, (0, 0, 1))
        self.proj = pb.computeProjectionMatrixFOV(40, width_px / height_px, 0.05, 2.0)

    def capture(self) -> np.ndarray:
        w, h = self.size
        _, _, rgba, _, _ = pb.getCameraImage(
            w,
            h,
            self.view,
            self.proj,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
