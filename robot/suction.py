"""Where a suction cup goes for a pick: onto the top it seals on, pressing a little (the
descent is force-limited and stops on contact, the bellows take the rest). Sim and real
cell share this."""

from __future__ import annotations

from robot.fingers import MIN_TCP_Z_M

SUCTION_PRESS_M = 0.01  # the cup aims this far below the top under it
SUCTION_TOP_RADIUS_PX = 2  # the top under the cup: the highest point this near its pixel


def suction_z(top_m: float) -> float:
    """The cup face's target height for a pick on a top at `top_m` above the table."""
    return max(top_m - SUCTION_PRESS_M, MIN_TCP_Z_M)
