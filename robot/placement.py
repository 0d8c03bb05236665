"""Where objects are put down: the placement distribution of the block tasks.

Paper Fig. 4a: half of the time the block lies where the main arm cannot pick it. Here the
"easy" region is a central square and the "hard" one a band along the bin walls; between
them a gap keeps a hard block entirely out of a reach limited to the central square (a
10 cm block in the band cannot be grasped from the centre square even at its near end).
Both regions are symmetric under 90-degree turns, as a C4-equivariant policy needs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from robot.workspace import Workspace

Placement = Literal["any", "reachable", "unreachable"]
PLACEMENTS: tuple[str, ...] = ("any", "reachable", "unreachable")


@dataclass(frozen=True)
class PlacementRegion:
    inner_half_m: float = 0.06  # centres within this Chebyshev distance: the easy square
    band_min_m: float = 0.11  # hard band: Chebyshev distance in [band_min, band_max]
    band_max_m: float = 0.15
    hard_fraction: float = 0.5

    def sample(
        self, rng: np.random.Generator, workspace: Workspace, placement: Placement = "any"
    ) -> tuple[float, float, float]:
        """(x, y, yaw) of a placement; 'any' is hard with probability `hard_fraction`."""
        hard = (
            rng.random() < self.hard_fraction if placement == "any" else placement == "unreachable"
        )
        if hard:
            while True:
                dx, dy = rng.uniform(-self.band_max_m, self.band_max_m, size=2)
                if max(abs(dx), abs(dy)) >= self.band_min_m:
                    break
        else:
            dx, dy = rng.uniform(-self.inner_half_m, self.inner_half_m, size=2)
        yaw = float(rng.uniform(0.0, math.pi))
        return workspace.center_x_m + float(dx), workspace.center_y_m + float(dy), yaw

    def in_inner(self, workspace: Workspace, x_m: float, y_m: float) -> bool:
        return (
            max(abs(x_m - workspace.center_x_m), abs(y_m - workspace.center_y_m))
            <= self.inner_half_m
        )
