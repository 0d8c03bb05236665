"""Greedy evaluation of the main policy: success rate with a Wilson 95 % interval."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from app.supervisor import pick_once
from app.tasks import TaskSpec
from learning.agent import ASRAgent
from robot.interfaces import Cell


@dataclass(frozen=True)
class EvalResult:
    episodes: int
    successes: int

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.episodes else float("nan")

    def wilson(self, z: float = 1.96) -> tuple[float, float]:
        n, p = self.episodes, self.rate
        if n == 0:
            return (float("nan"), float("nan"))
        centre = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        return max(0.0, centre - half), min(1.0, centre + half)


def evaluate_main(agent: ASRAgent, cell: Cell, task: TaskSpec, episodes: int,
                  on_episode: Callable[[int, bool], None] | None = None) -> EvalResult:
    """Each episode asks the cell for a fresh, independent scene (the mock's automatic
    operator draws it from its seeded generator; on the real cell the operator sets it up),
    then makes one greedy pick."""
    successes = 0
    for i in range(episodes):
        cell.request_scene(f"evaluation episode {i + 1}: put one block in the bin")
        *_, result, _ = pick_once(agent, cell, task, epsilon=0.0)
        successes += int(result.object_detected)
        if on_episode is not None:
            on_episode(i + 1, result.object_detected)
    return EvalResult(episodes, successes)
