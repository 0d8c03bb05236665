"""Points of a learning curve: a policy as its checkpoint at this step would hold it, judged
on fresh simulated scenes that training never sees (seeded apart from training's).

The main policy alone is judged by its greedy pick on scenes whose objects it can reach
(the learning curve's metric); a supporting method by the declutter rate of whole episodes
on the task's own scenes, beside the main policy alone on the same scenes.
"""

from __future__ import annotations

from typing import Any

from app.domains.backends import make_cell
from app.domains.tasks import TaskSpec
from app.training.declutter import EvalResult, evaluate, evaluate_main, evaluate_split
from learning.agent import ASRAgent
from robot.workspace import Workspace

EVAL_SEED_OFFSET = 10_000  # evaluation scenes: the run's seed + this


def main_point(agent: ASRAgent, task: TaskSpec, seed: int, episodes: int) -> EvalResult:
    """Greedy pick success on `episodes` reachable scenes (seed + EVAL_SEED_OFFSET). Acting
    draws from the agent's exploration RNG even when greedy: it is put back, so a curve's
    evaluations do not change its training."""
    cell = make_cell("sim", Workspace(), task, EVAL_SEED_OFFSET + seed, {"placement": "reachable"})
    saved = agent.rng.bit_generator.state
    try:
        return evaluate_main(agent, cell, task, episodes)
    finally:
        agent.rng.bit_generator.state = saved
        cell.close()


def support_point(
    task: TaskSpec,
    main: ASRAgent,
    support: ASRAgent | None,
    episodes: int,
    seed: int,
    sigma: float | None,
    max_support_episodes: int,
    placement: str = "any",
    compare_values: bool = False,
) -> tuple[EvalResult, dict[str, float]]:
    """Declutter rate of main + support (support None: the main policy alone) on the task's
    scenes (placement "split": half hard, half easy, each from the same seed), and the rate
    of each part of a split. The supporting agent's exploration RNG is left where it was,
    so a curve's evaluations do not change its training. `compare_values`: VPG's selector."""
    ws = Workspace()
    options = {"objects": task.eval_objects} if task.eval_objects != "train" else {}
    saved = None if support is None else support.rng.bit_generator.state
    settings: dict[str, Any] = dict(
        seed=seed,
        sigma=sigma,
        max_support_episodes=max_support_episodes,
        compare_values=compare_values,
    )
    scene_seed = EVAL_SEED_OFFSET + seed
    try:
        if placement == "split":
            split = evaluate_split(
                task,
                lambda kind: make_cell("sim", ws, task, scene_seed, options | {"placement": kind}),
                main,
                support,
                episodes,
                **settings,
            )
            return split, {f"rate_{kind}": r.rate for kind, r in split.parts.items()}
        cell = make_cell("sim", ws, task, scene_seed, options)  # the same scenes every time
        try:
            return evaluate(task, cell, main, support, episodes, **settings), {}
        finally:
            cell.close()
    finally:
        if support is not None:
            support.rng.bit_generator.state = saved
