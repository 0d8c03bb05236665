"""Greedy evaluation: declutter rate of M-Equi (main only) and M-S-Equi (main + support).

Each episode asks the cell for a fresh, independent scene (the mock's automatic operator
draws it from its seeded generator; on the real cell the operator sets it up) and gives the
agents the same budget of primitives. Block tasks and Targeted-Pick have one object of
interest, so the declutter rate (grasped / total objects of interest) is the episode
success rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.acting import Observation, act, observe
from app.resets import place_held
from app.success import pick_succeeded
from app.tasks import TaskSpec
from learning.agent import ASRAgent
from learning.selector import ThresholdSelector
from robot.interfaces import Cell


@dataclass(frozen=True)
class EvalResult:
    episodes: int
    successes: int
    support_actions: int = 0
    actions: int = 0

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


def run_episode(task: TaskSpec, cell: Cell, main: ASRAgent, support: ASRAgent | None,
                selector: ThresholdSelector, max_actions: int, rng: np.random.Generator,
                max_pre_attempts: int = 3) -> tuple[bool, int, int]:
    """(target picked, primitives used, of which supporting)."""
    obs = observe(cell)
    actions = support_actions = support_episodes = 0
    while actions < max_actions:
        if support is None or selector.choose(main.value(obs.scene, 0), support_episodes) == "main":
            step = act(main, task.main, obs, cell, cell.main_arm, 0.0)
            actions += 1
            if pick_succeeded(task.success, step.result, cell):
                return True, actions, support_actions
            if step.after.held_z_m is not None:  # held the wrong object: put it back
                place_held(task, cell, rng, step.after.held_z_m)
            obs = observe(cell)
            continue
        support_episodes += 1
        attempts = 0
        while actions < max_actions:
            step = act(support, task.support, obs, cell, cell.support_arm, 0.0)
            actions += 1
            support_actions += 1
            obs = step.after
            attempts += int(obs.flag == 0)
            if step.ends_sequence or (obs.flag == 0 and attempts >= max_pre_attempts):
                break
        if obs.held_z_m is not None or obs.flag:  # budget ran out mid-sequence
            cell.support_arm.home()
            break
    return False, actions, support_actions


def evaluate(task: TaskSpec, cell: Cell, main: ASRAgent, support: ASRAgent | None,
             episodes: int, max_actions: int = 8, seed: int = 0,
             on_episode=None) -> EvalResult:
    selector = ThresholdSelector(task.sigma)
    rng = np.random.default_rng(seed)
    successes = support_actions = actions = 0
    for i in range(episodes):
        cell.request_scene(f"evaluation episode {i + 1}: set up a {task.name} scene")
        ok, n, k = run_episode(task, cell, main, support, selector, max_actions, rng)
        successes += ok
        actions += n
        support_actions += k
        if on_episode is not None:
            on_episode(i + 1, ok)
    return EvalResult(episodes, successes, support_actions, actions)


def evaluate_main(agent: ASRAgent, cell: Cell, task: TaskSpec, episodes: int,
                  on_episode=None) -> EvalResult:
    """The main policy alone, one greedy pick per fresh scene (the learning curve's metric)."""
    return evaluate(task, cell, agent, None, episodes, max_actions=1, on_episode=on_episode)
