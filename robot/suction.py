"""Where a suction cup goes for a pick: onto the top it seals on, pressing a little (the
descent is force-limited and stops on contact, the bellows take the rest). Sim and real
cell share this."""

from __future__ import annotations

import numpy as np

from robot.fingers import MIN_TCP_Z_M
from robot.types import Pose
from robot.workspace import Workspace

CUP_RADIUS_M = 0.016  # a 32 mm bellows cup (the sim's, and what the observation draws)
SUCTION_PRESS_M = 0.01  # the cup aims this far below the top under it
SUCTION_TOP_RADIUS_PX = 2  # the top under the cup: the highest point this near its pixel


def suction_z(top_m: float) -> float:
    """The cup face's target height for a pick on a top at `top_m` above the table."""
    return max(top_m - SUCTION_PRESS_M, MIN_TCP_Z_M)


def draw_cup(
    heightmap: np.ndarray,
    workspace: Workspace,
    tcp: Pose,
    radius_m: float = CUP_RADIUS_M,
    length_m: float = 0.06,
) -> np.ndarray:
    """A copy of `heightmap` with the cup (a disc at the TCP) raised `length_m` above the TCP:
    the occlusion-free observation after a suction Pre-Drag (robot.fingers for the jaws)."""
    out = np.array(heightmap, dtype=np.float32, copy=True)
    n = workspace.pixels
    xs, ys = workspace.pixel_to_world(np.arange(n)[:, None], np.arange(n)[None, :])
    on_cup = (xs - tcp.x_m) ** 2 + (ys - tcp.y_m) ** 2 <= radius_m**2
    top = min(tcp.z_m - workspace.table_z_m + length_m, workspace.height_m)
    out[on_cup] = np.maximum(out[on_cup], top)
    return out
