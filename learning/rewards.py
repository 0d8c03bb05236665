"""Rewards of the supporting policy (paper eq. 1-3) and the scene-change ablation."""

from __future__ import annotations

import numpy as np


def value_reward(value_before: float, value_after: float, success: bool,
                 beta: float | None) -> float:
    """r = V^M(s') - V^M(s) + beta * 1{success}: reward for raising the main policy's
    confidence, plus the task's bonus (Table II; None = no bonus)."""
    return float(value_after - value_before) + (beta or 0.0) * float(success)


def scene_change_reward(before: np.ndarray, after: np.ndarray, threshold_m3: float = 2e-5,
                        cell_area_m2: float = (0.4 / 128) ** 2, reward: float = 0.5) -> float:
    """M-S-Equi-Scene: 0.5 when the heightmap changed by more than a volume threshold
    (sum of |dh| over cells times the cell area; default 20 cm^3, a 1 cm shift of a block)."""
    change = float(np.abs(np.asarray(after, np.float64) - before).sum() * cell_area_m2)
    return reward if change > threshold_m3 else 0.0
