"""One supporting episode (paper §IV-B): a pre-primitive, retried while it fails, then the
action it prepares. Training (app/supervisor.py), evaluation and production (app/evaluate.py)
run this one routine; they differ only in what they do with each primitive (`on_step`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from app.acting import Observation, Step, act
from app.learner import Learner
from app.tasks import PolicySpec
from learning.agent import ASRAgent
from learning.selector import RepeatGuard
from robot.interfaces import Cell


@dataclass(frozen=True)
class SupportStep:
    """One primitive of a supporting episode and the frozen main policy's V^M around it."""

    step: Step
    v_before: float
    v_after: float
    ends_episode: bool


def ends_episode(step: Step, failed: int, max_pre_attempts: int) -> bool:
    """An action (Place, Push, Drag) ends it; so does the `max_pre_attempts`-th primitive
    that left the flag at 0 (a pre-primitive or a Pick that failed)."""
    return step.ends_sequence or (step.after.flag == 0 and failed >= max_pre_attempts)


def support_episode(
    support: ASRAgent,
    spec: PolicySpec,
    main: ASRAgent,
    cell: Cell,
    obs: Observation,
    v: float,
    max_pre_attempts: int,
    on_step: Callable[[SupportStep], bool],
    epsilon: Callable[[], float] = lambda: 0.0,
    learner: Learner | None = None,
    guard: RepeatGuard | None = None,
) -> tuple[Observation, float]:
    """Runs the episode from `obs` (V^M = `v`) until it ends or `on_step` returns False (the
    caller's budget is spent); returns the last observation and V^M on it. V^M is recomputed
    only when the camera saw a new scene the main policy could pick from (flag 0)."""
    failed = 0
    while True:
        step = act(support, spec, obs, cell, cell.support_arm, epsilon(), learner, guard)
        after = step.after
        # V^M is the main policy's confidence where it could pick; with the block held or
        # the fingers down (flag 1) it cannot, so that state keeps the value it came from:
        # a Pick that holds the block is paid its bonus, not the empty scene's drop to 0,
        # and the Place that follows is paid what the whole episode changed
        fresh = after.scene is not obs.scene and after.flag == 0
        v_after = main.value(after.scene, 0) if fresh else v
        failed += int(after.flag == 0)
        done = ends_episode(step, failed, max_pre_attempts)
        more = on_step(SupportStep(step, v, v_after, done))
        obs, v = after, v_after
        if done or not more:
            return obs, v
