"""Which policy acts: the threshold selector (paper §IV-D: the main policy acts while
V^M(s) >= sigma), or VPG's comparison of the two policies' best Q-values (Table V)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from learning.rewards import scene_changed


@dataclass(frozen=True)
class ThresholdSelector:
    sigma: float
    max_support_episodes: int = 3  # then the main policy acts regardless
    compares_values: ClassVar[bool] = False  # choose() needs no supporting value

    def choose(
        self, main_value: float, support_episodes_so_far: int, support_value: float = math.nan
    ) -> str:
        if main_value >= self.sigma or support_episodes_so_far >= self.max_support_episodes:
            return "main"
        return "support"


@dataclass(frozen=True)
class ValueSelector:
    """VPG's rule (Zeng et al. 2018), VPG-Equi's in Table V: the policy whose best Q-value
    on the scene is the higher acts, with no threshold; the same cap on supporting episodes
    in one task episode as the threshold selector's."""

    max_support_episodes: int = 3
    # In training, VPG explores the choice itself: with this probability a fair coin picks
    # the policy (Zeng et al.'s main.py, `explore_prob`). Without it a supporting policy
    # whose first values lie below the main's is never tried, so it never learns
    # (scripts/vpg_check.py: 0 of 120 primitives).
    explore: float = 0.0
    rng: np.random.Generator | None = field(default=None, compare=False)
    compares_values: ClassVar[bool] = True

    def choose(self, main_value: float, support_episodes_so_far: int, support_value: float) -> str:
        if support_episodes_so_far >= self.max_support_episodes:
            return "main"
        if self.explore > 0 and self.rng is not None and self.rng.random() < self.explore:
            return "support" if self.rng.random() < 0.5 else "main"
        return "main" if main_value >= support_value else "support"


def make_selector(
    sigma: float, max_support_episodes: int, compare_values: bool = False
) -> ThresholdSelector | ValueSelector:
    if compare_values:
        return ValueSelector(max_support_episodes)
    return ThresholdSelector(sigma, max_support_episodes)


class RepeatGuard:
    """Keeps the supporting policy from repeating, within one episode, a first primitive
    (Pre-Push, Pick) that left the scene as it was: a greedy policy facing the same heightmap
    picks the same pixel again, and a push that missed the block, or a pick that closed on
    nothing, would then be tried the same way until the episode's cap.
    Each spot tried on a heightmap that is still the current one (learning.rewards.
    scene_changed is false) is ruled out within `radius_m`; what the policy may choose
    otherwise is unchanged. One guard per episode of the task (several supporting episodes).
    Greedy acting only (evaluation, deployment): in training, exploration already varies
    the actions (with the guard in training too it learnt worse; docs/experiments.md).
    """

    def __init__(self, cell_m: float, radius_m: float = 0.025) -> None:
        """`cell_m`: the heightmap's resolution; `radius_m`, 2.5 cm: past the closed pads'
        width (2.2 cm)."""
        self.cell_m = cell_m
        self.radius_px = radius_m / cell_m
        self._tried: list[tuple[np.ndarray, tuple[int, int]]] = []

    def record(self, heightmap: np.ndarray, pixel: tuple[int, int]) -> None:
        """A first primitive chosen at `pixel` on the top-down `heightmap`."""
        self._tried.append((heightmap, pixel))

    def avoid(self, heightmap: np.ndarray) -> np.ndarray | None:
        """Pixels to rule out on this heightmap (None: nothing tried on this scene)."""
        spots = [p for h, p in self._tried if not scene_changed(h, heightmap, self.cell_m)]
        if not spots:
            return None
        rows, cols = np.ogrid[: heightmap.shape[0], : heightmap.shape[1]]
        out = np.zeros(heightmap.shape, dtype=bool)
        for r, c in spots:
            out |= (rows - r) ** 2 + (cols - c) ** 2 <= self.radius_px**2
        return out
