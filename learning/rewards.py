"""Rewards of the supporting policy (paper eq. 1-3) and the scene-change ablation."""

from __future__ import annotations

import numpy as np


def value_reward(
    value_before: float, value_after: float, success: bool, beta: float | None
) -> float:
    """r = V^M(s') - V^M(s) + beta * 1{success}: reward for raising the main policy's
    confidence, plus the task's bonus (Table II; None = no bonus)."""
    return float(value_after - value_before) + (beta or 0.0) * float(success)


SCENE_CHANGE_M3 = 4e-5  # 40 cm^3: the 10 cm block moved sideways by ~6 mm, above jitter


def scene_changed(
    before: np.ndarray, after: np.ndarray, cell_m: float, threshold_m3: float = SCENE_CHANGE_M3
) -> bool:
    """Whether the heightmap changed by more than a volume: the sum of |dh| over the cells,
    each `cell_m` x `cell_m` (the workspace's resolution: a volume, not a pixel count, so
    the threshold means the same in a cell file with another workspace or pixel count)."""
    change = float(np.abs(np.asarray(after, np.float64) - before).sum() * cell_m * cell_m)
    return change > threshold_m3


def scene_change_reward(
    before: np.ndarray,
    after: np.ndarray,
    cell_m: float,
    threshold_m3: float = SCENE_CHANGE_M3,
    reward: float = 0.5,
) -> float:
    """M-S-Equi-Scene: 0.5 when the heightmap changed by more than a volume threshold."""
    return reward if scene_changed(before, after, cell_m, threshold_m3) else 0.0
