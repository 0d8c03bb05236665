"""Success detection from the signals a real cell has (never simulator ground truth).

Block tasks: the gripper's object-detected signal after closing and again after the lift.
Targeted-Pick: additionally a colour filter on the side camera's image of the gripper at
home — the same code runs on the real cell's OpenCV frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot.interfaces import Cell
from robot.types import PrimitiveResult


@dataclass(frozen=True)
class ColourFilter:
    """A target colour as RGB dominance: red means R high and well above G and B."""

    channel: int = 0  # 0 red, 1 green, 2 blue
    min_value: int = 110
    dominance: float = 1.6  # target channel / each other channel
    min_fraction: float = 0.01  # of the image's pixels

    def mask(self, image: np.ndarray) -> np.ndarray:
        rgb = np.asarray(image, dtype=np.float32)[..., :3]
        target = rgb[..., self.channel]
        others = np.delete(rgb, self.channel, axis=-1)
        return (target >= self.min_value) & np.all(
            target[..., None] >= self.dominance * others + 1, -1
        )

    def present(self, image: np.ndarray) -> bool:
        return float(self.mask(image).mean()) >= self.min_fraction


def pick_succeeded(
    success: str, result: PrimitiveResult, cell: Cell, colour: ColourFilter | None = None
) -> bool:
    if not result.object_detected:
        return False
    if success == "gripper":
        return True
    if success == "target-colour":
        if colour is None:  # the cell's calibrated thresholds, where it has them
            own = cell.colour_thresholds
            colour = (
                ColourFilter()
                if own is None
                else ColourFilter(own.channel, own.min_value, own.dominance, own.min_fraction)
            )
        return colour.present(cell.side_camera.capture())
    raise ValueError(f"unknown success check {success!r}")
