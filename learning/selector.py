"""The threshold selector (paper §IV-D): the main policy acts while V^M(s) >= sigma."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ThresholdSelector:
    sigma: float
    max_support_episodes: int = 3  # then the main policy acts regardless

    def choose(self, main_value: float, support_episodes_so_far: int) -> str:
        if main_value >= self.sigma or support_episodes_so_far >= self.max_support_episodes:
            return "main"
        return "support"
