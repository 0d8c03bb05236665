"""The episode engine: one task episode (paper §IV-D) and its supporting episodes (§IV-B),
for every caller. While the selector says so, the supporting policy runs an episode of a
pre-primitive, retried while it fails, and the action it prepares; then the main policy
picks once. Stage-2 training (app/training/supervisor.py), VPG-Equi
(app/training/parallel.py), evaluation (app/training/declutter.py) and production
(app/session/policy_stages.py) run this one routine and differ only in their
`EpisodeHooks`: what each does with a primitive, its budget, and the main pick. Every
primitive's StepEvent is built here too (`step_event`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from app.domains.resets import is_empty
from app.domains.tasks import PolicySpec
from app.events import StepEvent
from app.training.acting import Observation, Step, act, observe, six_dof_grasp
from app.training.learner import Learner
from learning.agent import ASRAgent
from learning.selector import RepeatGuard, ThresholdSelector, ValueSelector
from robot.interfaces import Cell

Picked = TypeVar("Picked")
Selector = ThresholdSelector | ValueSelector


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


class EpisodeHooks(Generic[Picked]):
    """What a caller does within `task_episode`. The defaults act greedily and store nothing;
    a caller overrides what differs: its selector, its budget, each supporting primitive
    (train on it, publish it, count it), the scene where the budget ran out, the main pick."""

    learner: Learner | None = None  # the supporting policy's, when it learns while acting
    guard: RepeatGuard | None = None  # greedy acting: no repeat of a spot that changed nothing

    def selector(self) -> Selector:
        raise NotImplementedError

    def epsilon(self) -> float:
        """The supporting policy's exploration for its next primitive."""
        return 0.0

    def settle(self) -> None:
        """Before a value is read outside a decision (the selector's V^M and V^S): the
        updates in flight on those weights done. Nothing to wait for where the main policy
        is frozen and the selector reads V^M alone."""

    def budget_left(self) -> bool:
        """Whether another supporting primitive may run in this episode."""
        return True

    def on_support(self, ss: SupportStep) -> None:
        """A supporting primitive has run."""

    def cut_short(self, obs: Observation) -> Observation | None:
        """The budget ran out before the selector handed over: the scene the main policy
        picks from (perhaps cleared and seen again), or None: the episode ends unpicked."""
        return obs

    def main_pick(self, obs: Observation, v: float, support_episodes: int) -> Picked:
        """The main policy's pick on `obs` (V^M = `v`, NaN without a supporting policy)."""
        raise NotImplementedError


@dataclass(frozen=True)
class EpisodeEnd(Generic[Picked]):
    support_episodes: int
    picked: Picked | None  # main_pick's result; None: the budget ended the episode unpicked


def task_episode(
    hooks: EpisodeHooks[Picked],
    cell: Cell,
    main: ASRAgent,
    support: ASRAgent | None,
    spec: PolicySpec | None,
    max_pre_attempts: int,
    obs: Observation | None = None,
) -> EpisodeEnd[Picked]:
    """One task episode from `obs` (default: the camera's view now): supporting episodes
    while the selector chooses them and the budget lasts, then the main pick."""
    obs = observe(cell) if obs is None else obs
    hooks.settle()
    v = main.value(obs.scene, 0) if support is not None else math.nan
    episodes = 0

    def each(ss: SupportStep) -> bool:  # a supporting primitive ran: is there budget for more
        hooks.on_support(ss)
        return hooks.budget_left()

    while support is not None:
        if not hooks.budget_left():
            shown = hooks.cut_short(obs)
            if shown is None:
                return EpisodeEnd(episodes, None)
            if shown is not obs:  # cleared mid-sequence and seen again
                obs, v = shown, main.value(shown.scene, 0)
            break
        if is_empty(obs.scene):
            # nothing left in view (a supporting primitive knocked the block out of the
            # workspace): nothing to move, and supporting picks at the bare table taught
            # nothing (Block-Pick 42 spent 80 of 485 on it); the main's pick and the reset
            # (the operator's prompt) follow
            break
        selector = hooks.selector()  # read each time: an operator may move sigma
        if selector.compares_values:
            hooks.settle()
        support_v = support.value(obs.scene, 0) if selector.compares_values else math.nan
        if selector.choose(v, episodes, support_v) != "support":
            break
        episodes += 1
        assert spec is not None
        obs, v = support_episode(
            support,
            spec,
            main,
            cell,
            obs,
            v,
            max_pre_attempts,
            each,
            hooks.epsilon,
            hooks.learner,
            hooks.guard,
        )
    return EpisodeEnd(episodes, hooks.main_pick(obs, v, episodes))


def step_event(
    step: Step,
    *,
    step_count: int,
    episode: int,
    stage: str,
    policy: str,
    main_value: float,
    sigma: float,
    success: bool,
    rolling: float,
    reward: float | None = None,
    epsilon: float = 0.0,
    losses: dict[str, float] | None = None,
    compute_s: float | None = None,
    motion_s: float | None = None,
) -> StepEvent:
    """The StepEvent of one primitive, for every caller. `reward` None: the pick's outcome
    (frozen policies store nothing); compute and motion default to the primitive's own."""
    d = step.decision
    return StepEvent(
        step=step_count,
        episode=episode,
        stage=stage,
        policy=policy,
        primitive=step.primitive.value,
        pixel=d.pixel,
        rotation_bin=d.rotation_bin,
        level=d.level,
        reward=float(success) if reward is None else reward,
        success=success,
        explored=d.explored,
        epsilon=epsilon,
        value=d.value,
        main_value=main_value,
        sigma=sigma,
        losses={} if losses is None else losses,
        compute_ms=(step.compute_s if compute_s is None else compute_s) * 1e3,
        motion_ms=(step.result.motion_s if motion_s is None else motion_s) * 1e3,
        rolling_success=rolling,
        fault=step.result.fault,
        heightmap=step.before.heightmap,
        q1_map=d.q1_map,
        q2=d.q2,
        grasp_6dof=six_dof_grasp(step),
    )
